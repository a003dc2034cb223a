"""`edge.boundary`: exact label boundaries (every pixel next to another label), `width` pixels wide."""
from __future__ import annotations

from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("edge")
class LabelBoundary(Plugin):
    """Exact segment boundaries: pixels with a 4-neighbour of another label, grown to `width` pixels."""

    name = "boundary"
    requires = ("labels",)
    provides = ("edges",)
    lazy_imports = ("depthkit.segmentation",)
    params = (Param("width", int, 1, "1 = the pixels on both sides of each change; each extra unit dilates by a pixel",
                    minimum=1, maximum=50),)

    def run(self, frame: Frame) -> None:
        from depthkit.segmentation import label_boundaries

        assert frame.labels is not None  # a required field: the pipeline checks it is there
        frame.edges = label_boundaries(frame.labels, self["width"])
        frame.log["edge_pixels"] = int(frame.edges.sum())
