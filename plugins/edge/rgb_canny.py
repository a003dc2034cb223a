"""`edge.rgb-canny`: Canny edges of the RGB image (visual edges, for comparison with semantic ones).

Thresholds are relative by default: `low`/`high` are quantiles of the image's
gradient magnitudes (so exposure does not matter), or absolute 8-bit OpenCV
thresholds with `relative: false`.
"""
from __future__ import annotations

import numpy as np

from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("edge")
class RGBCanny(Plugin):
    """OpenCV Canny on the grey image (visual edges); thresholds as gradient quantiles by default."""

    name = "rgb-canny"
    requires = ("rgb",)
    provides = ("edges",)
    lazy_imports = ("cv2",)
    params = (
        Param("low", float, 0.7, "low threshold (a quantile in [0,1] when relative, else 8-bit units)", minimum=0.0),
        Param("high", float, 0.9, "high threshold (same units as low)", minimum=0.0),
        Param("relative", bool, True, "thresholds are quantiles of the gradient magnitude"),
        Param("blur", float, 1.0, "Gaussian blur sigma before Canny (pixels, 0 = none)", minimum=0.0,
              maximum=100.0),
    )

    @classmethod
    def check_params(cls, params) -> None:
        from depthkit.errors import UsageError

        low, high = params["low"], params["high"]
        if low > high:
            raise UsageError(f"{cls.qualified_name()}: low ({low}) must not exceed high ({high})")
        if params["relative"] and (low > 1 or high > 1):
            raise UsageError(f"{cls.qualified_name()}: relative thresholds are quantiles in [0, 1]")

    def run(self, frame: Frame) -> None:
        import cv2

        low, high = self["low"], self["high"]
        grey = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
        if self["blur"] > 0:
            grey = cv2.GaussianBlur(grey, (0, 0), self["blur"])
        if self["relative"]:
            gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0)
            gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1)
            mag = np.abs(gx) + np.abs(gy)  # OpenCV's L1 gradient, the scale Canny thresholds use
            low, high = (float(np.quantile(mag, q)) for q in (low, high))
            if high <= 0:  # a uniform image has no edges
                frame.edges = np.zeros(frame.shape, dtype=bool)
                frame.log["edge_pixels"] = 0
                return
        frame.edges = cv2.Canny(grey, low, high) > 0
        frame.log["edge_pixels"] = int(frame.edges.sum())
