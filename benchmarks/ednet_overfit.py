"""Can a guided-prior EDNet fit 4 fixed training frames at all? (issue 14 diagnosis: a bug, or no signal?)

    .venv/bin/python benchmarks/ednet_overfit.py [--steps 150] [--trainer-frames 8] [--json PATH]

EDNet-32 (base width 16, 5 channels, residual over the guided prior felzenszwalb → guided,
median-normalised), with and without the confidence blend, Adam lr 3e-4 and 1e-3: 4 frames of
`../shared/data/nyu_depth_v2_train` (indices 0, 200, 400, 600), 152×112 centre crops, 100 samples,
no augmentation, the prior computed by the trainer's own data path (`prior_draws: 0`), fitted for
`--steps` full-batch L1 steps from seed 0. Reports the prior's L1 and the fitted model's (eval
mode) on those frames. A ratio well below 1 means the model, its zero-initialised head, the
confidence gate and the gradient path through the median scale all work.

`--trainer-frames N` also fits N evenly spaced frames of the three training scenes with the trainer
itself (`depthkit.training.train`, `--config`, default `samples/nyu-ednet-train.yaml`; batch = the
N frames, `--steps` epochs of one step, no lr decay, no validation) twice: with the config's
augmentation (K cached draws, flip, colour jitter, scale, rotation, 160×128 patches) and with one
fixed draw per frame (`augment: false`, `patch: null`, `prior_draws: 1`), scoring each on the frames'
cached draw 0. `--isolate` fits instead one variant per augmentation component: the fixed draw plus
one component at a time (K = 4 draws that differ only in their samples; flip; colour jitter; scale and
rotation; 160×128 patches), and the config's full augmentation. Markdown tables; `--json PATH` writes
every figure.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)

PRIOR = [{"stage": "segment", "plugin": "felzenszwalb"},
         {"stage": "predict", "plugin": "guided", "params": {"use": "labels"}}]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "nyu_depth_v2_train"))
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--trainer-frames", type=int, default=0,
                    help="also fit this many training frames through the trainer itself (0 = skip)")
    ap.add_argument("--config", default=str(REPO / "samples" / "nyu-ednet-train.yaml"),
                    help="config for --trainer-frames")
    ap.add_argument("--out", default="runs/overfit-trainer", help="out_dir prefix for --trainer-frames")
    ap.add_argument("--skip-direct", action="store_true", help="only the --trainer-frames fit")
    ap.add_argument("--isolate", action="store_true", help="--trainer-frames: one variant per augmentation component")
    ap.add_argument("--variant", default="", help="--isolate: only the variants whose name contains this text")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import torch

    from depthkit.datasets import open_dataset
    from depthkit.models.net import DepthCompletionNet
    from depthkit.training.config import config_from_dict
    from depthkit.training.data import FrameBatches
    from depthkit.training.overfit import fit_fixed_batch

    torch.set_num_threads(1)
    src = open_dataset(args.data, protocol="none")
    rows = []
    for confidence in (() if args.skip_direct else (False, True)):
        spec = {"name": "ednet", "variant": 32, "base_width": 16, "in_channels": 5, "residual": True,
                "confidence": confidence, "prior": PRIOR, "normalisation": {"depth_scale": "median"}}
        cfg = config_from_dict({"data": "unused", "model": spec, "crop": [152, 112], "samples": 100, "augment": False,
                                "prior_draws": 0})
        items = FrameBatches(src, [0, 200, 400, 600], cfg, False, None, True, None, DepthCompletionNet(spec).prior)
        batch = {k: torch.stack([items[i][k] for i in range(4)]) for k in ("rgb", "sparse", "gt", "prior")}
        for lr in (3e-4, 1e-3):
            torch.manual_seed(0)
            t0 = time.perf_counter()
            prior_l1, fitted = fit_fixed_batch(DepthCompletionNet(spec), batch, args.steps, lr)
            rows.append({"confidence": confidence, "lr": lr, "steps": args.steps, "prior_l1": prior_l1,
                         "fitted_l1": fitted, "ratio": fitted / prior_l1, "seconds": time.perf_counter() - t0})
            print(f"overfit: confidence={confidence} lr={lr}: {prior_l1:.4f} -> {fitted:.4f}", file=sys.stderr,
                  flush=True)
    print(f"\n4 training frames, 152x112, 100 samples, {args.steps} full-batch steps, L1 in metres\n")
    print("| confidence blend | Adam lr | prior L1 | fitted L1 | fitted / prior |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['confidence']} | {r['lr']:g} | {r['prior_l1']:.4f} | {r['fitted_l1']:.4f} | {r['ratio']:.3f} |")
    trainer_rows = through_trainer(args) if args.trainer_frames else []
    if trainer_rows:
        print(f"\n{args.trainer_frames} frames of the training scenes fitted by `depthkit.training.train` "
              f"({args.config}: "
              f"prior cache, mixed samples; batch = all frames, {args.steps} steps), scored on each frame's "
              "cached draw 0\n")
        print("| model | prior MAE | fitted MAE | fitted / prior |\n|---|---|---|---|")
        for r in trainer_rows:
            print(f"| {r['model']} | {r['prior_mae']:.4f} | {r['fitted_mae']:.4f} | {r['ratio']:.3f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "trainer_rows": trainer_rows}, indent=1) + "\n")
    return 0


def through_trainer(args: argparse.Namespace) -> list[dict]:
    """Fit `--trainer-frames` frames of the three training scenes with `depthkit.training.train` itself."""
    import numpy as np

    from depthkit.datasets import open_dataset

    ds = open_dataset(args.data, protocol="none")
    train_idx = [i for i, s in enumerate(ds.scenes) if s != "office_0011"]
    pick = [train_idx[i] for i in np.linspace(0, len(train_idx) - 1, args.trainer_frames).round().astype(int)]
    sub = ds.subset(pick)
    n = args.trainer_frames
    if args.isolate:
        return [_fit_through_trainer(args, sub, n, None, name, extra) for name, extra in ISOLATE.items()
                if args.variant in name]
    rows = []
    for augmented in (True, False):
        rows.append(_fit_through_trainer(args, sub, n, augmented))
    return rows


_NO_AUG = {"scale": [1.0, 1.0], "rotation_deg": 0.0, "brightness": 0.0, "contrast": 0.0, "saturation": 0.0,
           "flip_p": 0.0}
#: --isolate: the fixed draw (no augmentation, whole crops, one cached draw) plus one component at a time.
ISOLATE: dict[str, dict] = {
    "fixed (augment: false, patch: null, prior_draws: 1)": {"augment": False, "patch": None, "prior_draws": 1},
    "fixed + K = 4 draws (samples only)": {"augment": _NO_AUG, "patch": None, "prior_draws": 4},
    "fixed + flip": {"augment": {**_NO_AUG, "flip_p": 0.5}, "patch": None, "prior_draws": 1},
    "fixed + colour jitter": {"augment": {**_NO_AUG, "brightness": 0.4, "contrast": 0.4, "saturation": 0.4},
                              "patch": None, "prior_draws": 1},
    "fixed + scale and rotation (one draw)": {"augment": {**_NO_AUG, "scale": [1.0, 1.5], "rotation_deg": 5.0},
                                              "patch": None, "prior_draws": 1},
    "fixed + 160x128 patches": {"augment": False, "prior_draws": 1},
    "the config's augmentation (all of it)": {},
}


def _fit_through_trainer(args: argparse.Namespace, sub, n: int, augmented: bool | None,
                         name: str | None = None, extra: dict | None = None) -> dict:
    import numpy as np
    import torch
    from ednet_fit import cached_inputs

    from depthkit.models.checkpoint import load_model
    from depthkit.training.config import load_config
    from depthkit.training.priors import cache_for_config
    from depthkit.training.trainer import train

    overrides = {"val_fraction": 0.0, "val_limit": None, "epochs": args.steps, "batch_size": n,
                 "lr_step": 10 * args.steps, "max_minutes": None, "progress": False,
                 "out_dir": f"{args.out}-{'augmented' if augmented else 'fixed'}"}
    if extra is not None:  # --isolate: one named variant
        overrides.update({**extra, "out_dir": f"{args.out}-iso{list(ISOLATE).index(name)}"})
    elif not augmented:  # one fixed draw per frame: no flip, jitter, scale, rotation or patch
        overrides.update({"augment": False, "patch": None, "prior_draws": 1})
    cfg = load_config(args.config, overrides)
    result = train(cfg, dataset=sub)
    model = load_model(result["last_path"])[0].eval()
    cache = cache_for_config(cfg, model.prior)
    prior_e, model_e = [], []
    with torch.no_grad():
        for sample in sub:
            rgb, sparse, prior, gt, prior_np = cached_inputs(cache, sample, cfg.crop, 0)
            valid = gt > 0
            pred = model(rgb, sparse, prior, aux=model.aux_for(sparse))[0, 0].clamp(min=0).numpy()
            prior_e.append(float(np.abs(prior_np[valid] - gt[valid]).mean()))
            model_e.append(float(np.abs(pred[valid] - gt[valid]).mean()))
    p, f = float(np.mean(prior_e)), float(np.mean(model_e))
    what = name if name is not None else "augmented (the config's flip, jitter, scale, rotation, K draws, patches)" \
        if augmented else "fixed (augment: false, patch: null, prior_draws: 1)"
    return {"model": f"{Path(args.config).name}, {what}", "frames": n, "steps": args.steps,
            "prior_mae": p, "fitted_mae": f, "ratio": f / p}


if __name__ == "__main__":
    raise SystemExit(main())
