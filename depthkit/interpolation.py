"""Scattered-sample interpolation on the pixel grid (nearest, linear, per-mask).

Samples are given as (u, v, z): column, row (0-based pixels) and depth (metres).
Results are H×W float32 depth maps in metres.

>>> nearest_fill(np.array([0, 2]), np.array([0, 0]), np.array([1.0, 3.0]), (1, 3)).tolist()
[[1.0, 1.0, 3.0]]
"""
from __future__ import annotations

import numpy as np

from depthkit.errors import DataError


def nearest_fill(u: np.ndarray, v: np.ndarray, z: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """H×W float32: every pixel takes the depth of its Euclidean-nearest sample.

    Ties are broken by `scipy.ndimage.distance_transform_edt` (deterministic).
    """
    from scipy import ndimage

    if len(z) == 0:
        raise DataError("interpolation: no sparse samples to fill from")
    h, w = shape
    grid = np.zeros((h, w), dtype=np.float32)
    grid[v, u] = z
    holes = np.ones((h, w), dtype=bool)
    holes[v, u] = False
    _, (iv, iu) = ndimage.distance_transform_edt(holes, return_indices=True)
    return grid[iv, iu].astype(np.float32)


def _spans_plane(pts: np.ndarray) -> bool:
    """True when N×2 points are not all on one line (no BLAS call: a LAPACK SVD here would wake
    OpenBLAS's thread pool, whose spinning threads cost more CPU than the interpolation)."""
    c = pts - pts.mean(0)
    suu, svv, suv = float((c[:, 0] ** 2).sum()), float((c[:, 1] ** 2).sum()), float((c[:, 0] * c[:, 1]).sum())
    return suu * svv - suv * suv > 1e-9 * max(suu * svv, 1e-300)


def linear_fill(u: np.ndarray, v: np.ndarray, z: np.ndarray, shape: tuple[int, int],
                mask: np.ndarray | None = None) -> np.ndarray:
    """H×W float32 Delaunay-linear interpolation of (u, v, z); nearest sample outside the hull.

    With `mask` (H×W bool) only pixels inside it are computed; the rest are 0.
    Fewer than 3 samples, or collinear ones, give the nearest-sample fill.

    >>> d = linear_fill(np.array([0, 2, 0, 2]), np.array([0, 0, 2, 2]), np.array([1., 1., 3., 3.]), (3, 3))
    >>> d[1].tolist()
    [2.0, 2.0, 2.0]
    """
    h, w = shape
    if mask is None:
        qv, qu = np.mgrid[0:h, 0:w]
        qv, qu = qv.ravel(), qu.ravel()
    else:
        qv, qu = np.nonzero(mask)
    out = np.zeros((h, w), dtype=np.float32)
    out[qv, qu] = linear_fill_at(u, v, z, qu, qv)
    return out


def linear_fill_at(u: np.ndarray, v: np.ndarray, z: np.ndarray, qu: np.ndarray, qv: np.ndarray,
                   triangulations: dict | None = None) -> np.ndarray:
    """`linear_fill` of (u, v, z) evaluated at the M query pixels (qu, qv) only: M float64.

    `triangulations` (a dict the caller keeps): the Delaunay triangulation of each point set is kept there
    and reused by later calls on the same (u, v) with other values (the same result, bit for bit; building
    one and its barycentric transforms is most of the time on dense samples: ~2 s for 38,400 points).

    >>> linear_fill_at(np.array([0, 2, 0, 2]), np.array([0, 0, 2, 2]), np.array([1., 1., 3., 3.]),
    ...                np.array([1, 5]), np.array([1, 0])).tolist()
    [2.0, 1.0]
    """
    from scipy.interpolate import LinearNDInterpolator
    from scipy.spatial import cKDTree

    if len(z) == 0:
        raise DataError("interpolation: no sparse samples to interpolate")
    pts = np.stack([u, v], axis=1).astype(np.float64)
    query = np.stack([qu, qv], axis=1).astype(np.float64)
    z = np.asarray(z, dtype=np.float64)
    vals = np.full(len(query), np.nan)
    if len(z) >= 3 and _spans_plane(pts):
        if triangulations is None:
            vals = LinearNDInterpolator(pts, z)(query)
        else:
            from scipy.spatial import Delaunay

            key = pts.tobytes()
            if key not in triangulations:
                triangulations[key] = Delaunay(pts)
            vals = LinearNDInterpolator(triangulations[key], z)(query)
    miss = np.isnan(vals)
    if miss.any():
        _, idx = cKDTree(pts).query(query[miss])
        vals[miss] = z[idx]
    return vals


def per_mask_fill(u: np.ndarray, v: np.ndarray, z: np.ndarray, labels: np.ndarray, fallback: np.ndarray,
                  min_samples: int = 3, method: str = "linear") -> tuple[np.ndarray, dict[str, int]]:
    """Interpolate the samples of each object only inside that object.

    `labels` H×W ints (0 = no object); `fallback` H×W depth used for unlabelled
    pixels and for objects holding fewer than `min_samples` samples. `method`
    is "linear" (Delaunay inside the object, nearest object sample outside its
    hull) or "nearest". Returns (depth H×W float32, counts of objects filled /
    falling back).
    """
    labels = np.asarray(labels)
    out = np.asarray(fallback, dtype=np.float32).copy()
    sample_obj = labels[v, u]
    filled = fell_back = 0
    for oid in np.unique(labels):
        if oid <= 0:
            continue
        sel = sample_obj == oid
        if int(sel.sum()) < max(min_samples, 1):
            fell_back += 1
            continue
        mask = labels == oid
        if method == "nearest":
            vals = nearest_fill(u[sel], v[sel], z[sel], labels.shape)
        else:
            vals = linear_fill(u[sel], v[sel], z[sel], labels.shape, mask=mask)
        out[mask] = vals[mask]
        filled += 1
    return out, {"objects_filled": filled, "objects_fallback": fell_back}
