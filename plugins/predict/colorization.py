"""`predict.colorization`: Levin-style colorization fill (the NYU toolbox's), a slow baseline for `guided`."""
from __future__ import annotations

from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("predict")
class ColorizationPredictor(Plugin):
    """Levin colorization of the samples over grey-level affinities (NYU toolbox weights, one sparse LU solve)."""

    name = "colorization"
    requires = ("rgb", "sparse")
    provides = ("depth_pred",)
    lazy_imports = ("depthkit.colorization",)
    params = (Param("alpha", float, 100.0, "weight of the samples (toolbox: 1 = soft; large = pinned)", minimum=1e-6),)

    def run(self, frame: Frame) -> None:
        from depthkit.colorization import colorize_fill

        frame.set_depth_pred(colorize_fill(frame.rgb, frame.sparse, self["alpha"]))
