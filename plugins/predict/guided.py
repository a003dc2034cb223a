"""`predict.guided`: colour- and segment-aware local plane fits of the samples (weight-free, robust).

Every pixel gets the value of a weighted least-squares plane through the
samples, the weights decaying with an edge-aware geodesic distance (pixels +
colour change + crossed segment boundaries); see `depthkit.propagation`.
With `use: auto` the segment stage's `labels` act as barriers when present,
else the edge stage's `edges`, else colour alone guides.

With `robust` (the default) every sample's reliability is estimated first
(`depthkit.robust`: leave-one-out residuals against the others' edge-aware fit, a
two-class mixture and local consensus); the fit weights the samples by it, the map
passes only through trusted samples, and `frame.sample_weight` carries the weights
to later stages (SMD anchors only on trusted samples). With `shrink` the exact
correction is scaled by how much of the residuals cross-validation finds to be
signal, so noisy samples are smoothed, not interpolated; with `smooth` too, such
frames also try wider kernels (`depthkit.propagation.choose_fit`), chosen by the
same cross-validation, so that each pixel averages more of the noisy samples. With
`adapt` every frame also tries planes in inverse depth (a scene plane is linear in 1/z
across the image) and a kernel half as wide, kept only where the cross-validation finds
them better by more than a standard error (dense LiDAR does; sparse indoor frames mostly not).
Logs `frame.log["guided"]` = {"sigma_s": pixels, "ridge": the slope damping used,
"shrink": the correction factor, "smoothing": 0 = none of `SMOOTH_CANDIDATES`, k = its k-th,
"inverse": planes fitted to 1/z, "barriers": what was used} and `frame.log["samples"]`.
"""
from __future__ import annotations

from typing import Any

from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("predict")
class GuidedPredictor(Plugin):
    """Edge-aware local plane fits of the samples (domain-transform normalised convolution, RGB + segments)."""

    name = "guided"
    requires = ("rgb", "sparse")
    provides = ("depth_pred", "sample_weight")
    lazy_imports = ("depthkit.propagation", "depthkit.robust", "depthkit.interpolation", "scipy.interpolate",
                    "scipy.ndimage")
    params = (
        Param("spacing", float, 1.0, "kernel size σ_s in units of the mean sample spacing √(H·W/N)", minimum=0.05,
              maximum=10.0),
        Param("sigma_r", float, None, "colour tolerance in mean neighbour steps (default 12 with barriers, 5 without)",
              minimum=1e-3, optional=True),
        Param("barrier", float, 1.5, "extra cost of crossing a segment boundary / edge, in units of σ_r", minimum=0.0),
        Param("use", str, "auto", "barriers: auto (labels, else edges), labels, edges, none",
              choices=("auto", "labels", "edges", "none")),
        Param("ridge", float, None, "slope damping (0 = pure planes, large = weighted mean); default: chosen per "
              "frame by 2-fold cross-validation on the samples", minimum=0.0, maximum=1e6, optional=True),
        Param("iterations", int, 2, "row+column filter passes", minimum=1, maximum=10),
        Param("exact", bool, True, "add the linear interpolation of the trusted samples' residuals"),
        Param("clamp", bool, True, "clamp to the range of the trusted samples"),
        Param("robust", bool, True, "estimate each sample's reliability and do not follow the untrusted ones"),
        # shrink, smooth and adapt default to None, "on where it applies" (see `switches_of`): true is refused where it
        # could change nothing, false is always taken
        Param("shrink", bool, None, "with exact, scale the exact correction by the cross-validated share of signal "
              "in the residuals (noisy samples are smoothed, exact ones still passed through); default: on with "
              "exact", optional=True),
        Param("smooth", bool, None, "with shrink, frames whose samples look noisy also try wider kernels, chosen "
              "by the same cross-validation; default: on with shrink", optional=True),
        Param("adapt", bool, None, "with shrink, every frame also tries inverse-depth planes and a kernel half as "
              "wide, kept where cross-validation finds them better by more than a standard error; default: on "
              "with shrink", optional=True),
        Param("edge_fill", float, 0.5, "the exact correction first spreads the residuals edge-aware with the kernel "
              "narrowed by this factor, then interpolates what is left linearly (0 = linear only)", minimum=0.0,
              maximum=1.0),
    )

    @classmethod
    def check(cls, params, available) -> None:
        super().check(params, available)
        from depthkit.errors import UsageError

        for wanted, stage in (("labels", "a segment"), ("edges", "an edge")):
            if params["use"] == wanted and wanted not in available:
                raise UsageError(f"{cls.qualified_name()}: use={wanted} needs {wanted}, which no earlier stage "
                                 f"provides (add {stage} stage before it, or use: auto)")

    @classmethod
    def reads(cls, params: dict[str, Any], available: frozenset[str]) -> tuple[str, ...]:
        """The barriers `use` names; auto reads labels, and edges only where no earlier stage gave labels."""
        auto = ("labels",) if "labels" in available else ("labels", "edges")
        return cls.requires + {"auto": auto, "labels": ("labels",), "edges": ("edges",), "none": ()}[params["use"]]

    @classmethod
    def check_params(cls, params) -> None:
        """A value that changes nothing was taken silently (as deform's smoothed_alpha with spokes is refused):
        barrier without barriers, edge_fill without the exact correction, shrink: true with exact: false and
        smooth/adapt: true with shrink off (they act only inside shrink's cross-validation)."""
        from depthkit.errors import UsageError

        default = {p.name: p.default for p in cls.params}
        for name, applies, needed, fix in (("barrier", params["use"] != "none", "barriers (use: auto, labels or "
                                            "edges)", "use: auto"),
                                           ("edge_fill", params["exact"], "exact: true", "exact: true")):
            if not applies and params[name] != default[name]:
                raise UsageError(f"{cls.qualified_name()}: parameter '{name}' ({params[name]}) applies with {needed} "
                                 f"only; set {fix}, or leave {name} out")
        shrink = cls.switches_of(params)["shrink"]
        for name, applies, needed in (("shrink", params["exact"], "exact: true"),
                                      ("smooth", shrink, "shrink (and exact: true)"),
                                      ("adapt", shrink, "shrink (and exact: true)")):
            if params[name] is True and not applies:
                raise UsageError(f"{cls.qualified_name()}: parameter '{name}' (true) applies with {needed} only; "
                                 f"leave {name} out (it is on wherever it applies), or set {name}: false")

    @staticmethod
    def switches_of(params: dict[str, Any]) -> dict[str, bool]:
        """shrink, smooth and adapt as they apply: None (the default) is on where its condition holds."""
        shrink = bool(params["exact"]) and params["shrink"] is not False
        return {"shrink": shrink, "smooth": shrink and params["smooth"] is not False,
                "adapt": shrink and params["adapt"] is not False}

    def run(self, frame: Frame) -> None:
        from depthkit.propagation import guided_plane_fit
        from depthkit.robust import frame_reliability

        use = self["use"]
        labels = frame.labels if use in ("auto", "labels") else None
        edges = frame.edges if (use == "edges" or (use == "auto" and labels is None)) else None
        for wanted, have, stage in (("labels", labels, "a segment"), ("edges", edges, "an edge")):
            if use == wanted and have is None:
                raise DataError(f"predict.guided: use={wanted} but the frame has no {wanted} (add {stage} stage)")
        shape = dict(spacing=self["spacing"], sigma_r=self["sigma_r"], iterations=self["iterations"], labels=labels,
                     edges=edges, barrier=self["barrier"])
        if self["robust"]:
            frame_reliability(frame, **shape)
        info: dict = {}
        on = self.switches_of(self.params_values)
        pred = guided_plane_fit(
            frame.rgb, frame.sparse, ridge=self["ridge"], exact=self["exact"], clamp=self["clamp"],
            weights=frame.sample_weight, shrink=on["shrink"], smooth=on["smooth"], adapt=on["adapt"],
            edge_fill=self["edge_fill"], spread=True, info=info, **shape,
        )
        frame.set_depth_pred(pred)
        frame.aux["plane_spread"] = info.pop("plane_spread")
        frame.log["guided"] = {
            "sigma_s": round(info["sigma_s"], 2), "ridge": info["ridge"], "shrink": info["shrink"],
            "smoothing": info["smoothing"], "inverse": info["inverse"],
            "barriers": "labels" if labels is not None else "edges" if edges is not None else "none",
        }
