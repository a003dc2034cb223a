"""`rasterize.vertices`: the paper's regeneration — each deformed vertex's depth written to its own pixel.

Reads `meshes_deformed` with `frame.aux["deformed_mesh_pixels"]` (else the undeformed
vertices are projected to find each vertex's pixel) and `depth_pred` for the fallback;
writes `depth` (the deformed vertex's z, metres) and `object_ids`. Pixels without a
vertex take `fallback`: "corrected" (default: the prediction × the deform stage's
`frame.aux["correction_ratio"]` when it left one, else the prediction), "prediction" or "zero".
Vertices the deform stage kept and marked (`frame.aux["kept_vertices"]`) have their depth
multiplied by that ratio too.
"""
from __future__ import annotations

from depthkit.frame import Frame
from depthkit.geometry import deformed_pixels, kept_vertices, splat_vertices, store_depth
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("rasterize")
class VertexRasterizer(Plugin):
    """Depth from each deformed vertex at its own pixel (the paper's path); no vertex -> fallback."""

    name = "vertices"
    requires = ("meshes_deformed",)
    provides = ("depth", "object_ids")
    lazy_imports = ("depthkit.geometry",)
    params = (Param("fallback", str, "corrected", "pixels without a vertex: corrected (prediction x the "
                    "deform stage's correction ratio), prediction or zero",
                    choices=("corrected", "prediction", "zero")),)

    def run(self, frame: Frame) -> None:
        depth, ids, flagged = splat_vertices(frame.meshes_deformed, deformed_pixels(frame), frame.shape,
                                             kept_vertices(frame) or {})
        mode = "vertices" if self["fallback"] == "corrected" else self["fallback"]
        store_depth(frame, depth, ids, depth > 0, mode, splat=(depth.copy(), ids.copy()), flagged=flagged)
