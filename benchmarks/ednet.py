"""Learned models over their weight-free prior, with and without SMD, at several sample counts (issue 14's table).

    .venv/bin/python benchmarks/ednet.py [--data ../shared/data/nyu_depth_v2] [--samples 50 100 200 500] [--seed 0]
        [--checkpoint LABEL=PATH ...] [--val] [--no-smd] [--limit N] [--speed] [--json PATH]

Rows: the guided prior alone (segment.felzenszwalb → predict.guided, `samples/nyu.yaml`), each
checkpoint fed the prior it was trained with (its stored `prior` stages, e.g. felzenszwalb → guided,
then `predict.ednet` or `predict.ma`, chosen from the architecture stored in it), and linear
interpolation. Columns: MAE and RMSE of each alone, and followed by the SMD chain
project.pinhole → triangulate.grid → deform.smd → rasterize.raycast (with the felzenszwalb
segments as objects), at every `--samples` count. Figures are per-image means over the NYU test
frames (Ma et al. protocol, `protocol=auto`), samples drawn with `--seed` as `depthkit evaluate`
draws them; `--val` scores the held-out training scene instead (the 60 evenly spaced frames of
`office_0011` in `../shared/data/nyu_depth_v2_train` that the trainer validates on), which is where
configurations are chosen. Stages shared by several rows (the segmentation, the guided prior) run
once per frame and their result is reused, so the rows see the same inputs and the same load.
`--speed` adds parameter counts and CPU milliseconds per 304×228 frame (one thread) of the
architectures. Prints Markdown tables; `--json PATH` writes every figure. Progress on stderr.
"""
from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)

SEGMENT = {"stage": "segment", "plugin": "felzenszwalb"}
GUIDED = {"stage": "predict", "plugin": "guided", "params": {"use": "labels"}}
LINEAR = {"stage": "predict", "plugin": "linear"}
SMD_TAIL = [
    {"stage": "project", "plugin": "pinhole"},
    {"stage": "triangulate", "plugin": "grid"},
    {"stage": "deform", "plugin": "smd", "params": {"iterations": 10}},
    {"stage": "rasterize", "plugin": "raycast"},
]
VAL_SCENE, VAL_FRAMES = "office_0011", 60
SPEED_SPECS = [
    ("EDNet-32, φ=0", {"name": "ednet", "variant": 32}),
    ("EDNet-38, φ=0", {"name": "ednet", "variant": 38}),
    ("EDNet-44, φ=0", {"name": "ednet", "variant": 44}),
    ("EDNet-32, φ=1", {"name": "ednet", "variant": 32, "phi": 1}),
    ("EDNet-44, φ=1", {"name": "ednet", "variant": 44, "phi": 1}),
    ("EDNet-32, φ=0, base width 16, 5 ch, confidence (shipped)",
     {"name": "ednet", "variant": 32, "base_width": 16, "in_channels": 5, "residual": True, "confidence": True}),
    ("Ma ResNet-18", {"name": "ma", "layers": 18}),
    ("Ma ResNet-18, 5 ch, confidence",
     {"name": "ma", "layers": 18, "in_channels": 5, "residual": True, "confidence": True}),
    ("Ma ResNet-50", {"name": "ma", "layers": 50}),
]


def speed_table(repeats: int = 5) -> list[dict]:
    """Parameters and median CPU ms per 304×228 frame (batch 1, one thread, no grad), models taken in turns."""
    import torch

    from depthkit.models.net import DepthCompletionNet, count_parameters

    torch.set_num_threads(1)
    rgb, sparse, ones = torch.rand(1, 3, 228, 304), torch.zeros(1, 1, 228, 304), torch.ones(1, 1, 228, 304)
    models, times = [], {}
    for label, spec in SPEED_SPECS:
        torch.manual_seed(0)
        model = DepthCompletionNet(spec).eval()
        models.append((label, model, ones if model.uses_prior else None))
    with torch.no_grad():
        for _label, model, prior in models:
            for _ in range(2):
                model(rgb, sparse, prior)
        for _ in range(repeats):
            for label, model, prior in models:
                t0 = time.perf_counter()
                model(rgb, sparse, prior)
                times.setdefault(label, []).append(1000 * (time.perf_counter() - t0))
    rows = [{"model": label, "spec": model.spec, "parameters": count_parameters(model),
             "cpu_ms": statistics.median(times[label])}
            for label, model, _ in models]
    for r in rows:
        print(f"speed: {r['model']}: {r['parameters']:,} parameters, {r['cpu_ms']:.0f} ms", file=sys.stderr)
    return rows


def checkpoint_chain(path: str) -> list[dict]:
    """The stages that feed a checkpoint its prior, then the checkpoint's own predict stage."""
    from depthkit.models.checkpoint import read_checkpoint
    from depthkit.models.net import normalise_spec

    spec = normalise_spec(read_checkpoint(path)["spec"])
    prior = [{"stage": s["stage"], "plugin": s["plugin"], "params": s["params"]} for s in (spec["prior"] or [])]
    own = {"stage": "predict", "plugin": spec["name"], "params": {"checkpoint": path, "device": "cpu"}}
    if prior and prior[0]["stage"] != "segment":
        prior = [SEGMENT, *prior]  # SMD needs the segments as objects
    return [*(prior or [SEGMENT]), own]


class ChainRunner:
    """Runs stage chains on one frame, sharing common prefixes (each shared stage runs once)."""

    def __init__(self, frame) -> None:
        self.memo: dict[str, tuple] = {"[]": (frame, 0.0)}

    def run(self, stages: list[dict]) -> tuple:
        """(frame after `stages`, seconds of the whole chain: shared stages counted in full)."""
        from depthkit.pipeline import Pipeline

        keys = [json.dumps(stages[:i], sort_keys=True, default=str) for i in range(len(stages) + 1)]
        start = max(i for i, k in enumerate(keys) if k in self.memo)
        frame, seconds = self.memo[keys[start]]
        for i in range(start, len(stages)):
            frame = copy.deepcopy(frame) if i == start else frame
            pipe = Pipeline.from_data([stages[i]])
            t0 = time.perf_counter()
            pipe.run(frame, pipe.build(frame.available()))
            seconds += time.perf_counter() - t0
            if not frame.clouds:  # keep the predictions (not the meshes) for the rows that share them
                self.memo[keys[i + 1]] = (copy.deepcopy(frame), seconds)
        return frame, seconds


def open_frames(args: argparse.Namespace):
    from depthkit.datasets import open_dataset

    if not args.val:
        return open_dataset(args.data, protocol="auto", limit=args.limit)
    import numpy as np

    ds = open_dataset(args.val_data, protocol="auto")
    scene = [i for i, s in enumerate(ds.scenes) if s == VAL_SCENE]
    pick = np.linspace(0, len(scene) - 1, VAL_FRAMES).round().astype(int)
    frames = ds.subset([scene[i] for i in pick])
    return frames.subset(range(args.limit)) if args.limit else frames


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "nyu_depth_v2"),
                    help="test frames (NYU folder)")
    ap.add_argument("--val-data", default=str(REPO.parent / "shared" / "data" / "nyu_depth_v2_train"),
                    help="training folder whose office_0011 frames --val scores")
    ap.add_argument("--val", action="store_true",
                    help=f"score the validation scene ({VAL_FRAMES} frames of {VAL_SCENE})")
    ap.add_argument("--samples", type=int, nargs="+", default=[50, 100, 200, 500], help="sparse sample counts")
    ap.add_argument("--seed", type=int, default=0, help="sampling seed")
    ap.add_argument("--limit", type=int, default=None, help="first N frames only")
    ap.add_argument("--checkpoint", action="append", default=[], metavar="LABEL=PATH",
                    help="a trained model (repeatable)")
    ap.add_argument("--no-smd", action="store_true", help="skip the SMD columns")
    ap.add_argument("--speed", action="store_true", help="add the parameter / CPU-time table")
    ap.add_argument("--json", default=None, help="write every figure to this JSON file")
    args = ap.parse_args(argv)

    import torch

    from depthkit.metrics import compute_metrics, mean_metrics
    from depthkit.progress import Progress

    torch.set_num_threads(1)
    rows = [("guided prior alone (samples/nyu.yaml)", [SEGMENT, GUIDED])]
    for item in args.checkpoint:
        label, _, path = item.rpartition("=")
        rows.append((label, checkpoint_chain(path)))
    rows.append(("linear interpolation", [SEGMENT, LINEAR]))
    frames = open_frames(args)
    variants = [("", [])] + ([] if args.no_smd else [(" + SMD", SMD_TAIL)])
    per: dict[tuple[str, int, str], list[dict]] = {}
    secs: dict[tuple[str, int, str], list[float]] = {}
    with Progress(len(frames) * len(args.samples), "ednet benchmark", unit="frame") as bar:
        for item in frames:
            for n in args.samples:
                runner = ChainRunner(item.to_frame(samples=n, seed=args.seed))
                for label, chain in rows:
                    for suffix, tail in variants:
                        frame, seconds = runner.run(chain + tail)
                        per.setdefault((label, n, suffix), []).append(compute_metrics(frame.result_depth(), frame.gt))
                        secs.setdefault((label, n, suffix), []).append(seconds)
                bar.step(item.name)
    out: dict = {"data": args.val_data if args.val else args.data, "frames": len(frames),
                 "split": f"validation scene {VAL_SCENE}" if args.val else "test", "seed": args.seed,
                 "samples": args.samples, "chains": {label: chain for label, chain in rows}, "rows": []}
    for n in args.samples:
        for label, _ in rows:
            row = {"method": label, "samples": n}
            for suffix, _ in variants:
                m = mean_metrics(per[(label, n, suffix)])
                tag = "smd_" if suffix else ""
                row.update({f"{tag}{k}": m[k] for k in ("mae", "rmse", "rel", "delta1")})
                row[f"{tag}seconds_per_frame"] = statistics.mean(secs[(label, n, suffix)])
            out["rows"].append(row)
    where = f"{VAL_SCENE} (validation scene, {len(frames)} frames)" if args.val else f"{len(frames)} NYU test frames"
    print(f"\n{where}, seed {args.seed}, per-image means; s/frame is the whole chain's wall time\n")
    smd_head = "" if args.no_smd else " + SMD: MAE | + SMD: RMSE |"
    print(f"| samples | method | MAE | RMSE |{smd_head} s/frame |\n"
          f"|---|---|---|---|{'' if args.no_smd else '---|---|'}---|")
    for r in out["rows"]:
        smd = "" if args.no_smd else f" {r['smd_mae']:.4f} | {r['smd_rmse']:.4f} |"
        s = r["smd_seconds_per_frame"] if not args.no_smd else r["seconds_per_frame"]
        print(f"| {r['samples']} | {r['method']} | {r['mae']:.4f} | {r['rmse']:.4f} |{smd} {s:.2f} |")
    if args.speed:
        out["speed"] = speed_table()
        print("\n| model | parameters | CPU ms / 304×228 frame (1 thread) |\n|---|---|---|")
        for r in out["speed"]:
            print(f"| {r['model']} | {r['parameters']:,} | {r['cpu_ms']:.0f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
