"""Is there a correction of the guided prior to learn from 3 training scenes? A per-pixel boosted-tree probe (issue 14).

    .venv/bin/python -m pip install scikit-learn   # this probe only; not a depthkit dependency
    .venv/bin/python benchmarks/ednet_boosted.py CONFIG [--draws 2] [--pixels 1000] [--limit N] [--json PATH] \\
        [--no-test] [--by-scenes]

CONFIG is a training config (`samples/nyu-ednet-aux-train.yaml`): its data, scene-wise split,
validation frames and prior cache (felzenszwalb → guided, K cached draws per training frame) are used.

Gradient-boosted trees need far fewer examples than a CNN, and here they are handed the cues a
network would have to find: for every pixel, 15 features of the frame's own samples, prior and
image (`FEATURES`). The target is log(ground truth / guided), clipped to ±1, with an L1 (median)
loss; the output is guided · exp(prediction).
1. `--pixels` random valid pixels from each of `--draws` cached draws of every training frame;
2. a small grid of boosted-tree settings (`GRID`), each scored on the validation scene
   (per-image mean MAE / RMSE of the corrected prior against the prior alone), the best by
   validation MAE chosen;
3. the same features and target for a per-pixel MLP in PyTorch (2×64 hidden units, Adam), scored
   on validation after every epoch: the network's counterpart of the trees;
4. unless `--no-test`, the chosen tree model scored once on the curated NYU test frames, applied to
   `samples/nyu.yaml`'s prediction (200 samples, seed 0);
5. with `--by-scenes`, the chosen setting refitted on every subset of the training scenes with the same
   number of rows (the smallest subset's), scored on validation: does the gain grow with the scene count?
Prints Markdown tables on stdout, progress on stderr; `--json PATH` writes every figure.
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

# isort: split
import numpy as np  # noqa: E402

#: Per-pixel features (all but the colour ones are ratios or normalised distances, so scale-free).
FEATURES = ("log linear/guided", "log nearest/guided", "distance to the nearest sample / spacing",
            "std of the 6 nearest samples' log depths", "mean log depth of the 6 nearest samples − log guided",
            "distance to the 6th nearest sample / spacing", "|∇ log guided|", "|∇ intensity| (σ 1 px)",
            "row / H", "|column / W − 0.5|", "log guided − median log sample depth",
            "log(1 + samples in the pixel's Felzenszwalb region)", "that region's area / image area",
            "intensity", "saturation")
#: (learning rate, trees, leaves per tree, smallest leaf): the settings scored on validation.
GRID = ((0.05, 100, 31, 200), (0.05, 200, 31, 200), (0.05, 300, 15, 1000), (0.1, 200, 63, 2000))
NEIGHBOURS = 6


def pixel_features(rgb: np.ndarray, sparse: np.ndarray, guided: np.ndarray) -> np.ndarray:
    """H×W×15 float32 `FEATURES` of one frame: `rgb` H×W×3 uint8, `sparse` and `guided` H×W metres."""
    from scipy.ndimage import distance_transform_edt, gaussian_filter, sobel
    from scipy.spatial import cKDTree
    from skimage.segmentation import felzenszwalb

    from depthkit.models.prior import dense_prior

    h, w = sparse.shape
    mask = sparse > 0
    g = np.maximum(guided.astype(np.float64), 1e-3)
    lg = np.log(g)
    linear = np.maximum(dense_prior(sparse), 1e-3)
    dist, (iv, iu) = distance_transform_edt(~mask, return_indices=True)
    nearest = np.maximum(sparse[iv, iu], 1e-3)
    spacing = np.sqrt(sparse.size / mask.sum())
    vs, us = np.nonzero(mask)
    log_samples = np.log(sparse[vs, us].astype(np.float64))
    vv, uu = np.mgrid[0:h, 0:w]
    dd, ii = cKDTree(np.c_[vs, us]).query(np.c_[vv.ravel(), uu.ravel()], k=min(NEIGHBOURS, len(vs)))
    dd, ii = dd.reshape(h * w, -1), ii.reshape(h * w, -1)
    knn = log_samples[ii]
    gray = rgb.astype(np.float64).mean(2) / 255.0
    smooth = gaussian_filter(gray, 1.0)
    regions = felzenszwalb(rgb, scale=100, sigma=0.8, min_size=30)
    held = np.bincount(regions.ravel(), mask.ravel().astype(np.float64))
    area = np.bincount(regions.ravel())
    hi, lo = rgb.max(2).astype(np.float64), rgb.min(2).astype(np.float64)
    f = np.stack([np.log(linear / g), np.log(nearest / g), dist / spacing, knn.std(1).reshape(h, w),
                  knn.mean(1).reshape(h, w) - lg, (dd[:, -1] / spacing).reshape(h, w),
                  np.hypot(sobel(lg, 0), sobel(lg, 1)), np.hypot(sobel(smooth, 0), sobel(smooth, 1)),
                  vv / h, np.abs(uu / w - 0.5), lg - np.median(log_samples), np.log1p(held[regions]),
                  area[regions] / float(h * w), gray, (hi - lo) / np.maximum(hi, 1.0)], -1)
    return f.astype(np.float32)


def scores(correct, frames: list[tuple]) -> dict[str, float]:
    """Per-image mean MAE / RMSE of the prior and of prior·exp(correct(features)) over (features, prior, gt) frames."""
    rows = []
    for feats, prior, gt in frames:
        c = correct(feats.reshape(-1, feats.shape[-1])).reshape(gt.shape)
        ok = gt > 0
        out = prior * np.exp(c)
        rows.append((np.abs(prior - gt)[ok].mean(), np.abs(out - gt)[ok].mean(),
                     np.sqrt(((prior - gt)[ok] ** 2).mean()), np.sqrt(((out - gt)[ok] ** 2).mean())))
    r = np.mean(rows, axis=0)
    return {"prior_mae": float(r[0]), "mae": float(r[1]), "mae_ratio": float(r[1] / r[0]),
            "prior_rmse": float(r[2]), "rmse": float(r[3]), "rmse_ratio": float(r[3] / r[2])}


def mlp_curve(x: np.ndarray, y: np.ndarray, val: list[tuple], epochs: int, seed: int = 0) -> list[dict]:
    """Validation scores after each epoch of a per-pixel MLP (15 → 64 → 64 → 1, Adam 1e-3, L1, batches of 4096)."""
    import torch

    torch.manual_seed(seed)
    mu, sd = x.mean(0), x.std(0) + 1e-6
    xt, yt = torch.from_numpy((x - mu) / sd).float(), torch.from_numpy(y).float()
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 64), torch.nn.ReLU(), torch.nn.Linear(64, 64),
                              torch.nn.ReLU(), torch.nn.Linear(64, 1))
    opt = torch.optim.Adam(net.parameters(), 1e-3)

    def correct(f: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return net(torch.from_numpy((f - mu) / sd).float())[:, 0].numpy()

    out = []
    for epoch in range(epochs):
        for b in torch.randperm(len(xt)).split(4096):
            loss = (net(xt[b])[:, 0] - yt[b]).abs().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        out.append({"epoch": epoch + 1, **scores(correct, val)})
        print(f"ednet_boosted: MLP epoch {epoch + 1}: validation MAE ×{out[-1]['mae_ratio']:.4f}", file=sys.stderr,
              flush=True)
    return out


def by_scenes(x: np.ndarray, y: np.ndarray, row_scenes: np.ndarray, val: list[tuple], setting: dict,
              seed: int) -> list[dict]:
    """Validation scores of `setting` fitted on every subset of the training scenes, each on the same number of rows."""
    import itertools

    from sklearn.ensemble import HistGradientBoostingRegressor

    scenes = sorted(set(row_scenes.tolist()))
    subsets = [c for k in range(1, len(scenes) + 1) for c in itertools.combinations(scenes, k)]
    rows = min(int(np.isin(row_scenes, c).sum()) for c in subsets)
    rng = np.random.default_rng(seed)
    out = []
    for subset in subsets:
        pick = rng.choice(np.flatnonzero(np.isin(row_scenes, subset)), rows, replace=False)
        model = HistGradientBoostingRegressor(loss="absolute_error", learning_rate=setting["learning_rate"],
                                              max_iter=setting["trees"], max_leaf_nodes=setting["leaves"],
                                              min_samples_leaf=setting["min_leaf"], random_state=seed)
        model.fit(x[pick], y[pick])
        out.append({"scenes": list(subset), "rows": rows, **scores(model.predict, val)})
        print(f"ednet_boosted: {len(subset)} scene(s) {', '.join(subset)}: validation MAE ×{out[-1]['mae_ratio']:.4f}",
              file=sys.stderr, flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", help="training config: data, scene-wise split, validation frames and prior cache")
    ap.add_argument("--draws", type=int, default=2, help="cached draws per training frame (default 2)")
    ap.add_argument("--pixels", type=int, default=1000, help="random valid pixels per draw (default 1000)")
    ap.add_argument("--mlp-epochs", type=int, default=4)
    ap.add_argument("--limit", type=int, default=None,
                    help="at most N training and N validation frames (evenly spaced)")
    ap.add_argument("--test-data", default=None, help="curated NYU frames (default $DEPTHKIT_DATA/nyu_depth_v2)")
    ap.add_argument("--no-test", action="store_true", help="validation only")
    ap.add_argument("--by-scenes", action="store_true",
                    help="refit on every subset of the training scenes (equal rows)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    try:
        import sklearn  # noqa: F401
    except ImportError:
        print("ednet_boosted: needs scikit-learn, which depthkit does not depend on: "
              ".venv/bin/python -m pip install scikit-learn", file=sys.stderr)
        return 2

    from depthkit.errors import DepthkitError

    try:
        return _run(args)
    except DepthkitError as err:  # a missing dataset, a bad config: one line
        print(f"ednet_boosted: error: {err}", file=sys.stderr)
        return err.exit_code


def _run(args: argparse.Namespace) -> int:
    """The probe (see the module docstring) for parsed `args`; returns the exit code."""
    from sklearn.ensemble import HistGradientBoostingRegressor

    from depthkit.models.net import DepthCompletionNet
    from depthkit.training.augment import Draw, apply_augmentation
    from depthkit.training.config import load_config
    from depthkit.training.data import item_keys, split_by_scene
    from depthkit.training.priors import cache_for_config
    from depthkit.training.trainer import _evenly, _open_source

    cfg = load_config(args.config)
    source = _open_source(cfg, None)
    keys = item_keys(source)  # (name, scene) per frame
    train_idx, val_idx = split_by_scene(keys, cfg.val_scenes, cfg.val_fraction)
    val_idx = _evenly(val_idx, cfg.val_limit if args.limit is None else min(args.limit, cfg.val_limit or args.limit))
    train_idx = _evenly(train_idx, args.limit)
    cache = cache_for_config(cfg, DepthCompletionNet(cfg.model).prior)  # the prior stages as a model resolves them

    def cached(index: int, draw: int | None) -> tuple:
        sample = source[index]
        entry = cache.entry(sample, draw)
        geo = Draw(entry.scale, entry.angle_deg) if draw is not None else Draw()
        aug = apply_augmentation(sample.rgb, np.asarray(sample.gt, np.float32), tuple(cfg.crop), geo)
        return aug.rgb, entry.sparse, entry.prior, aug.gt

    rng = np.random.default_rng(cfg.seed)
    t0 = time.perf_counter()
    xs, ys, row_scenes = [], [], []
    for n, index in enumerate(train_idx):
        for draw in range(min(args.draws, cache.draws)):
            rgb, sparse, prior, gt = cached(index, draw)
            feats = pixel_features(rgb, sparse, prior).reshape(-1, len(FEATURES))
            valid = np.flatnonzero(gt.ravel() > 0)
            pick = rng.choice(valid, min(args.pixels, len(valid)), replace=False)
            xs.append(feats[pick])
            row_scenes += [str(keys[index][1])] * len(pick)
            ys.append(np.log(gt.ravel()[pick] / np.maximum(prior.ravel()[pick], 1e-3)))
        if (n + 1) % 100 == 0 or n + 1 == len(train_idx):
            print(f"ednet_boosted: features of {n + 1}/{len(train_idx)} training frames "
                  f"{time.perf_counter() - t0:.0f} s",
                  file=sys.stderr, flush=True)
    x, y = np.concatenate(xs), np.clip(np.concatenate(ys), -1.0, 1.0)
    val = []
    for index in val_idx:
        rgb, sparse, prior, gt = cached(index, None)
        val.append((pixel_features(rgb, sparse, prior), prior, gt))
    result = {"config": str(args.config), "train_frames": len(train_idx), "val_frames": len(val_idx),
              "rows": int(len(x)), "draws": args.draws, "pixels": args.pixels, "features": list(FEATURES), "trees": []}
    best, best_model = None, None
    for lr, trees, leaves, leaf in GRID:
        t = time.perf_counter()
        model = HistGradientBoostingRegressor(loss="absolute_error", learning_rate=lr, max_iter=trees,
                                              max_leaf_nodes=leaves, min_samples_leaf=leaf, random_state=cfg.seed)
        model.fit(x, y)
        row = {"learning_rate": lr, "trees": trees, "leaves": leaves, "min_leaf": leaf,
               "seconds": round(time.perf_counter() - t, 1), **scores(model.predict, val)}
        result["trees"].append(row)
        print(f"ednet_boosted: trees {lr}/{trees}/{leaves}/{leaf}: validation MAE ×{row['mae_ratio']:.4f}",
              file=sys.stderr, flush=True)
        if best is None or row["mae"] < best["mae"]:
            best, best_model = row, model
    result["chosen"] = {k: best[k] for k in ("learning_rate", "trees", "leaves", "min_leaf")}
    result["mlp"] = mlp_curve(x, y, val, args.mlp_epochs, cfg.seed)
    if args.by_scenes:
        result["by_scenes"] = by_scenes(x, y, np.array(row_scenes), val, best, cfg.seed)
    if not args.no_test:
        import os

        from depthkit.datasets import open_dataset
        from depthkit.pipeline import Pipeline

        data = args.test_data or str(Path(os.environ.get("DEPTHKIT_DATA") or REPO.parent / "shared" / "data")
                                     / "nyu_depth_v2")
        pipe = Pipeline.from_file(REPO / "samples" / "nyu.yaml")
        built, frames = None, []
        for item in open_dataset(data):
            frame = item.to_frame(samples=200, seed=0)
            built = built or pipe.build(frame.available())
            pipe.run(frame, built)
            pred = np.asarray(frame.result_depth(), np.float64)
            frames.append((pixel_features(frame.rgb, frame.sparse, pred), pred, np.asarray(frame.gt, np.float64)))
        result["test"] = {"frames": len(frames), **scores(best_model.predict, frames)}
    print(f"## Boosted-tree correction of the guided prior ({len(train_idx)} training frames × {args.draws} draws × "
          f"{args.pixels} px = {len(x):,} rows; validation: {len(val_idx)} frames of the held-out scene)\n")
    print("| model | validation MAE (× prior) | validation RMSE (× prior) |")
    print("|---|---|---|")
    print(f"| guided prior alone | {best['prior_mae']:.5f} (1.0000) | {best['prior_rmse']:.4f} (1.0000) |")
    for r in result["trees"]:
        print(f"| trees: lr {r['learning_rate']}, {r['trees']} trees, {r['leaves']} leaves, leaf ≥ {r['min_leaf']} | "
              f"{r['mae']:.5f} ({r['mae_ratio']:.4f}) | {r['rmse']:.4f} ({r['rmse_ratio']:.4f}) |")
    for r in result["mlp"]:
        print(f"| MLP, epoch {r['epoch']} | {r['mae']:.5f} ({r['mae_ratio']:.4f}) | {r['rmse']:.4f} "
              f"({r['rmse_ratio']:.4f}) |")
    if "by_scenes" in result:
        print(f"\n| training scenes ({result['by_scenes'][0]['rows']:,} rows each) | validation MAE (× prior) | "
              "validation RMSE (× prior) |\n|---|---|---|")
        for r in result["by_scenes"]:
            print(f"| {', '.join(r['scenes'])} | {r['mae']:.5f} ({r['mae_ratio']:.4f}) | {r['rmse']:.4f} "
                  f"({r['rmse_ratio']:.4f}) |")
        for k in sorted({len(r["scenes"]) for r in result["by_scenes"]}):
            mean = np.mean([r["mae_ratio"] for r in result["by_scenes"] if len(r["scenes"]) == k])
            print(f"\n{k} scene(s): mean validation MAE ×{mean:.4f}", end="")
        print()
    if "test" in result:
        r = result["test"]
        print(f"\nChosen on validation: {result['chosen']}. Once on the {r['frames']} curated test frames, applied to "
              f"samples/nyu.yaml's prediction: MAE {r['prior_mae']:.4f} → {r['mae']:.4f} (×{r['mae_ratio']:.4f}), "
              f"RMSE {r['prior_rmse']:.4f} → {r['rmse']:.4f} (×{r['rmse_ratio']:.4f}).")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
