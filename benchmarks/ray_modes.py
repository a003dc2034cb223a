"""Ray tasks (what `--backend ray` ships) against a Ray Data pipeline (`map_batches` with stateful actors).

    pip install pandas pyarrow      # Ray Data's own dependencies; not needed by depthkit
    .venv/bin/python benchmarks/ray_modes.py --limit 34 --json benchmarks/ray_modes.json

Issue 10 asks for frames as Ray tasks *or* a Ray Data pipeline, whichever measures better. Both
modes run the same `FrameWorker` (plugins built once per worker process, one thread each) on the
same frames of a local Ray with 2 CPUs, taken in turns (tasks, data, tasks, data, …) so the
machine's noise hits both alike:

- **tasks**: `depthkit.runner.ray_backend.RayBackend` — one Ray task per frame, at most 2×CPUs in
  flight, results taken in completion order and written by the driver in dataset order;
- **data**: `ray.data.from_items(indices).map_batches(FrameActor, batch_size=1, concurrency=CPUs, num_cpus=1)`
  — an actor per CPU holds the `FrameWorker`; each batch is one frame index, and the outcome comes
  back pickled in a binary column. (`ray.data.range` would need a read task, which waits forever
  when the actors hold every CPU of a 2-CPU cluster.)

Reported per run: frames/s over the whole run (each run builds its workers or actors anew, so
start-up is included), the start-up seconds (tasks: workers ready with plugins built; data: until the
first frame came back), and whether every frame's metrics equal the other mode's.
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("DEPTHKIT_DATA") or REPO.parent / "shared" / "data")


class FrameActor:
    """A Ray Data actor: builds one `FrameWorker` and runs one frame index per batch."""

    def __init__(self, spec) -> None:
        from depthkit.runner.worker import FrameWorker, pin_threads

        pin_threads()
        self.worker = FrameWorker(spec, None)

    def __call__(self, batch: dict) -> dict:
        import numpy as np

        outs = [pickle.dumps(self.worker.process(int(i))) for i in batch["id"]]
        return {"id": batch["id"], "outcome": np.array(outs, dtype=object)}


def run_tasks(spec, n: int) -> tuple[float, float, dict]:
    """(seconds until the workers are ready, total seconds for all n frames, {index: record})."""
    from depthkit.runner.ray_backend import RayBackend

    t0 = time.perf_counter()
    backend = RayBackend(spec, None)
    start = time.perf_counter() - t0
    records = {o.index: o.record for o in backend.outcomes(list(range(n)))}
    total = time.perf_counter() - t0
    backend.close()
    return start, total, records


def run_data(spec, n: int, cpus: int) -> tuple[float, float, dict]:
    """(seconds until the first frame came back, total seconds for all n frames, {index: record})."""
    import ray

    t0 = time.perf_counter()
    ds = ray.data.from_items([{"id": i} for i in range(n)], override_num_blocks=n).map_batches(
        FrameActor, fn_constructor_args=(spec,), batch_size=1, concurrency=cpus, num_cpus=1)
    records, first = {}, None
    for row in ds.iter_rows():
        o = pickle.loads(row["outcome"])
        first = first or time.perf_counter() - t0
        records[o.index] = o.record
    return first or 0.0, time.perf_counter() - t0, records


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DATA / "nyu_depth_v2"))
    ap.add_argument("--pipeline", default=str(REPO / "samples" / "nyu.yaml"))
    ap.add_argument("--limit", type=int, default=34)
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=2, help="turns of each mode (interleaved)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    try:
        import ray
        import ray.data  # noqa: F401  (needs pandas and pyarrow)
    except ImportError as err:
        print(f"ray_modes: Ray Data is not installed ({err}); pip install 'ray[data]'", file=sys.stderr)
        return 2

    from depthkit.datasets import open_dataset
    from depthkit.pipeline import Pipeline
    from depthkit.runner.spec import RunSpec
    from depthkit.runner.worker import THREAD_VARS, pin_threads

    pin_threads()
    cpus = 2
    ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False, logging_level="error",
             object_store_memory=300 * 1024 * 1024, runtime_env={"env_vars": {v: "1" for v in THREAD_VARS}})
    ctx = ray.data.DataContext.get_current()
    ctx.enable_progress_bars = False
    ds = open_dataset(args.data, protocol="auto", limit=args.limit)
    pipe = Pipeline.from_file(args.pipeline)
    spec = RunSpec(dataset=ds, pipeline=pipe.resolved_data(), sampling={"samples": args.samples, "seed": 0},
                   keep_errors=False)
    n = len(ds)
    rows, recs = [], {}
    for r in range(args.rounds):
        for mode in ("tasks", "data") if r % 2 == 0 else ("data", "tasks"):
            print(f"ray_modes: round {r + 1}, {mode}, {n} frames", file=sys.stderr, flush=True)
            start, total, records = run_tasks(spec, n) if mode == "tasks" else run_data(spec, n, cpus)
            rows.append({"round": r + 1, "mode": mode, "frames": n, "startup_seconds": start, "total_seconds": total,
                         "frames_per_second": n / total})
            recs.setdefault(mode, records)
    ray.shutdown()
    same = recs["tasks"] == recs["data"]
    med = {m: statistics.median(x["frames_per_second"] for x in rows if x["mode"] == m) for m in ("tasks", "data")}
    load = os.getloadavg()
    print(f"\n{Path(args.pipeline).name}, {n} NYU frames, {args.samples} samples, local Ray with {cpus} CPUs; "
          f"load average {load[0]:.1f} at the end\n")
    print("| round | mode | frames/s (start-up included) | total s | start-up s |")
    print("|---|---|---|---|---|")
    for x in rows:
        print(f"| {x['round']} | {x['mode']} | {x['frames_per_second']:.3f} | {x['total_seconds']:.1f} | "
              f"{x['startup_seconds']:.1f} |")
    print(f"\nmedian frames/s: tasks {med['tasks']:.3f}, data {med['data']:.3f} (data ÷ tasks "
          f"{med['data'] / med['tasks']:.2f}); per-frame metrics identical: {'yes' if same else 'NO'}")
    if args.json:
        Path(args.json).write_text(json.dumps({"pipeline": args.pipeline, "limit": n, "samples": args.samples,
                                               "load_average_end": load, "rows": rows, "median_fps": med,
                                               "identical": same}, indent=2) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
