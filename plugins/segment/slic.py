"""`segment.slic`: SLIC superpixels (Achanta et al. 2012, scikit-image) in Lab colour."""
from __future__ import annotations

import numpy as np

from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register

#: The fewest pixels a superpixel is asked to have: SLIC's seed grid has a step of √(pixels / n_segments), and a
#: step under 2 pixels gives one object per pixel (no mesh has a triangle; the segmentation says nothing).
MIN_SEGMENT_PIXELS = 4


@register("segment")
class Slic(Plugin):
    """SLIC superpixels (k-means in Lab + position); each superpixel becomes one object."""

    name = "slic"
    requires = ("rgb",)
    provides = ("labels",)
    lazy_imports = ("skimage.segmentation", "depthkit.segmentation")
    params = (
        Param("n_segments", int, 300, "approximate number of superpixels (at most one per "
              f"{MIN_SEGMENT_PIXELS} pixels of the image)", minimum=1, maximum=1_000_000),
        Param("compactness", float, 10.0, "colour vs space trade-off (larger = squarer)", minimum=1e-6),
        Param("sigma", float, 1.0, "Gaussian pre-smoothing (pixels)", minimum=0.0, maximum=100.0),
    )

    def check_frame(self, frame: Frame) -> None:
        """More superpixels than the image has room for: one object per pixel was returned without a word."""
        h, w = frame.shape
        most = max(1, h * w // MIN_SEGMENT_PIXELS)
        if self["n_segments"] > most:
            raise DataError(f"{self.qualified_name()}: parameter 'n_segments' ({self['n_segments']}) asks for "
                            f"superpixels of under {MIN_SEGMENT_PIXELS} pixels in the {w}x{h} image; use at most "
                            f"{most}")

    def run(self, frame: Frame) -> None:
        from skimage.segmentation import slic

        from depthkit.segmentation import relabel_sequential

        self.check_frame(frame)  # a plugin called on its own checks too

        seg = slic(frame.rgb, n_segments=self["n_segments"], compactness=self["compactness"], sigma=self["sigma"],
                   start_label=1, enforce_connectivity=True)
        labels = relabel_sequential(np.asarray(seg, dtype=np.int64))
        frame.set_labels(labels)
        frame.log["segments"] = int(labels.max())
