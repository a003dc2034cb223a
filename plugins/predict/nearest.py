"""`predict.nearest`: every pixel takes the depth of its nearest sparse sample."""
from __future__ import annotations

from depthkit.frame import Frame
from depthkit.plugin import Plugin
from depthkit.registry import register


@register("predict")
class NearestPredictor(Plugin):
    """Nearest-sample fill (Euclidean distance in pixels): a piecewise-constant Voronoi map."""

    name = "nearest"
    requires = ("sparse",)
    provides = ("depth_pred",)
    lazy_imports = ("depthkit.interpolation", "scipy.ndimage")

    def run(self, frame: Frame) -> None:
        from depthkit.interpolation import nearest_fill

        u, v, z = frame.sample_pixels
        frame.set_depth_pred(nearest_fill(u, v, z, frame.shape))
