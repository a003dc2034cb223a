"""Sparse samplers: draw exactly N depth samples from valid ground truth, seeded."""
from __future__ import annotations

import numpy as np

from depthkit.errors import DataError


def sample_sparse(gt: np.ndarray, n: int, seed: int = 0, valid: np.ndarray | None = None) -> np.ndarray:
    """H×W float32 sparse map holding `gt` at exactly `n` random valid pixels (gt > 0), 0 elsewhere.

    The pixels are drawn without replacement by `numpy.random.default_rng(seed)`, so
    the same (gt, n, seed) always gives the same samples.

    >>> s = sample_sparse(np.ones((10, 10)), 7, seed=0)
    >>> int((s > 0).sum())
    7
    """
    gt = np.asarray(gt, dtype=np.float32)
    if gt.ndim != 2:
        raise DataError(f"sampling: expected an H×W ground truth, got shape {gt.shape}")
    if n <= 0:
        raise DataError(f"sampling: the number of samples must be positive, got {n}")
    ok = (gt > 0) & np.isfinite(gt)
    if valid is not None:
        ok &= valid
    idx = np.flatnonzero(ok)
    if idx.size < n:
        raise DataError(f"sampling: asked for {n} samples but the ground truth has only {idx.size} valid pixels")
    rng = np.random.default_rng(seed)
    chosen = rng.choice(idx, size=n, replace=False)
    out = np.zeros_like(gt)
    out.flat[chosen] = gt.flat[chosen]
    return out
