"""How much a per-pixel choice among weight-free predictors could gain over the guided prior (issue 14 diagnosis).

    .venv/bin/python benchmarks/ednet_oracle.py [--val] [--samples 200] [--seed 0] [--limit N] [--json PATH]

For each frame (the NYU test frames, or with `--val` the 60 frames of the held-out training scene
`office_0011` that the trainer validates on), samples drawn as `depthkit evaluate` draws them, it runs
the weight-free predictors guided (felzenszwalb → guided, `samples/nyu.yaml`), linear and nearest, and
scores per-image means of:
- each predictor alone;
- constant blends w·guided + (1 − w)·linear (w = 0.25, 0.5, 0.75);
- the per-image oracle (the better of guided / linear for each whole frame, chosen with the ground truth);
- the per-pixel oracles min(|guided − gt|, |linear − gt|) and over all three: the most any learned
  per-pixel choice among them could gain (an upper bound; a network that predicts the choice gets less);
- how the guided error is spread: share of its absolute error in the worst 1 % / 5 % / 20 % of pixels, and
  the MAE left if those pixels were exact.
Prints a Markdown table; `--json PATH` writes every figure. Progress on stderr.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)

SEGMENT = {"stage": "segment", "plugin": "felzenszwalb"}
CHAINS = {
    "guided": [SEGMENT, {"stage": "predict", "plugin": "guided", "params": {"use": "labels"}}],
    "linear": [SEGMENT, {"stage": "predict", "plugin": "linear"}],
    "nearest": [SEGMENT, {"stage": "predict", "plugin": "nearest"}],
}


def frame_errors(preds: dict, gt) -> dict[str, float]:
    """Per-image figures of one frame: each row's MAE and RMSE over gt > 0 pixels (metres)."""
    import numpy as np

    valid = gt > 0
    g = gt[valid]
    err = {k: np.abs(np.asarray(v, np.float64)[valid] - g) for k, v in preds.items()}
    signed = {k: np.asarray(v, np.float64)[valid] - g for k, v in preds.items()}
    rows: dict[str, np.ndarray] = dict(err)
    for w in (0.25, 0.5, 0.75):
        rows[f"blend w={w}"] = np.abs(w * signed["guided"] + (1 - w) * signed["linear"])
    rows["oracle per image (guided | linear)"] = min((err["guided"], err["linear"]), key=lambda e: float(e.mean()))
    rows["oracle per pixel (guided | linear)"] = np.minimum(err["guided"], err["linear"])
    rows["oracle per pixel (guided | linear | nearest)"] = np.minimum.reduce([err["guided"], err["linear"],
                                                                              err["nearest"]])
    out = {}
    for k, e in rows.items():
        out[f"{k}:mae"] = float(e.mean())
        out[f"{k}:rmse"] = float(np.sqrt((e**2).mean()))
    e = np.sort(err["guided"])[::-1]
    total = float(e.sum())
    for share in (0.01, 0.05, 0.20):
        n = max(1, int(round(share * e.size)))
        out[f"guided error share in worst {int(share * 100)} %"] = float(e[:n].sum() / total) if total > 0 else 0.0
        out[f"guided MAE if worst {int(share * 100)} % exact"] = float(e[n:].sum() / e.size)
    out["guided better pixel share"] = float(np.mean(err["guided"] < err["linear"]))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "nyu_depth_v2"),
                    help="test frames (NYU folder)")
    ap.add_argument("--val-data", default=str(REPO.parent / "shared" / "data" / "nyu_depth_v2_train"),
                    help="training folder whose office_0011 frames --val scores")
    ap.add_argument("--val", action="store_true", help="score the validation scene (60 frames of office_0011)")
    ap.add_argument("--samples", type=int, default=200, help="sparse sample count")
    ap.add_argument("--seed", type=int, default=0, help="sampling seed")
    ap.add_argument("--limit", type=int, default=None, help="first N frames only")
    ap.add_argument("--json", default=None, help="write every figure to this JSON file")
    args = ap.parse_args(argv)

    import statistics

    from ednet import ChainRunner, open_frames

    from depthkit.progress import Progress

    frames = open_frames(args)
    per: list[dict[str, float]] = []
    with Progress(len(frames), "oracle", unit="frame") as bar:
        for item in frames:
            runner = ChainRunner(item.to_frame(samples=args.samples, seed=args.seed))
            preds, gt = {}, None
            for name, chain in CHAINS.items():
                frame, _ = runner.run(chain)
                preds[name], gt = frame.result_depth(), frame.gt
            per.append(frame_errors(preds, gt))
            bar.step(item.name)
    mean = {k: statistics.mean(p[k] for p in per) for k in per[0]}
    split = "validation scene office_0011" if args.val else "test"
    print(f"\n{len(frames)} frames ({split}), {args.samples} samples, seed {args.seed}, per-image means\n")
    print("| method | MAE | RMSE | MAE / guided |\n|---|---|---|---|")
    names = [k[:-4] for k in mean if k.endswith(":mae")]
    for k in names:
        print(f"| {k} | {mean[k + ':mae']:.4f} | {mean[k + ':rmse']:.4f} | "
              f"{mean[k + ':mae'] / mean['guided:mae']:.3f} |")
    print("\n| guided error spread | value |\n|---|---|")
    for k, v in mean.items():
        if ":" not in k:
            print(f"| {k} | {v:.4f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"split": split, "frames": len(frames), "samples": args.samples,
                                               "seed": args.seed, "chains": CHAINS, "mean": mean,
                                               "per_frame": per}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
