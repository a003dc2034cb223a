"""`segment.geometric`: colour segments merged and split by 3-D geometry.

1. Felzenszwalb colour segments (over-segmentation, `scale`).
2. A depth map: the frame's `depth_pred` when an earlier predict stage made
   one, else an internal first pass of `depthkit.propagation.guided_plane_fit`
   with the colour segments as barriers (the samples alone, no weights).
3. Segments are split along depth discontinuities (relative step > `split`)
   and adjacent segments that continue each other in 3-D (relative depth step
   across the boundary < `jump`, plane normals within `angle` degrees) merge:
   a textured wall becomes one object, a chair in front of a same-coloured
   wall is cut from it.

Plane fits are done in numpy per segment (covariance eigenvectors), which gives
the same planes as Open3D `segment_plane` without RANSAC's cost.
Logs `frame.log["geometric"]` = {"colour_segments", "segments"}.
"""
from __future__ import annotations

import numpy as np

from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("segment")
class GeometricSegmenter(Plugin):
    """Colour segments split at depth jumps and merged when coplanar (depth from depth_pred or the samples)."""

    name = "geometric"
    requires = ("rgb", "sparse", "intrinsics")
    provides = ("labels",)
    uses = ("depth_pred",)  # geometry from the prediction when there is one, else from the samples
    either_order = ("depth_pred",)  # segment first (the samples' geometry) is as meant as predict first
    lazy_imports = ("skimage.segmentation", "depthkit.segmentation", "depthkit.propagation")
    params = (
        Param("scale", float, 200.0, "Felzenszwalb scale of the colour over-segmentation", minimum=1e-6),
        Param("sigma", float, 0.8, "Felzenszwalb pre-smoothing (pixels)", minimum=0.0, maximum=100.0),
        Param("min_size", int, 50, "smallest segment (pixels)", minimum=1, maximum=10**9),
        Param("jump", float, 0.03, "merge: largest mean relative depth step across a shared boundary", minimum=0.0),
        Param("angle", float, 15.0, "merge: largest angle between the two planes' normals (degrees)",
              minimum=0.0, maximum=90.0),
        Param("split", float, 0.0,
              "split at relative depth steps above this (0 = never; meant for a network depth_pred)",
              minimum=0.0),
    )

    def run(self, frame: Frame) -> None:
        from skimage.segmentation import felzenszwalb

        from depthkit.camera import backproject
        from depthkit.segmentation import merge_coplanar, relabel_sequential, split_at_jumps

        colour = felzenszwalb(frame.rgb, scale=self["scale"], sigma=self["sigma"], min_size=self["min_size"])
        labels = relabel_sequential(np.asarray(colour, dtype=np.int64) + 1)
        if frame.depth_pred is not None and np.all(frame.depth_pred > 0):
            depth = frame.depth_pred
        else:
            from depthkit.propagation import guided_plane_fit

            depth = guided_plane_fit(frame.rgb, frame.sparse, labels=labels)
        depth = np.maximum(depth.astype(np.float64), 1e-3)
        n_colour = int(labels.max())
        if self["split"] > 0:
            labels = split_at_jumps(labels, depth, self["split"], self["min_size"])
        points = backproject(depth, frame.intrinsics)
        labels = merge_coplanar(labels, depth, points, self["jump"], self["angle"])
        frame.set_labels(labels)
        frame.log["geometric"] = {"colour_segments": n_colour, "segments": int(labels.max())}
