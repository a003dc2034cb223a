"""`segment.slic`: SLIC superpixels (Achanta et al. 2012, scikit-image) in Lab colour."""
from __future__ import annotations

import numpy as np

from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("segment")
class Slic(Plugin):
    """SLIC superpixels (k-means in Lab + position); each superpixel becomes one object."""

    name = "slic"
    requires = ("rgb",)
    provides = ("labels",)
    lazy_imports = ("skimage.segmentation", "depthkit.segmentation")
    params = (
        Param("n_segments", int, 300, "approximate number of superpixels", minimum=1),
        Param("compactness", float, 10.0, "colour vs space trade-off (larger = squarer)", minimum=1e-6),
        Param("sigma", float, 1.0, "Gaussian pre-smoothing (pixels)", minimum=0.0, maximum=100.0),
    )

    def run(self, frame: Frame) -> None:
        from skimage.segmentation import slic

        from depthkit.segmentation import relabel_sequential

        seg = slic(frame.rgb, n_segments=self["n_segments"], compactness=self["compactness"], sigma=self["sigma"],
                   start_label=1, enforce_connectivity=True)
        labels = relabel_sequential(np.asarray(seg, dtype=np.int64))
        frame.set_labels(labels)
        frame.log["segments"] = int(labels.max())
