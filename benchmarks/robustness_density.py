"""The robust default at other sample counts than the 200 its constants were chosen at (issue 21: "a user with
exact samples pays nothing").

    .venv/bin/python benchmarks/robustness_density.py [--data ../shared/data] [--counts 50,200,500,2000]
        [--limit N] [--json PATH]

`depthkit.robust`'s constants (`CONSENSUS_HALF`, `LONE_*`) were set at 200 samples per frame. The
literature's NYU protocol is 500 (Ma & Karaman), SLAM front ends give 100–2,000 points, so this script
runs `robustness.py`'s exact, 5 % outlier and 5 % relative-noise rows at several counts, with the default
and with robustness off (`robustness.PIPELINES`), on the 34 curated NYU test frames and on 40 frames of the
NYU training scenes (`robustness_heldout.py`'s `nyu train` set, which chose nothing). Random samples,
`sample_seed(0, frame)`, noise with the same seed. Prints Markdown on stdout, progress on stderr;
`--json PATH` writes every number.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)

# isort: split
import numpy as np  # noqa: E402
from robustness import PIPELINES, REPO, build, run_frame, run_report  # noqa: E402
from robustness_heldout import spread  # noqa: E402

from depthkit.datasets import open_dataset  # noqa: E402
from depthkit.errors import DataError  # noqa: E402
from depthkit.metrics import compute_metrics, mean_metrics  # noqa: E402
from depthkit.progress import Progress  # noqa: E402

#: The pipelines compared (names from `robustness.PIPELINES`).
NAMES = ("default", "default, robust off")
#: (row label, noise) measured at every count.
ROWS = (("exact", None), ("outliers 5 %", "outliers:0.05"), ("relative σ = 5 %", "relative:0.05"))


def density_sets(data: Path, limit: int | None) -> dict[str, list]:
    """name → dataset samples: the curated NYU test frames and 10 frames of each NYU training scene (when present)."""
    sets: dict[str, list] = {}
    if (data / "nyu_depth_v2").is_dir():
        sets["nyu curated"] = list(open_dataset(data / "nyu_depth_v2"))
    if (data / "nyu_depth_v2_train").is_dir():
        sets["nyu train"] = spread(list(open_dataset(data / "nyu_depth_v2_train")), 10)
    return {k: v[:limit] if limit else v for k, v in sets.items()}


def run_counts(samples: list, built: dict, counts: list[int], label: str, progress: bool) -> dict:
    """count → row → pipeline → mean metrics (the default's also `samples_rejected` per frame)."""
    out: dict = {}
    with Progress(len(counts) * len(ROWS) * len(samples), f"density {label}", enabled=progress) as bar:
        for n in counts:
            out[str(n)] = {}
            for row, noise in ROWS:
                per: dict = {name: [] for name in built}
                rejected = []
                for s in samples:
                    for name, (pipe, plugins) in built.items():
                        frame = s.to_frame(samples=n, seed=0, noise=noise)
                        depth, _ = run_frame(pipe, plugins, frame)
                        per[name].append(compute_metrics(depth, frame.gt))
                        if name == "default":
                            rejected.append(frame.log.get("samples", {}).get("rejected", 0))
                    bar.step(f"{n} {row} {s.name}")
                res = {name: mean_metrics(m) for name, m in per.items()}
                res["default"]["samples_rejected"] = float(np.mean(rejected))
                out[str(n)][row] = res
    return out


def markdown(res: dict) -> str:
    lines = ["Random samples at several counts, seed 0; MAE / RMSE (m), per-image means; (×) = default against "
             "robust off", ""]
    for label, st in res.items():
        lines += [f"**{label}** ({st['frames']} frames)", "",
                  "| samples | input | default | default, robust off | default ÷ off (MAE / RMSE) | rejected / frame |",
                  "|---|---|---|---|---|---|"]
        for n, rows in st["counts"].items():
            for row, r in rows.items():
                d, o = r["default"], r["default, robust off"]
                lines.append(f"| {n} | {row} | {d['mae']:.4f} / {d['rmse']:.4f} | {o['mae']:.4f} / {o['rmse']:.4f} "
                             f"| ×{d['mae'] / o['mae']:.3f} / ×{d['rmse'] / o['rmse']:.3f} "
                             f"| {d['samples_rejected']:.1f} |")
        lines.append("")
    return "\n".join(lines)


def _counts(text: str) -> list[int]:
    try:
        counts = [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}") from None
    if not counts or min(counts) < 1:
        raise argparse.ArgumentTypeError(f"expected counts of at least 1, got {text!r}")
    return counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path,
                    default=Path(os.environ.get("DEPTHKIT_DATA") or REPO.parent / "shared" / "data"))
    ap.add_argument("--counts", type=_counts, default=[50, 200, 500, 2000], help="samples per frame (default "
                    "50,200,500,2000)")
    ap.add_argument("--limit", type=int, default=None, help="first N frames of each set")
    ap.add_argument("--json", type=Path, default=None, help="write every number here")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    args = ap.parse_args(argv)
    if args.limit is not None and args.limit <= 0:
        print(f"robustness_density: error: --limit: expected a positive number, got {args.limit}", file=sys.stderr)
        return 2
    def compute() -> dict:
        sets = density_sets(args.data, args.limit)
        if not sets:
            raise DataError(f"{args.data}: neither nyu_depth_v2 nor nyu_depth_v2_train is there "
                            "(set --data or DEPTHKIT_DATA)")
        built = {name: build(*PIPELINES[name]) for name in NAMES}
        return {label: {"frames": len(s), "counts": run_counts(s, built, args.counts, label, not args.quiet)}
                for label, s in sets.items()}

    return 0 if run_report("robustness_density", compute, markdown, args.json) is not None else 1


if __name__ == "__main__":
    sys.exit(main())
