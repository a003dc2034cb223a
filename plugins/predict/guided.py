"""`predict.guided`: colour- and segment-aware local plane fits of the samples (weight-free).

Every pixel gets the value of a weighted least-squares plane through the
samples, the weights decaying with an edge-aware geodesic distance (pixels +
colour change + crossed segment boundaries); see `depthkit.propagation`.
With `use: auto` the segment stage's `labels` act as barriers when present,
else the edge stage's `edges`, else colour alone guides.
Logs `frame.log["guided"]` = {"sigma_s": pixels, "ridge": the slope damping used,
"barriers": what was used}.
"""
from __future__ import annotations

from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("predict")
class GuidedPredictor(Plugin):
    """Edge-aware local plane fits of the samples (domain-transform normalised convolution, RGB + segments)."""

    name = "guided"
    requires = ("rgb", "sparse")
    provides = ("depth_pred",)
    lazy_imports = ("depthkit.propagation", "depthkit.interpolation", "scipy.interpolate", "scipy.ndimage")
    params = (
        Param("spacing", float, 1.0, "kernel size σ_s in units of the mean sample spacing √(H·W/N)", minimum=0.05),
        Param("sigma_r", float, None, "colour tolerance in mean neighbour steps (default 12 with barriers, 5 without)",
              minimum=1e-3, optional=True),
        Param("barrier", float, 1.5, "extra cost of crossing a segment boundary / edge, in units of σ_r", minimum=0.0),
        Param("use", str, "auto", "barriers: auto (labels, else edges), labels, edges, none",
              choices=("auto", "labels", "edges", "none")),
        Param("ridge", float, None, "slope damping (0 = pure planes, large = weighted mean); default: chosen per "
              "frame by 2-fold cross-validation on the samples", minimum=0.0, optional=True),
        Param("iterations", int, 2, "row+column filter passes", minimum=1, maximum=10),
        Param("exact", bool, True, "add the linear interpolation of the residuals so samples are honoured"),
        Param("clamp", bool, True, "clamp to the range of the samples"),
    )

    def run(self, frame: Frame) -> None:
        from depthkit.propagation import guided_plane_fit

        use = self["use"]
        labels = frame.labels if use in ("auto", "labels") else None
        edges = frame.edges if (use == "edges" or (use == "auto" and labels is None)) else None
        for wanted, have, stage in (("labels", labels, "segment"), ("edges", edges, "edge")):
            if use == wanted and have is None:
                raise DataError(f"predict.guided: use={wanted} but the frame has no {wanted} (add a {stage} stage)")
        info: dict = {}
        pred = guided_plane_fit(
            frame.rgb, frame.sparse, spacing=self["spacing"], sigma_r=self["sigma_r"], ridge=self["ridge"],
            iterations=self["iterations"], labels=labels, edges=edges, barrier=self["barrier"],
            exact=self["exact"], clamp=self["clamp"], info=info,
        )
        frame.set_depth_pred(pred)
        frame.log["guided"] = {
            "sigma_s": round(info["sigma_s"], 2), "ridge": info["ridge"],
            "barriers": "labels" if labels is not None else "edges" if edges is not None else "none",
        }
