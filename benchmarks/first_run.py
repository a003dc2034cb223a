"""First against second `--jobs 2` run of a fresh clone, with and without scripts/setup.sh's compile step.

    git clone . /tmp/fresh && (cd /tmp/fresh && bash scripts/setup.sh)
    .venv/bin/python benchmarks/first_run.py --clone /tmp/fresh --trials 3 --json out/first_run.json

Each trial, in turns: (a) the clone's source caches removed (every `__pycache__` under depthkit/, plugins/,
cli/: byte code and numba's compiled kernels, as in a fresh clone), then setup.sh's compile step
(`compileall` + `kernels.warm_up`), then `depthkit evaluate samples/nyu.yaml --limit N --jobs 2` twice;
(b) the same without the compile step (what a fresh clone got before it). Reported: whole-command seconds
of the first and the second run, their ratio, and the runner's start-up seconds (workers up) of each.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("DEPTHKIT_DATA") or REPO.parent / "shared" / "data")
COMPILE = "from depthkit import kernels; kernels.use_compiled(True); assert kernels.warm_up()"


def clear_caches(clone: Path) -> None:
    for folder in ("depthkit", "plugins", "cli"):
        for d in sorted((clone / folder).rglob("__pycache__")):
            shutil.rmtree(d)


def compile_step(clone: Path, python: str) -> float:
    """setup.sh's last two commands; returns their seconds."""
    t0 = time.perf_counter()
    subprocess.run([python, "-m", "compileall", "-q", "depthkit", "plugins", "cli"], cwd=clone, check=True)
    subprocess.run([python, "-c", COMPILE], cwd=clone, check=True)
    return time.perf_counter() - t0


def evaluate(clone: Path, python: str, data: str, limit: int, out: Path) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    subprocess.run([python, "-m", "depthkit.cli.main", "-q", "evaluate", "samples/nyu.yaml", "--dataset", data,
                    "--limit", str(limit), "--jobs", "2", "--out", str(out)],
                   cwd=clone, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    ex = json.loads((out / "timings.json").read_text())
    return {"wall_seconds": round(wall, 2), "startup_seconds": ex["startup_seconds"], "run_seconds": ex["run_seconds"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clone", required=True, help="a fresh git clone on which scripts/setup.sh has run")
    ap.add_argument("--data", default=str(DATA / "nyu_depth_v2"))
    ap.add_argument("--limit", type=int, default=16, help="frames per run")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--json", default=None, help="write every figure to this JSON file")
    args = ap.parse_args(argv)
    clone = Path(args.clone).absolute()
    python = str(clone / ".venv" / "bin" / "python")
    rows = []
    with tempfile.TemporaryDirectory(prefix="depthkit-first-run-") as tmp:
        for trial in range(1, args.trials + 1):
            for mode in ("with setup.sh's compile step", "without it"):
                print(f"first_run: trial {trial}/{args.trials}, {mode}", file=sys.stderr, flush=True)
                clear_caches(clone)
                compiled = compile_step(clone, python) if mode.startswith("with ") else None
                first = evaluate(clone, python, args.data, args.limit, Path(tmp) / "out")
                second = evaluate(clone, python, args.data, args.limit, Path(tmp) / "out")
                rows.append({"trial": trial, "mode": mode, "compile_step_seconds": compiled, "first": first,
                             "second": second, "first_over_second": first["wall_seconds"] / second["wall_seconds"],
                             "load_average": os.getloadavg()[0]})
    print(f"\n`depthkit evaluate samples/nyu.yaml --limit {args.limit} --jobs 2` in a fresh clone; "
          f"{os.cpu_count()} cores\n")
    print("| trial | caches | compile step s | first run s | second run s | first ÷ second | "
          "start-up s first / second | load |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        step = f"{r['compile_step_seconds']:.1f}" if r["compile_step_seconds"] is not None else "–"
        print(f"| {r['trial']} | {r['mode']} | {step} | {r['first']['wall_seconds']:.2f} | "
              f"{r['second']['wall_seconds']:.2f} | {r['first_over_second']:.2f} | "
              f"{r['first']['startup_seconds']:.1f} / {r['second']['startup_seconds']:.1f} | {r['load_average']:.1f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"limit": args.limit, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
