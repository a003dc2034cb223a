"""`predict.nearest`: every pixel takes the depth of its nearest sparse sample."""
from __future__ import annotations

from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("predict")
class NearestPredictor(Plugin):
    """Nearest-sample fill (Euclidean distance in pixels): a piecewise-constant Voronoi map."""

    name = "nearest"
    requires = ("sparse",)
    provides = ("depth_pred", "sample_weight")
    lazy_imports = ("depthkit.interpolation", "depthkit.robust", "scipy.ndimage")
    params = (Param("robust", bool, True, "estimate each sample's reliability (depthkit.robust) and fill from the "
                    "trusted samples only"),)

    def run(self, frame: Frame) -> None:
        from depthkit.interpolation import nearest_fill

        if self["robust"]:
            from depthkit.robust import ensure_reliability

            ensure_reliability(frame)
        u, v, z = frame.trusted_pixels if self["robust"] else frame.sample_pixels
        frame.set_depth_pred(nearest_fill(u, v, z, frame.shape))
