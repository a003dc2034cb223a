"""`predict.per-object`: interpolate each object's samples inside that object only.

Samples of one object never leak into a neighbour. Objects with fewer than
`min_samples` samples, and unlabelled pixels (label 0), take the `fallback`
prediction made from all samples: `guided` (edge-aware plane fits,
depthkit.propagation), `linear` or `nearest`. Counts go to
`frame.log["per_object"]`.
"""
from __future__ import annotations

from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("predict")
class PerObjectPredictor(Plugin):
    """Per-object interpolation of the samples (no leaking across objects), global fallback."""

    name = "per-object"
    requires = ("rgb", "sparse", "labels")
    provides = ("depth_pred", "sample_weight")
    lazy_imports = ("depthkit.propagation", "depthkit.interpolation", "depthkit.robust")
    params = (
        Param("method", str, "linear", "inside each object: linear or nearest", choices=("linear", "nearest")),
        Param("min_samples", int, 3, "objects with fewer samples take the fallback", minimum=1),
        Param("fallback", str, "linear", "for sample-poor objects and unlabelled pixels",
              choices=("linear", "nearest", "guided")),
        Param("robust", bool, True, "estimate each sample's reliability (depthkit.robust) and use only the trusted "
              "samples"),
    )

    def run(self, frame: Frame) -> None:
        from depthkit.interpolation import linear_fill, nearest_fill, per_mask_fill

        if self["robust"]:
            from depthkit.robust import ensure_reliability

            ensure_reliability(frame)
        u, v, z = frame.trusted_pixels if self["robust"] else frame.sample_pixels
        if self["fallback"] == "guided":
            from depthkit.propagation import guided_plane_fit

            weights = frame.sample_weight if self["robust"] else None
            base = guided_plane_fit(frame.rgb, frame.sparse, labels=frame.labels, weights=weights, shrink=True)
        elif self["fallback"] == "nearest":
            base = nearest_fill(u, v, z, frame.shape)
        else:
            base = linear_fill(u, v, z, frame.shape)
        assert frame.labels is not None  # a required field: the pipeline checks it is there
        pred, counts = per_mask_fill(u, v, z, frame.labels, base, self["min_samples"], self["method"])
        frame.set_depth_pred(pred)
        frame.log["per_object"] = counts
