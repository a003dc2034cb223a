"""Levin-style colorization fill of sparse depth (Levin, Lischinski & Weiss 2004), as the NYU toolbox does.

`colorize_fill` solves, for every pixel r, x_r − Σ_s w_rs·x_s + α·m_r·(x_r − z_r) = 0,
with w_rs the NYU toolbox's `fill_depth_colorization` weights over the 3×3 window of
the grey image: exp(−(Y_r − Y_s)²/σ_r²), σ_r² = 0.6 × the window variance (at least
the value that gives the most similar neighbour weight 0.01, and 2e-6), normalised to
sum 1. m marks the samples, α their weight (the toolbox's α is 1, a soft constraint;
large α pins the samples). One sparse LU solve of the H·W system (SuperLU, COLAMD):
about 0.5–1 s for 304×228 on this CPU. A baseline for `predict.guided`, which is better
and ~10× faster on NYU (see benchmarks/nyu_accuracy.py).

>>> rgb = np.zeros((6, 8, 3), np.uint8); rgb[:, 4:] = 255
>>> sp = np.zeros((6, 8), np.float32); sp[2, 1], sp[3, 6] = 1.0, 3.0
>>> d = colorize_fill(rgb, sp, alpha=1000.0)
>>> bool(np.allclose(d[:, :4], 1.0, atol=0.05) and np.allclose(d[:, 4:], 3.0, atol=0.05))
True
"""
from __future__ import annotations

import numpy as np

from depthkit.errors import DataError

_OFFSETS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def toolbox_weights(grey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(weights 8×H×W, valid 8×H×W) of each pixel's 8 neighbours, rows summing to 1 (0 without a neighbour)."""
    h, w = grey.shape
    pad = np.pad(grey, 1, mode="edge")
    nb = np.stack([pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dy, dx in _OFFSETS])
    valid = np.ones((8, h, w), dtype=bool)
    for k, (dy, dx) in enumerate(_OFFSETS):
        if dy < 0:
            valid[k, 0, :] = False
        if dy > 0:
            valid[k, -1, :] = False
        if dx < 0:
            valid[k, :, 0] = False
        if dx > 0:
            valid[k, :, -1] = False
    cnt = valid.sum(0) + 1
    mean = ((nb * valid).sum(0) + grey) / cnt
    var = ((nb**2 * valid).sum(0) + grey**2) / cnt - mean**2
    d2 = (nb - grey) ** 2
    closest = np.where(valid, d2, np.inf).min(0)
    csig = np.maximum(np.maximum(0.6 * var, -closest / np.log(0.01)), 2e-6)
    wt = np.exp(-d2 / csig) * valid
    total = wt.sum(0)  # 0 only at a pixel without neighbours (a 1x1 image): no weights, not 0/0 with a warning
    return np.divide(wt, total, out=np.zeros_like(wt), where=total > 0), valid


def colorize_fill(rgb: np.ndarray, sparse: np.ndarray, alpha: float = 1.0) -> np.ndarray:
    """H×W float32 depth (metres) propagated from `sparse` (0 = none) along grey-level affinities."""
    import scipy.sparse as sps
    from scipy.sparse.linalg import splu

    sp = np.asarray(sparse, dtype=np.float64)
    mask = sp > 0
    if not mask.any():
        raise DataError("colorization: no sparse samples to propagate")
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    grey = 0.299 * c[..., 0] + 0.587 * c[..., 1] + 0.114 * c[..., 2]
    h, w = sp.shape
    n = h * w
    wt, valid = toolbox_weights(grey)
    idx = np.arange(n).reshape(h, w)
    rows, cols, vals = [idx.ravel()], [idx.ravel()], [1.0 + alpha * mask.ravel()]
    for k, (dy, dx) in enumerate(_OFFSETS):
        ok = valid[k]
        rows.append(idx[ok])
        cols.append((idx + dy * w + dx)[ok])
        vals.append(-wt[k][ok])
    a = sps.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    x = splu(a, permc_spec="COLAMD").solve(alpha * mask.ravel() * sp.ravel())
    return np.clip(x, sp[mask].min(), sp[mask].max()).reshape(h, w).astype(np.float32)
