"""`rasterize.raycast`: z-depth and object ids by casting one ray per pixel into every deformed mesh.

Reads `meshes_deformed` (and `depth_pred` for the fallback); writes `depth` (H×W float32
metres) and `object_ids` (H×W int32, the object whose mesh the pixel's ray hit; 0 = none or
background object 0). All meshes go into one Open3D `RaycastingScene`; rays pass through
pixel centres (principal point shifted by +0.5 for Open3D's convention), so an undeformed
mesh gives back the prediction at its vertices. Pixels whose ray misses (seams between
masks, outside every mesh) are filled by `fallback`: "vertices" (default: the depth of the
pixel's own deformed vertex; else the prediction × the deform stage's
`frame.aux["correction_ratio"]` when it left one; else the prediction), "prediction" (the
prediction as is, the paper's choice) or "zero". On the NYU benchmark (`benchmarks/smd.py`)
"vertices" beats "prediction" clearly at object boundaries, where about 7 % of the pixels
sit on mesh borders that rays graze and miss.
`frame.log["rasterize"]`: pixel counts (covered, from_vertices, from_prediction, empty).
"""
from __future__ import annotations

from depthkit.frame import Frame
from depthkit.geometry import FALLBACKS, raycast_depth, store_depth
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("rasterize")
class RaycastRasterizer(Plugin):
    """Depth and object ids by raycasting every deformed mesh at once (misses take the fallback)."""

    name = "raycast"
    requires = ("meshes_deformed",)
    provides = ("depth", "object_ids")
    params = (Param("fallback", str, "vertices", "pixels no ray hits: vertices (own deformed vertex, then "
                    "corrected prediction), prediction or zero", choices=FALLBACKS),)

    def run(self, frame: Frame) -> None:
        depth, ids, hit = raycast_depth(frame.meshes_deformed, frame.intrinsics)
        store_depth(frame, depth, ids, hit, self["fallback"])
