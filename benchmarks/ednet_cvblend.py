"""Can the samples themselves tell where the guided prior fails? A cross-validated per-pixel blend (issue 14 diagnosis).

    .venv/bin/python benchmarks/ednet_cvblend.py [--val] [--folds 4] [--limit N] [--json PATH]
    .venv/bin/python benchmarks/ednet_cvblend.py --choose SIGMA,TAU,SET  (score one setting only)

Weight-free, no training. For each frame (the NYU test frames, or with `--val` the 60 validation
frames of `office_0011`), 200 samples drawn as `depthkit evaluate` draws them (seed 0):
1. split the samples into `--folds` folds (seeded by the frame name); for each fold, run guided
   (felzenszwalb → guided, `samples/nyu.yaml`), linear and nearest on the other folds' samples and
   record each predictor's absolute error at the held-out samples: an observed, per-sample error of
   each predictor, available at inference time (no ground truth beyond the samples);
2. spread those errors into dense maps E_c (normalised Gaussian convolution of the per-sample errors,
   σ = SIGMA × the mean sample spacing sqrt(H·W/N));
3. blend the predictors run on *all* samples per pixel with w_c ∝ exp(−E_c / (TAU · mean E_guided))
   (TAU = 0: the argmin), over SET = `gl` (guided, linear) or `gln` (+ nearest).
Prints per-image mean MAE / RMSE of guided alone and every (SIGMA, TAU, SET) setting; choose the
setting on `--val`, then score only that one on test with `--choose`. `--json PATH` writes every figure.
"""
from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
import zlib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)

SIGMAS = (0.5, 1.0, 2.0)
TAUS = (0.0, 0.25, 0.5, 1.0)
SETS = {"gl": ("guided", "linear"), "gln": ("guided", "linear", "nearest")}


GUIDED = [{"stage": "segment", "plugin": "felzenszwalb"},
          {"stage": "predict", "plugin": "guided", "params": {"use": "labels"}}]
_PLUGINS: list = []


def predictors(frame, sparse) -> dict:
    """{"guided", "linear", "nearest"}: H×W metres from `sparse` (guided: samples/nyu.yaml's stages; linear and
    nearest: the fills a model's aux inputs use, `depthkit.models.prior.aux_inputs`)."""
    from depthkit.models.prior import aux_inputs, build_prior, compute_prior, resolve_prior

    if not _PLUGINS:
        _PLUGINS.extend(build_prior(resolve_prior(GUIDED)))
    lin, near = aux_inputs(sparse, ["linear", "nearest"])
    return {"guided": compute_prior(_PLUGINS, frame.rgb, sparse, frame.intrinsics), "linear": lin, "nearest": near}


def spread(v, u, values, shape, sigma: float):
    """H×W normalised Gaussian convolution of `values` at pixels (v, u): Σ K·e / Σ K (metres)."""
    import numpy as np
    from scipy.ndimage import gaussian_filter

    num, den = np.zeros(shape), np.zeros(shape)
    np.add.at(num, (v, u), values)
    np.add.at(den, (v, u), 1.0)
    num, den = gaussian_filter(num, sigma, mode="nearest"), gaussian_filter(den, sigma, mode="nearest")
    return num / np.maximum(den, 1e-12)


def frame_rows(frame, folds: int, seed: int, settings) -> dict[str, tuple[float, float]]:
    """{row: (MAE, RMSE)} of one frame: guided alone and each (sigma, tau, set) blend."""
    import numpy as np

    sparse, gt = np.asarray(frame.sparse, np.float32), np.asarray(frame.gt, np.float32)
    v, u = np.nonzero(sparse > 0)
    z = sparse[v, u]
    fold = np.random.default_rng([seed, zlib.crc32(str(frame.name).encode())]).permutation(len(z)) % folds
    errors = {c: np.zeros(len(z)) for c in SETS["gln"]}
    for f in range(folds):
        held = fold == f
        part = sparse.copy()
        part[v[held], u[held]] = 0
        preds = predictors(frame, part)
        for c, p in preds.items():
            errors[c][held] = np.abs(p[v[held], u[held]] - z[held])
    full = predictors(frame, sparse)
    valid = gt > 0

    def score(pred):
        e = np.abs(pred[valid] - gt[valid])
        return float(e.mean()), float(np.sqrt((e * e).mean()))

    rows = {"guided alone": score(full["guided"]), "linear alone": score(full["linear"])}
    spacing = np.sqrt(sparse.size / len(z))
    maps = {s: {c: spread(v, u, errors[c], sparse.shape, s * spacing) for c in errors}
            for s in {s for s, _, _ in settings}}
    for s, t, name in settings:
        cands = SETS[name]
        e = np.stack([maps[s][c] for c in cands])
        p = np.stack([full[c] for c in cands])
        if t == 0:
            pred = np.take_along_axis(p, e.argmin(0)[None], 0)[0]
        else:
            logits = -e / (t * max(float(maps[s]["guided"].mean()), 1e-6))
            w = np.exp(logits - logits.max(0, keepdims=True))
            pred = (w * p).sum(0) / w.sum(0)
        rows[f"σ={s} τ={t} {name}"] = score(pred)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "nyu_depth_v2"),
                    help="test frames (NYU folder)")
    ap.add_argument("--val-data", default=str(REPO.parent / "shared" / "data" / "nyu_depth_v2_train"))
    ap.add_argument("--val", action="store_true", help="score the validation scene (60 frames of office_0011)")
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--folds", type=int, default=4)
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--choose", default=None, metavar="SIGMA,TAU,SET", help="score this one setting only")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from ednet import open_frames

    from depthkit.progress import Progress

    if args.choose:
        s, t, name = args.choose.split(",")
        settings = [(float(s), float(t), name)]
    else:
        settings = list(itertools.product(SIGMAS, TAUS, SETS))
    frames = open_frames(args)
    per: list[dict[str, tuple[float, float]]] = []
    with Progress(len(frames), "cv blend", unit="frame") as bar:
        for item in frames:
            per.append(frame_rows(item.to_frame(samples=args.samples, seed=args.seed), args.folds, args.seed, settings))
            bar.step(item.name)
    base = statistics.mean(p["guided alone"][0] for p in per)
    base_rmse = statistics.mean(p["guided alone"][1] for p in per)
    split = "validation scene office_0011" if args.val else "test"
    print(f"\n{len(frames)} frames ({split}), {args.samples} samples, seed {args.seed}, {args.folds} folds, "
          "per-image means\n")
    print("| method | MAE | RMSE | MAE / guided | RMSE / guided |\n|---|---|---|---|---|")
    rows = []
    for key in per[0]:
        mae, rmse = statistics.mean(p[key][0] for p in per), statistics.mean(p[key][1] for p in per)
        rows.append({"method": key, "mae": mae, "rmse": rmse, "mae_ratio": mae / base, "rmse_ratio": rmse / base_rmse})
        print(f"| {key} | {mae:.4f} | {rmse:.4f} | {mae / base:.3f} | {rmse / base_rmse:.3f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"split": split, "frames": len(frames), "samples": args.samples,
                                               "folds": args.folds, "seed": args.seed, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
