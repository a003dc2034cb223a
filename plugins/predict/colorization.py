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
    provides = ("depth_pred", "sample_weight")
    lazy_imports = ("depthkit.colorization", "depthkit.robust")
    params = (Param("alpha", float, 100.0, "weight of the samples (toolbox: 1 = soft; large = pinned)", minimum=1e-6),
              Param("robust", bool, True, "estimate each sample's reliability (depthkit.robust) and pin only the "
                    "trusted samples"))

    def run(self, frame: Frame) -> None:
        from depthkit.colorization import colorize_fill

        if self["robust"]:
            from depthkit.robust import ensure_reliability

            ensure_reliability(frame)
        sparse = frame.trusted_sparse if self["robust"] else frame.sparse
        frame.set_depth_pred(colorize_fill(frame.rgb, sparse, self["alpha"]))
