"""`segment.felzenszwalb`: graph-based colour segmentation (Felzenszwalb & Huttenlocher 2004, scikit-image)."""
from __future__ import annotations

import numpy as np

from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("segment")
class Felzenszwalb(Plugin):
    """Felzenszwalb graph segmentation of the RGB image; every segment becomes one object."""

    name = "felzenszwalb"
    requires = ("rgb",)
    provides = ("labels",)
    lazy_imports = ("skimage.segmentation", "depthkit.segmentation")
    params = (
        Param("scale", float, 200.0, "larger = larger segments (scikit-image `scale`)", minimum=1e-6),
        Param("sigma", float, 0.8, "Gaussian pre-smoothing (pixels)", minimum=0.0, maximum=100.0),
        Param("min_size", int, 50, "segments smaller than this (pixels) are merged into a neighbour", minimum=1,
              maximum=10**9),
    )

    def run(self, frame: Frame) -> None:
        from skimage.segmentation import felzenszwalb

        from depthkit.segmentation import relabel_sequential

        seg = felzenszwalb(frame.rgb, scale=self["scale"], sigma=self["sigma"], min_size=self["min_size"])
        labels = relabel_sequential(np.asarray(seg, dtype=np.int64) + 1)
        frame.set_labels(labels)
        frame.log["segments"] = int(labels.max())
