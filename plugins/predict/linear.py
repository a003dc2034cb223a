"""`predict.linear`: linear interpolation of the sparse samples (nearest outside their hull)."""
from __future__ import annotations

import numpy as np

from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


def interpolate_linear(u: np.ndarray, v: np.ndarray, z: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """H×W float32: Delaunay-linear interpolation of samples (u, v, z), nearest sample outside the hull.

    Kept for callers of this module; the maths lives in `depthkit.interpolation.linear_fill`.

    >>> d = interpolate_linear(np.array([0, 2, 0, 2]), np.array([0, 0, 2, 2]), np.array([1., 1., 3., 3.]), (3, 3))
    >>> d[1].tolist()
    [2.0, 2.0, 2.0]
    """
    from depthkit.interpolation import linear_fill

    return linear_fill(u, v, z, shape)


@register("predict")
class LinearPredictor(Plugin):
    """Linear interpolation of the sparse samples over their Delaunay triangulation; nearest outside."""

    name = "linear"
    requires = ("sparse",)
    provides = ("depth_pred", "sample_weight")
    lazy_imports = ("depthkit.interpolation", "depthkit.robust", "scipy.interpolate", "scipy.ndimage")
    params = (Param("robust", bool, True, "estimate each sample's reliability (depthkit.robust) and interpolate "
                    "only the trusted samples"),)

    def run(self, frame: Frame) -> None:
        if self["robust"]:
            from depthkit.robust import ensure_reliability

            ensure_reliability(frame)
        u, v, z = frame.trusted_pixels if self["robust"] else frame.sample_pixels
        frame.set_depth_pred(interpolate_linear(u, v, z, frame.shape))
