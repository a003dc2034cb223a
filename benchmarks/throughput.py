"""Throughput of `depthkit evaluate` on the runner's backends: in-process, a 2-worker local pool, Ray with 2 CPUs.

    .venv/bin/python benchmarks/throughput.py --limit 34 --json benchmarks/throughput.json

For each pipeline — `samples/nyu.yaml` (304×228), `samples/nyu-ednet.yaml` (EDNet + SMD, 304×228)
and a 640×480 mesh pipeline (nyu.yaml + project/grid/smd/raycast, `--protocol none`) — it runs
the same frames with `--jobs 1`, `--jobs 2` and `--backend ray` (a local Ray with 2 CPUs, started
once for the whole benchmark), taken in turns in one process tree so the machine's noise hits
all three alike. Reported per run: frames/s once started (frames ÷ seconds after the workers
are ready; lazy imports and model loads in each worker's first frame count here), start-up
seconds (worker processes up and plugins built; for Ray the Ray start is reported once, apart,
and Ray keeps its worker processes between runs as a long-lived cluster does), peak RSS of the busiest worker
(MiB), speed-up over `--jobs 1`, and whether every frame's metrics equal `--jobs 1`'s (they must: results are
backend-independent).

    .venv/bin/python benchmarks/throughput.py --startup --limit 16 --json benchmarks/throughput_startup.json

`--startup` measures what a user waits for instead: the whole `depthkit evaluate samples/nyu.yaml` command
(a fresh process each time, `--jobs 1`, `--jobs 2`, `--backend ray` starting its own local Ray), taken
in turns `--repeats` times. Start-up = the command's wall time minus the seconds its frames ran
(`timings.json` `run_seconds`): interpreter and imports, the dataset, worker processes or the Ray start,
plugin builds, and the report files; the runner's own share (workers or Ray up) is `startup_seconds`.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("DEPTHKIT_DATA") or REPO.parent / "shared" / "data")
MESH_TAIL = [{"stage": "project", "plugin": "pinhole"}, {"stage": "triangulate", "plugin": "grid"},
             {"stage": "deform", "plugin": "smd", "params": {"iterations": 10}},
             {"stage": "rasterize", "plugin": "raycast"}]


def pipelines() -> dict[str, tuple[list[dict], str]]:
    """name -> (stages, protocol)."""
    from depthkit.pipeline import Pipeline

    nyu = Pipeline.from_file(REPO / "samples" / "nyu.yaml").to_data()
    ednet = Pipeline.from_file(REPO / "samples" / "nyu-ednet.yaml").to_data()
    return {"nyu.yaml (304×228)": (nyu, "auto"), "nyu-ednet.yaml (EDNet + SMD, 304×228)": (ednet, "auto"),
            "mesh 640×480 (nyu.yaml + project/grid/smd/raycast)": (nyu + MESH_TAIL, "none")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DATA / "nyu_depth_v2"))
    ap.add_argument("--limit", type=int, default=34, help="frames per run (34 = all the shared NYU frames)")
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--only", default="", help="run only pipelines whose name contains this text")
    ap.add_argument("--no-ray", action="store_true", help="skip the Ray column")
    ap.add_argument("--json", default=None, help="write every figure to this JSON file")
    ap.add_argument("--startup", action="store_true",
                    help="measure whole commands' start-up (jobs 1, jobs 2, Ray) instead of the steady frames/s")
    ap.add_argument("--repeats", type=int, default=3, help="with --startup: runs of each command, taken in turns")
    args = ap.parse_args(argv)
    if args.startup:
        return startup_table(args)

    from depthkit.datasets import open_dataset
    from depthkit.evaluation import run_evaluation
    from depthkit.pipeline import Pipeline
    from depthkit.runner.worker import THREAD_VARS, pin_threads

    pin_threads()
    ray_init = None
    configs = [("jobs 1", {"jobs": 1}), ("jobs 2", {"jobs": 2})]
    if not args.no_ray:
        import ray

        t0 = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="error",
                 object_store_memory=200 * 1024 * 1024, runtime_env={"env_vars": {v: "1" for v in THREAD_VARS}})
        ray_init = time.perf_counter() - t0
        configs.append(("ray 2 CPUs", {"backend": "ray"}))
    rows = []
    for name, (stages, protocol) in pipelines().items():
        if args.only and args.only not in name:
            continue
        ds = open_dataset(args.data, protocol=protocol, limit=args.limit)
        # warm the driver's imports (torch, Open3D, scikit-image) so jobs 1 does not pay them in its first frame
        run_evaluation(Pipeline.from_data(stages), ds[:1], {"samples": args.samples, "seed": 0}, progress=False,
                       keep_errors=False)
        ref = None
        for label, opts in configs:
            print(f"throughput: {name}, {label}, {len(ds)} frames", file=sys.stderr, flush=True)
            summary, report = run_evaluation(Pipeline.from_data(stages, source=name), ds,
                                             {"samples": args.samples, "seed": 0}, progress=False, keep_errors=False,
                                             **opts)
            ex = report.execution
            same = ref is None or summary["per_frame"] == ref
            ref = ref or summary["per_frame"]
            rows.append({"pipeline": name, "config": label, "frames": ex["ran"], "failed": len(summary["failed"]),
                         "frames_per_second": ex["frames_per_second"], "startup_seconds": ex["startup_seconds"],
                         "seconds_per_frame": ex["seconds_per_frame"], "cpu_seconds": ex["cpu_seconds"],
                         "peak_rss_mb": max(ex["peak_rss_mb"].values()) if ex["peak_rss_mb"] else None,
                         "workers": len(ex["peak_rss_mb"]), "identical_to_jobs_1": same, "mae": summary["mae"]})
    if ray_init is not None:
        import ray

        ray.shutdown()
    base = {r["pipeline"]: r["frames_per_second"] for r in rows if r["config"] == "jobs 1"}
    pool = {r["pipeline"]: r["frames_per_second"] for r in rows if r["config"] == "jobs 2"}
    for r in rows:
        r["speedup_vs_jobs_1"] = r["frames_per_second"] / base[r["pipeline"]] if base.get(r["pipeline"]) else None
        r["vs_local_pool"] = r["frames_per_second"] / pool[r["pipeline"]] if r["config"].startswith("ray") else None
    load = os.getloadavg()
    print(f"\n{args.limit} NYU frames, {args.samples} samples, seed 0; machine: {os.cpu_count()} cores, "
          f"load average {load[0]:.1f} at the end"
          + (f"; local Ray start {ray_init:.1f} s (once)" if ray_init else "") + "\n")
    print("| pipeline | backend | frames/s | × jobs 1 | Ray ÷ pool | start-up s | s/frame | peak RSS/worker MiB | "
          "same as jobs 1 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        vs = f"{r['vs_local_pool']:.2f}" if r["vs_local_pool"] else ""
        print(f"| {r['pipeline']} | {r['config']} | {r['frames_per_second']:.3f} | "
              f"{r['speedup_vs_jobs_1']:.2f} | {vs} | "
              f"{r['startup_seconds']:.1f} | {r['seconds_per_frame']:.3f} | {r['peak_rss_mb']:.0f} | "
              f"{'yes' if r['identical_to_jobs_1'] else 'NO'} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"limit": args.limit, "samples": args.samples,
                                               "ray_init_seconds": ray_init, "load_average_end": load, "rows": rows},
                                              indent=2) + "\n")
    return 0 if all(r["identical_to_jobs_1"] for r in rows) else 1


def run_command(jobs: str, backend: str, args: argparse.Namespace, out: Path) -> dict:
    """One `depthkit evaluate samples/nyu.yaml` in a fresh process: its wall seconds and timings.json figures."""
    import shutil
    import subprocess

    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "depthkit.cli.main", "-q", "evaluate", str(REPO / "samples" / "nyu.yaml"),
           "--dataset", args.data, "--limit", str(args.limit), "--samples", str(args.samples), "--jobs", jobs,
           "--backend", backend, "--out", str(out)]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"throughput: {' '.join(cmd[3:])} failed: {done.stderr.strip()[-300:]}")
    ex = json.loads((out / "timings.json").read_text())
    return {"wall_seconds": wall, "run_seconds": ex["run_seconds"], "runner_startup_seconds": ex["startup_seconds"],
            "startup_seconds": wall - ex["run_seconds"], "frames_per_second": ex["frames_per_second"],
            "jobs": ex["jobs"]}


def startup_table(args: argparse.Namespace) -> int:
    """`--startup`: whole commands of jobs 1, jobs 2 and Ray, `--repeats` times in turns; medians in a table."""
    import statistics
    import tempfile

    configs = [("jobs 1", "1", "local"), ("jobs 2", "2", "local"), ("ray 2 CPUs", "2", "ray")]
    runs: dict[str, list[dict]] = {label: [] for label, _, _ in configs}
    with tempfile.TemporaryDirectory(prefix="depthkit-startup-") as tmp:
        for r in range(args.repeats):
            for label, jobs, backend in configs:
                print(f"throughput: start-up, {label}, run {r + 1}/{args.repeats}", file=sys.stderr, flush=True)
                runs[label].append(run_command(jobs, backend, args, Path(tmp) / "out"))
    keys = ("wall_seconds", "startup_seconds", "runner_startup_seconds", "run_seconds", "frames_per_second")
    rows = [{"config": label, "runs": runs[label], **{k: statistics.median(x[k] for x in runs[label]) for k in keys}}
            for label, _, _ in configs]
    base = rows[0]["wall_seconds"]
    load = os.getloadavg()
    print(f"\n`depthkit evaluate samples/nyu.yaml`, {args.limit} NYU frames, {args.samples} samples; medians of "
          f"{args.repeats} runs in turns; machine: {os.cpu_count()} cores, load average {load[0]:.1f} at the end\n")
    print("| command | whole command s | start-up s | of it workers / Ray up s | frames s | frames/s | wall × jobs 1 |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['config']} | {r['wall_seconds']:.1f} | {r['startup_seconds']:.1f} | "
              f"{r['runner_startup_seconds']:.1f} | "
              f"{r['run_seconds']:.1f} | {r['frames_per_second']:.2f} | {base / r['wall_seconds']:.2f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"limit": args.limit, "samples": args.samples, "repeats": args.repeats,
                                               "load_average_end": load, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
