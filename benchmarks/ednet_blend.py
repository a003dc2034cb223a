"""Can a tiny learned per-pixel blend of weight-free predictors beat the guided prior? (issue 14 diagnosis)

    .venv/bin/python benchmarks/ednet_blend.py [--train-frames 160] [--samples 200] [--seed 0] [--json PATH]

The blend is out = G + a(f)·(L − G) + b(f)·(N − G) with G, L, N the guided (felzenszwalb → guided,
`samples/nyu.yaml`), linear and nearest predictions of the same frame, and a, b linear functions of
per-pixel features f = [1, d, d², log(n / 200), |L − G| / m, |N − G| / m] (d = distance to the nearest
sample in units of the mean sample spacing sqrt(H·W / n), n = sample count, m = the frame's median
sample). That is 12 parameters: the 1×1-convolution limit of "a tiny CNN predicting blend weights",
which cannot memorise scenes.

Fitted (L1 on metres, per-image mean, Adam) on frames of the three training scenes of
`../shared/data/nyu_depth_v2_train` (evenly spaced, sample counts 50/100/200/500 in turn, seeds
that `depthkit evaluate` would not use), chosen on the 60 validation frames of the held-out
`office_0011`, then scored once on the NYU test frames. Prints Markdown tables; `--json PATH`
writes the fitted coefficients and every figure. Progress on stderr.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)

# isort: split
from ednet_oracle import CHAINS  # noqa: E402

FEATURES = ["1", "d", "d^2", "log(n/200)", "|L-G|/m", "|N-G|/m"]


def frame_arrays(item, samples: int, seed: int) -> dict:
    """G, L, N, gt (H×W metres) and the feature stack F (6×H×W) of one frame."""
    import numpy as np
    from ednet import ChainRunner
    from scipy.ndimage import distance_transform_edt

    runner = ChainRunner(item.to_frame(samples=samples, seed=seed))
    out = {}
    for name, chain in CHAINS.items():
        frame, _ = runner.run(chain)
        out[name] = np.asarray(frame.result_depth(), np.float64)
    sparse = np.asarray(frame.sparse, np.float64)
    out["gt"] = np.asarray(frame.gt, np.float64)
    h, w = sparse.shape
    n = max(1, int(np.count_nonzero(sparse > 0)))
    m = float(np.median(sparse[sparse > 0]))
    d = distance_transform_edt(sparse <= 0) / np.sqrt(h * w / n)
    g, lin, nn = out["guided"], out["linear"], out["nearest"]
    out["F"] = np.stack([np.ones_like(d), d, d * d, np.full_like(d, np.log(n / 200.0)),
                         np.abs(lin - g) / m, np.abs(nn - g) / m])
    return out


def blend(params, arr: dict):
    """The blended depth (H×W metres) for coefficients `params` (2×6)."""
    import numpy as np

    F = arr["F"]
    a = np.tensordot(params[0], F, axes=1)
    b = np.tensordot(params[1], F, axes=1)
    g = arr["guided"]
    return g + a * (arr["linear"] - g) + b * (arr["nearest"] - g)


def fit(train: list[dict], steps: int = 600, pixels: int = 4000, seed: int = 0):
    """2×6 coefficients minimising the mean over frames of each frame's MAE (metres), from a = b = 0 (= guided)."""
    import numpy as np
    import torch

    rng = np.random.default_rng(seed)
    cols = []
    for arr in train:
        valid = np.flatnonzero(arr["gt"].ravel() > 0)
        pick = rng.choice(valid, size=min(pixels, valid.size), replace=False)
        cols.append([torch.tensor(arr["F"].reshape(arr["F"].shape[0], -1)[:, pick])]
                    + [torch.tensor(arr[k].ravel()[pick])[None] for k in ("guided", "linear", "nearest", "gt")])
    F = torch.cat([c[0] for c in cols], 1)
    G, L, N, T = (torch.cat([c[i][0] for c in cols]) for i in range(1, 5))
    frame_id = torch.cat([torch.full((c[4].shape[1],), i) for i, c in enumerate(cols)])
    counts = torch.bincount(frame_id).double()
    params = torch.zeros(2, F.shape[0], dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([params], lr=0.01)
    for step in range(steps):
        opt.zero_grad()
        out = G + (params[0] @ F) * (L - G) + (params[1] @ F) * (N - G)
        per_frame = torch.zeros(len(cols), dtype=torch.float64).index_add_(0, frame_id, (out - T).abs()) / counts
        loss = per_frame.mean()
        loss.backward()
        opt.step()
        if step % 100 == 0 or step == steps - 1:
            print(f"blend fit: step {step} train MAE {loss.item():.4f}", file=sys.stderr, flush=True)
    return params.detach().numpy()


def score(frames: list[dict], params) -> dict[str, float]:
    """Per-image mean MAE / RMSE of guided, linear and the blend."""
    import numpy as np

    rows: dict[str, list[tuple[float, float]]] = {"guided": [], "linear": [], "learned blend": []}
    for arr in frames:
        valid = arr["gt"] > 0
        for name, pred in (("guided", arr["guided"]), ("linear", arr["linear"]), ("learned blend", blend(params, arr))):
            e = pred[valid] - arr["gt"][valid]
            rows[name].append((float(np.abs(e).mean()), float(np.sqrt((e * e).mean()))))
    return {f"{k}:{m}": statistics.mean(v[i] for v in vals)
            for k, vals in rows.items() for i, m in enumerate(("mae", "rmse"))}


def load(frames, label: str, samples_of, seed_of) -> list[dict]:
    from depthkit.progress import Progress

    out = []
    with Progress(len(frames), label, unit="frame") as bar:
        for i, item in enumerate(frames):
            arr = frame_arrays(item, samples_of(i), seed_of(i))
            out.append({k: arr[k] for k in ("guided", "linear", "nearest", "gt", "F")})
            bar.step(item.name)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train-data", default=str(REPO.parent / "shared" / "data" / "nyu_depth_v2_train"))
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "nyu_depth_v2"), help="test frames")
    ap.add_argument("--train-frames", type=int, default=160, help="training-scene frames to fit on (evenly spaced)")
    ap.add_argument("--samples", type=int, default=200, help="sample count of the validation / test scoring")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-test", action="store_true", help="fit and validate only")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import numpy as np
    import torch

    from depthkit.datasets import open_dataset

    torch.set_num_threads(1)
    ds = open_dataset(args.train_data, protocol="auto")
    train_idx = [i for i, s in enumerate(ds.scenes) if s != "office_0011"]
    val_idx = [i for i, s in enumerate(ds.scenes) if s == "office_0011"]
    pick = np.linspace(0, len(train_idx) - 1, args.train_frames).round().astype(int)
    counts = [50, 100, 200, 500]
    train = load(ds.subset([train_idx[i] for i in pick]), "blend train frames", lambda i: counts[i % 4],
                 lambda i: 1000 + i)
    vpick = np.linspace(0, len(val_idx) - 1, 60).round().astype(int)
    val = load(ds.subset([val_idx[i] for i in vpick]), "blend validation frames", lambda i: args.samples,
               lambda i: args.seed)
    params = fit(train, seed=args.seed)
    result = {"features": FEATURES, "a": params[0].tolist(), "b": params[1].tolist(), "train_frames": len(train),
              "samples": args.samples, "seed": args.seed, "validation": score(val, params)}
    if not args.no_test:
        test = load(open_dataset(args.data, protocol="auto"), "blend test frames", lambda i: args.samples,
                    lambda i: args.seed)
        result["test"] = score(test, params)
    print(f"\nlearned blend, fitted on {len(train)} training-scene frames; {args.samples} samples, seed {args.seed}, "
          "per-image means\n")
    print("| split | method | MAE | RMSE | MAE / guided | RMSE / guided |\n|---|---|---|---|---|---|")
    for split in ("validation", "test"):
        if split not in result:
            continue
        s = result[split]
        for name in ("guided", "learned blend", "linear"):
            print(f"| {split} | {name} | {s[name + ':mae']:.4f} | {s[name + ':rmse']:.4f} | "
                  f"{s[name + ':mae'] / s['guided:mae']:.3f} | {s[name + ':rmse'] / s['guided:rmse']:.3f} |")
    print("\n| feature | a (weight of L − G) | b (weight of N − G) |\n|---|---|---|")
    for k, a, b in zip(FEATURES, params[0], params[1], strict=True):
        print(f"| {k} | {a:+.4f} | {b:+.4f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
