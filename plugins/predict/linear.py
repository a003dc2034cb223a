"""`predict.linear`: linear interpolation of the sparse samples (nearest outside their hull)."""
from __future__ import annotations

import numpy as np

from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.plugin import Plugin
from depthkit.registry import register


def interpolate_linear(u: np.ndarray, v: np.ndarray, z: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """H×W float32: Delaunay-linear interpolation of samples (u, v, z), nearest sample outside the hull.

    >>> d = interpolate_linear(np.array([0, 2, 0, 2]), np.array([0, 0, 2, 2]), np.array([1., 1., 3., 3.]), (3, 3))
    >>> d[1].tolist()
    [2.0, 2.0, 2.0]
    """
    from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

    h, w = shape
    pts = np.stack([u, v], axis=1).astype(np.float64)
    if len(z) == 0:
        raise DataError("predict.linear: no sparse samples to interpolate")
    gv, gu = np.mgrid[0:h, 0:w]
    query = np.stack([gu.ravel(), gv.ravel()], axis=1).astype(np.float64)
    nearest = NearestNDInterpolator(pts, z)(query)
    if len(z) >= 3 and np.linalg.matrix_rank(pts - pts.mean(0)) == 2:
        lin = LinearNDInterpolator(pts, z)(query)
        out = np.where(np.isnan(lin), nearest, lin)
    else:
        out = nearest
    return out.reshape(h, w).astype(np.float32)


@register("predict")
class LinearPredictor(Plugin):
    """Linear interpolation of the sparse samples over their Delaunay triangulation; nearest outside."""

    name = "linear"
    requires = ("sparse",)
    provides = ("depth_pred",)

    def run(self, frame: Frame) -> None:
        u, v, z = frame.sample_pixels
        frame.set_depth_pred(interpolate_linear(u, v, z, frame.shape))
