"""Weight-free predictors and segmenters on the real NYU frames (issue 4's benchmark).

    .venv/bin/python benchmarks/nyu_accuracy.py [--data ../shared/data/nyu_depth_v2] [--samples 50 100 200 500]
                                               [--seeds 0] [--all] [--limit N] [--json PATH]

Protocol (NOTES.md "Evaluation protocol"): Ma et al. crop 304×228, exactly N samples
drawn from valid ground truth with `sample_seed(seed, frame)`, metrics over gt > 0,
per-image means (what the papers report) and pooled figures.

Every configuration is a `depthkit.pipeline.Pipeline` (segment? + predict [+ the SMD
chain project.pinhole → triangulate.grid → deform.smd → rasterize.raycast]); `default`
is `samples/nyu.yaml` read from disk. All configurations run frame by frame side by side,
so their timings share the machine's load; `x linear` is each one's segment+predict time
over `predict.linear`'s in the same run. Seconds are wall-clock on a shared CPU (noisy);
the CPU column (this process's CPU time per frame, whole pipeline) is less load-dependent.

Default grid (about 5–10 minutes on 2 shared cores): at every sample count, nearest,
linear, per-object (Felzenszwalb) and the default pipeline; at 200 samples also
predict.guided with every mask source (none, ground-truth label components, SLIC,
geometric), per-object on ground-truth components, Levin colorization, and linear /
default + SMD.
`--all`: seeds 0–2, every predictor with every mask source, each with and without SMD
(hours: SMD costs ~2–3 s per frame).
Prints a Markdown table on stdout, progress on stderr; `--json PATH` writes every row.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)
from depthkit.metrics import PooledMetrics, compute_metrics, mean_metrics  # noqa: E402
from depthkit.pipeline import Pipeline  # noqa: E402

SEGMENTERS: dict[str, dict | None] = {
    "none": None,
    "gt": {"stage": "segment", "plugin": "labels", "params": {"components": True}},
    "felzenszwalb": {"stage": "segment", "plugin": "felzenszwalb"},
    "slic": {"stage": "segment", "plugin": "slic"},
    "geometric": {"stage": "segment", "plugin": "geometric"},
}
PREDICTORS: dict[str, dict] = {
    "nearest": {"stage": "predict", "plugin": "nearest"},
    "linear": {"stage": "predict", "plugin": "linear"},
    "per-object": {"stage": "predict", "plugin": "per-object"},
    "guided": {"stage": "predict", "plugin": "guided"},
    "colorization": {"stage": "predict", "plugin": "colorization"},
}
SMD_CHAIN = [
    {"stage": "project", "plugin": "pinhole"},
    {"stage": "triangulate", "plugin": "grid"},
    {"stage": "deform", "plugin": "smd", "params": {"iterations": 10}},
    {"stage": "rasterize", "plugin": "raycast"},
]
DEFAULT_FILE = REPO / "samples" / "nyu.yaml"


def config(predictor: str, segmenter: str, smd: bool) -> tuple[str, list[dict]]:
    """(name, stage list) of one grid cell; per-object without masks is skipped by the caller."""
    stages = [] if SEGMENTERS[segmenter] is None else [dict(SEGMENTERS[segmenter])]
    stages.append(dict(PREDICTORS[predictor]))
    if smd:
        stages += [dict(s) for s in SMD_CHAIN]
    name = predictor + ("" if segmenter == "none" else f" [{segmenter}]") + (" + SMD" if smd else "")
    return name, stages


def default_pipeline(smd: bool = False) -> tuple[str, Pipeline]:
    pipe = Pipeline.from_file(DEFAULT_FILE)
    if smd:
        pipe = Pipeline.from_data(pipe.to_data() + SMD_CHAIN, source=str(DEFAULT_FILE))
    return ("default (samples/nyu.yaml)" + (" + SMD" if smd else "")), pipe


def grid(samples: int, full: bool) -> list[tuple[str, Pipeline]]:
    """The configurations run at one sample count."""
    out: list[tuple[str, Pipeline]] = []
    if full:
        for smd in (False, True):
            for pred in PREDICTORS:
                for seg in SEGMENTERS:
                    if pred == "per-object" and seg == "none":
                        continue
                    name, stages = config(pred, seg, smd)
                    out.append((name, Pipeline.from_data(stages)))
            out.append(default_pipeline(smd))
        return out
    for pred, seg in (("nearest", "none"), ("linear", "none"), ("per-object", "felzenszwalb")):
        name, stages = config(pred, seg, False)
        out.append((name, Pipeline.from_data(stages)))
    out.append(default_pipeline(False))
    if samples == 200:
        for pred, seg in (("colorization", "none"), ("guided", "none"), ("guided", "gt"), ("guided", "slic"),
                          ("guided", "geometric"), ("per-object", "gt")):
            name, stages = config(pred, seg, False)
            out.append((name, Pipeline.from_data(stages)))
        name, stages = config("linear", "none", True)
        out.append((name, Pipeline.from_data(stages)))
        out.append(default_pipeline(True))
    return out


def run_grid(dataset, samples: int, seed: int, configs: list[tuple[str, Pipeline]]) -> list[dict]:
    """Run every configuration on every frame (interleaved); one result row per configuration."""
    per: dict[str, list[dict]] = {name: [] for name, _ in configs}
    pooled = {name: PooledMetrics() for name, _ in configs}
    seg_pred = {name: 0.0 for name, _ in configs}
    total = {name: 0.0 for name, _ in configs}
    cpu = {name: 0.0 for name, _ in configs}
    built: dict[str, list] = {}
    for name, pipe in configs:  # warm-up on the first frame (imports, caches): not timed, not scored
        frame = dataset[0].to_frame(samples=samples, seed=seed)
        built[name] = pipe.build(frame.available())
        pipe.run(frame, built[name])
    t_start = time.perf_counter()
    for i, item in enumerate(dataset):
        for name, pipe in configs:
            frame = item.to_frame(samples=samples, seed=seed)
            t0, c0 = time.perf_counter(), time.process_time()
            pipe.run(frame, built[name])
            total[name] += time.perf_counter() - t0
            cpu[name] += time.process_time() - c0
            seg_pred[name] += sum(s for k, s in frame.log["seconds"].items()
                                  if k.split(".")[0] in ("segment", "edge", "predict"))
            pred = frame.result_depth()
            m = compute_metrics(pred, frame.gt)
            per[name].append(m)
            pooled[name].add(pred, frame.gt)
        print(f"nyu_accuracy: N={samples} seed={seed} frame {i + 1}/{len(dataset)} ({item.name}) "
              f"{time.perf_counter() - t_start:.0f} s", file=sys.stderr, flush=True)
    n = len(dataset)
    rows = []
    lin_name = "linear"
    for name, pipe in configs:
        mean = mean_metrics(per[name])
        rows.append({
            "config": name, "samples": samples, "seed": seed, "frames": n, "pipeline": pipe.to_data(),
            **{k: mean[k] for k in ("mae", "rmse", "rel", "delta1")},
            "pooled": {k: v for k, v in pooled[name].result().items() if k in ("mae", "rmse", "rel", "delta1")},
            "seg_pred_seconds": seg_pred[name] / n, "seconds": total[name] / n, "cpu_seconds": cpu[name] / n,
            "per_frame_mae": [m["mae"] for m in per[name]],
        })
    if lin_name in seg_pred and seg_pred[lin_name] > 0:
        for r in rows:
            r["x_linear"] = r["seg_pred_seconds"] / (seg_pred[lin_name] / n)
    return rows


def markdown(rows: list[dict]) -> str:
    head = ("| config | N | seed | MAE | RMSE | REL | δ1 | pooled MAE | pooled RMSE | seg+pred s/frame | x linear | "
            "total s/frame | total CPU s/frame |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        p = r["pooled"]
        ratio = f"{r['x_linear']:.1f}" if "x_linear" in r else ""
        lines.append(f"| {r['config']} | {r['samples']} | {r['seed']} | {r['mae']:.4f} | {r['rmse']:.4f} | "
                     f"{r['rel']:.4f} | "
                     f"{r['delta1']:.4f} | {p['mae']:.4f} | {p['rmse']:.4f} | {r['seg_pred_seconds']:.3f} | {ratio} | "
                     f"{r['seconds']:.3f} | {r['cpu_seconds']:.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "nyu_depth_v2"))
    ap.add_argument("--samples", type=int, nargs="+", default=[50, 100, 200, 500])
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="default 0 (0 1 2 with --all)")
    ap.add_argument("--all", action="store_true", help="every predictor x mask source x SMD, seeds 0-2 (hours)")
    ap.add_argument("--limit", type=int, default=None, help="first N frames only")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    from depthkit.datasets import open_dataset
    from depthkit.errors import DepthkitError

    seeds = args.seeds if args.seeds is not None else ([0, 1, 2] if args.all else [0])
    try:
        dataset = open_dataset(args.data, limit=args.limit)
        rows: list[dict] = []
        for seed in seeds:
            for n in args.samples:
                rows += run_grid(dataset, n, seed, grid(n, args.all))
    except DepthkitError as err:
        print(f"nyu_accuracy: error: {err}", file=sys.stderr)
        return err.exit_code
    print(markdown(rows))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"data": args.data, "rows": rows}, indent=1))
        print(f"nyu_accuracy: wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
