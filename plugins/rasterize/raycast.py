"""`rasterize.raycast`: z-depth and object ids by casting one ray per pixel into every deformed mesh.

Reads `meshes_deformed` (and `depth_pred` for the fallback); writes `depth` (H×W float32
metres) and `object_ids` (H×W int32, the object whose mesh the pixel's ray hit; 0 = none or
background object 0). All meshes go into one Open3D `RaycastingScene` as one merged mesh whose triangle
index tells the object, cast once; rays pass through
pixel centres (principal point shifted by +0.5 for Open3D's convention), so an undeformed
mesh gives back the prediction at its vertices. Pixels whose ray misses (seams between
masks, outside every mesh) are filled by `fallback`: "vertices" (default: the depth of the
pixel's own deformed vertex; else the prediction × the deform stage's
`frame.aux["correction_ratio"]` when it left one; else the prediction), "prediction" (the
prediction as is, the paper's choice) or "zero". On the NYU benchmark (`benchmarks/smd.py`)
"vertices" beats "prediction" clearly at object boundaries, where about 7 % of the pixels
sit on mesh borders that rays graze and miss.
Pixels whose ray hits a part of a mesh that the deform stage kept as it was and marked
(`frame.aux["kept_vertices"]`, `deform.smd` with `sampleless: field`) take the
prediction-relative correction: their depth × `frame.aux["correction_ratio"]`.
With `detail: prediction` (default) a hit's depth is the prediction × the hit triangle's
interpolated deformed/input depth ratio (needs `meshes`, the undeformed meshes in the same
vertex order): on a coarse lattice (`triangulate.grid` `step` > 1) the prediction's detail
between vertices is kept, and where nothing was corrected the depth is the prediction
exactly; `detail: mesh` is the ray's z on the deformed mesh.
`frame.log["rasterize"]`: pixel counts (covered, from_vertices, from_prediction, empty).
"""
from __future__ import annotations

from depthkit.frame import Frame
from depthkit.geometry import FALLBACKS, cast_meshes, kept_vertices, store_depth
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("rasterize")
class RaycastRasterizer(Plugin):
    """Depth and object ids by raycasting every deformed mesh at once (misses take the fallback)."""

    name = "raycast"
    requires = ("meshes_deformed",)
    provides = ("depth", "object_ids")
    uses = ("depth_pred",)  # the detail between vertices and the fallback of the misses
    lazy_imports = ("open3d", "depthkit.geometry", "depthkit.meshing")
    params = (Param("fallback", str, "vertices", "pixels no ray hits: vertices (own deformed vertex, then "
                    "corrected prediction), prediction or zero", choices=FALLBACKS),
              Param("detail", str, "prediction", "depth of a hit: prediction (the prediction x the hit triangle's "
                    "interpolated deformed/input depth ratio: keeps the prediction's detail between vertices) "
                    "or mesh (the ray's z on the deformed mesh)", choices=("prediction", "mesh")))

    def run(self, frame: Frame) -> None:
        import numpy as np

        from depthkit.meshing import pack_meshes

        kept = kept_vertices(frame)
        detail = self["detail"] == "prediction" and frame.depth_pred is not None and bool(frame.meshes)
        packed = pack_meshes(frame.meshes_deformed)
        hits = cast_meshes(frame.meshes_deformed, frame.intrinsics, kept, frame.meshes if detail else None, packed)
        depth = hits.depth
        if detail and frame.depth_pred is not None and hits.ratio is not None:
            use = hits.hit & (hits.ratio > 0) & (frame.depth_pred > 0)
            depth[use] = (frame.depth_pred[use] * hits.ratio[use]).astype(np.float32)
        store_depth(frame, depth, hits.ids, hits.hit, self["fallback"], flagged=hits.flagged, packed=packed)
