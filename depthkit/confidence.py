"""Per-pixel confidence of a completed depth map: its expected absolute error, in metres.

A completion is least sure where (1) the trusted samples around a pixel disagree with one
local plane (their kernel-weighted spread σ about the plane fitted at the pixel: an edge, a
curved or cluttered surface, noisy samples), (2) the map itself jumps (the depth range of
the 5×5 neighbourhood: an occlusion boundary, where a pixel may take either side's depth),
and (3) the map leaves the plain interpolation of the trusted samples (|depth − linear|: it
is extrapolating a fit, not reading samples). Each is a length in metres; their sum times
`CALIBRATION` is the expected absolute error:

    confidence(p) = CALIBRATION · (σ(p) + range₅(depth)(p) + |depth(p) − linear(p)|)

so that a larger value means a less reliable pixel (0 = as good as a sample). The factor
was measured on the 34 curated NYU-Depth-v2 frames (200 samples; the median per frame of
mean error / mean sum was 0.32 with exact samples, 0.34 with 5 % outliers, 0.36 with 5 %
relative noise). Removing the 10 % of pixels with the largest value there cut the MAE by
32 % (exact samples) and 34 % (5 % outliers); the oracle, which knows the error, cuts 54 %
(`benchmarks/robustness.py` reports the sparsification curves and AUSE).

>>> d = np.full((20, 20), 2.0, np.float32); d[:, 10:] = 4.0
>>> sp = np.zeros_like(d); sp[5, 2], sp[5, 17], sp[15, 2], sp[15, 17] = 2.0, 4.0, 2.0, 4.0
>>> c = expected_error(d, np.zeros_like(d), sp)
>>> bool(c[10, 9] > c[10, 2])       # the jump is less sure than the flat side
True
"""
from __future__ import annotations

from typing import Any

import numpy as np

#: Expected absolute error per metre of (spread + local range + distance from the linear interpolation).
CALIBRATION = 0.33
#: Side (pixels) of the window whose depth range marks a jump.
RANGE_WINDOW = 5


def plane_spread(kernel: Any, weights: np.ndarray, sparse: np.ndarray, ridge: float = 0.05) -> np.ndarray:
    """H×W σ (metres): the kernel-weighted spread of the samples about the local plane fitted at each pixel.

    `kernel` a `depthkit.propagation.GeodesicKernel`; `weights` H×W (0 = not used); `sparse` H×W metres.
    """
    from depthkit.propagation import _plane_moments

    w = np.asarray(weights, dtype=np.float64)
    z = np.asarray(sparse, dtype=np.float64)
    m = np.concatenate([_plane_moments(w, z, kernel.uu, kernel.vv), (w * z * z)[..., None]], -1)
    return spread_from_moments(kernel.filter(m.astype(np.float32)).astype(np.float64), kernel.uu, kernel.vv, ridge)


def spread_from_moments(f: np.ndarray, uu: np.ndarray, vv: np.ndarray, ridge: float) -> np.ndarray:
    """H×W float32 σ from filtered plane moments H×W×10 (`_plane_moments`' nine, then w·z²)."""
    s0, su, sv, suu, suv, svv, sz, suz, svz, szz = np.moveaxis(f, -1, 0)
    a01, a02 = su - uu * s0, sv - vv * s0
    a11 = suu - 2 * uu * su + uu * uu * s0 + ridge * s0
    a12 = suv - uu * sv - vv * su + uu * vv * s0
    a22 = svv - 2 * vv * sv + vv * vv * s0 + ridge * s0
    mat = np.stack([np.stack([s0, a01, a02], -1), np.stack([a01, a11, a12], -1), np.stack([a02, a12, a22], -1)], -2)
    rhs = np.stack([sz, suz - uu * sz, svz - vv * sz], -1)
    mat = mat + np.eye(3) * (1e-9 * np.maximum(s0, 1e-12))[..., None, None]
    beta = np.linalg.solve(mat, rhs[..., None])[..., 0]
    rss = szz - 2.0 * np.sum(beta * rhs, -1) + np.einsum("...i,...ij,...j->...", beta, mat, beta)
    return np.sqrt(np.maximum(rss, 0.0) / np.maximum(s0, 1e-12)).astype(np.float32)


def expected_error(depth: np.ndarray, spread: np.ndarray, trusted_sparse: np.ndarray) -> np.ndarray:
    """H×W float32 expected absolute error (metres) of `depth` (H×W metres); see the module docstring.

    `spread` H×W σ from `plane_spread` (zeros when unknown); `trusted_sparse` H×W metres, 0 = no
    trusted sample.
    """
    from scipy import ndimage

    from depthkit.interpolation import linear_fill

    d = np.asarray(depth, dtype=np.float64)
    jump = ndimage.maximum_filter(d, RANGE_WINDOW) - ndimage.minimum_filter(d, RANGE_WINDOW)
    rows, cols = np.nonzero(trusted_sparse > 0)
    off = np.zeros_like(d)
    if rows.size:
        off = np.abs(d - linear_fill(cols, rows, np.asarray(trusted_sparse)[rows, cols], d.shape))
    out = CALIBRATION * (np.asarray(spread, dtype=np.float64) + jump + off)
    return np.where(np.isfinite(out), out, 0.0).astype(np.float32)


def frame_confidence(frame: Any) -> np.ndarray:
    """The expected absolute error (H×W metres) of `frame`'s result depth; stores it in `frame.confidence`.

    The spread comes from `frame.aux["plane_spread"]` when the predictor left it there (the guided
    fit computes it with its own kernel), else from a colour- and segment-aware kernel built here.
    """
    from depthkit.propagation import GeodesicKernel

    depth = frame.result_depth()
    if depth is None:
        raise ValueError("confidence: the frame has no depth yet")
    trusted = frame.trusted_sparse
    spread = frame.aux.get("plane_spread")
    if spread is None or np.shape(spread) != frame.shape:
        n = int(np.count_nonzero(trusted > 0))
        kernel = GeodesicKernel.for_image(frame.rgb, frame.shape, max(n, 1), labels=frame.labels,
                                          edges=frame.edges if frame.labels is None else None)
        spread = plane_spread(kernel, trusted > 0, trusted)
    frame.set_confidence(expected_error(depth, spread, trusted))
    return frame.confidence
