"""`segment.slic`: SLIC superpixels (Achanta et al. 2012, scikit-image) in Lab colour."""
from __future__ import annotations

import numpy as np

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

    def segments_for(self, frame: Frame) -> int:
        """`n_segments`, at most one superpixel per `MIN_SEGMENT_PIXELS` pixels of the frame (one warning line
        when that is fewer): more gave one object per pixel (no mesh) without a word."""
        h, w = frame.shape
        most = max(1, h * w // MIN_SEGMENT_PIXELS)
        if self["n_segments"] <= most:
            return self["n_segments"]
        import logging

        logging.getLogger("depthkit").warning(
            "%s: %s: n_segments=%d asks for superpixels of under %d pixels in the %dx%d image; using %d",
            frame.name, self.qualified_name(), self["n_segments"], MIN_SEGMENT_PIXELS, w, h, most)
        return most

    def run(self, frame: Frame) -> None:
        from skimage.segmentation import slic

        from depthkit.segmentation import relabel_sequential

        seg = slic(frame.rgb, n_segments=self.segments_for(frame), compactness=self["compactness"], sigma=self["sigma"],
                   start_label=1, enforce_connectivity=True)
        labels = relabel_sequential(np.asarray(seg, dtype=np.int64))
        frame.set_labels(labels)
        frame.log["segments"] = int(labels.max())
