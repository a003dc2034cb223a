"""`rasterize.raycast`: z-depth and object ids by casting one ray per pixel into every deformed mesh.

Reads `meshes_deformed` (and `depth_pred` for the fallback); writes `depth` (H×W float32
metres) and `object_ids` (H×W int32, the object whose mesh the pixel's ray hit; 0 = none or
background object 0). All meshes go into one Open3D `RaycastingScene`; rays pass through
pixel centres (principal point shifted by +0.5 for Open3D's convention), so an undeformed
mesh gives back the prediction at its vertices. Pixels whose ray misses (seams between
masks, outside every mesh) are filled by `fallback`: "prediction" (default), "zero", or
"vertices" (the depth of the pixel's own deformed vertex, then the prediction).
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
    params = (Param("fallback", str, "prediction", "pixels no ray hits: prediction, zero or vertices",
                    choices=FALLBACKS),)

    def run(self, frame: Frame) -> None:
        depth, ids, hit = raycast_depth(frame.meshes_deformed, frame.intrinsics)
        store_depth(frame, depth, ids, hit, self["fallback"])
