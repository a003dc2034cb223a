"""Did a trained prior-fed model learn anything, even on its own training scenes? (issue 14 diagnosis)

    .venv/bin/python benchmarks/ednet_fit.py CONFIG.yaml --checkpoint LABEL=PATH ... [--frames 60] [--json PATH]

For each checkpoint, per-image MAE / RMSE (metres) of its prior alone and of the model, on
- `--frames` evenly spaced *training* frames, each at its cached draw 0 (the augmentation geometry,
  sample count and prior the trainer's prior cache holds for it; no flip, no colour jitter), and
- the validation frames (centre crop, `val_samples` samples as `depthkit evaluate` draws them),
read through the trainer's own prior cache of CONFIG (built when missing). A model that beats its
prior on training frames but not on validation has learned scene-specific corrections; one that does
neither has fitted nothing. Prints a Markdown table; `--json PATH` writes every figure.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)


def cached_inputs(cache, sample, crop, draw):
    """(rgb 1×3×H×W, sparse, prior 1×1×H×W tensors, gt H×W, prior H×W) of `sample`'s cached draw `draw`
    (None = validation)."""
    import numpy as np
    import torch

    from depthkit.training.augment import Draw, apply_augmentation

    entry = cache.entry(sample, draw)
    geo = Draw(entry.scale, entry.angle_deg) if draw is not None else Draw()
    aug = apply_augmentation(sample.rgb, np.asarray(sample.gt, np.float32), tuple(crop), geo)
    rgb = torch.from_numpy(np.ascontiguousarray(aug.rgb.transpose(2, 0, 1))).float()[None] / 255.0
    sparse = torch.from_numpy(np.ascontiguousarray(entry.sparse, np.float32))[None, None]
    prior = torch.from_numpy(np.ascontiguousarray(entry.prior, np.float32))[None, None]
    return rgb, sparse, prior, aug.gt, entry.prior


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", help="the training config whose data, split and prior cache to use")
    ap.add_argument("--checkpoint", action="append", default=[], metavar="LABEL=PATH", required=True)
    ap.add_argument("--frames", type=int, default=60, help="training frames (evenly spaced)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import numpy as np
    import torch

    from depthkit.models.checkpoint import load_model
    from depthkit.progress import Progress
    from depthkit.training.config import load_config
    from depthkit.training.data import item_keys, split_by_scene
    from depthkit.training.priors import cache_for_config
    from depthkit.training.trainer import _evenly, _open_source

    torch.set_num_threads(1)
    cfg = load_config(args.config)
    source = _open_source(cfg, None)
    train_idx, val_idx = split_by_scene(item_keys(source), cfg.val_scenes, cfg.val_fraction)
    val_idx = _evenly(val_idx, cfg.val_limit)
    train_idx = _evenly(train_idx, args.frames)
    models = []
    for item in args.checkpoint:
        label, _, path = item.rpartition("=")
        model = load_model(path)[0].eval()
        models.append((label, model))
    cache = cache_for_config(cfg, models[0][1].prior)
    per: dict[tuple[str, str], list[tuple[float, float]]] = {}
    jobs = [("training frames (draw 0)", i, 0) for i in train_idx] + [("validation frames", i, None) for i in val_idx]
    with Progress(len(jobs), "fit probe", unit="frame") as bar, torch.no_grad():
        for split, index, draw in jobs:
            sample = source[index]
            rgb, sparse, prior, gt, prior_np = cached_inputs(cache, sample, cfg.crop, draw)
            valid = gt > 0
            preds = {"prior alone": prior_np}
            for label, model in models:
                preds[label] = model(rgb, sparse, prior, aux=model.aux_for(sparse))[0, 0].clamp(min=0).numpy()
            for label, pred in preds.items():
                e = pred[valid] - gt[valid]
                per.setdefault((split, label), []).append((float(np.abs(e).mean()), float(np.sqrt((e * e).mean()))))
            bar.step(sample.name)
    rows = []
    for (split, label), vals in per.items():
        base = per[(split, "prior alone")]
        mae, rmse = statistics.mean(v[0] for v in vals), statistics.mean(v[1] for v in vals)
        rows.append({"split": split, "method": label, "frames": len(vals), "mae": mae, "rmse": rmse,
                     "mae_ratio": mae / statistics.mean(v[0] for v in base),
                     "better_frames": sum(v[0] < b[0] for v, b in zip(vals, base, strict=True))})
    print(f"\n{args.config}: per-image means, metres\n")
    print("| split | method | frames | MAE | RMSE | MAE / prior | frames better than the prior |\n"
          "|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['split']} | {r['method']} | {r['frames']} | {r['mae']:.4f} | {r['rmse']:.4f} | "
              f"{r['mae_ratio']:.4f} | "
              f"{r['better_frames'] if r['method'] != 'prior alone' else '–'} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"config": args.config, "checkpoints": args.checkpoint, "rows": rows},
                                              indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
