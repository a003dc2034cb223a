"""`triangulate.delaunay`: scipy Delaunay on each object's pixel coordinates (the paper's way).

Reads `clouds` (+ `frame.aux["cloud_pixels"]`); writes `meshes` with vertex colours and
`frame.aux["mesh_pixels"]` like `triangulate.grid`. Triangles spanning holes or
concavities of the mask (an edge longer than `max_edge` pixels, or the centroid outside
the mask) and triangles whose depth jumps by more than `max_jump` are dropped.
"""
from __future__ import annotations

from depthkit.frame import Frame
from depthkit.meshing import store_meshes, triangulate_clouds
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("triangulate")
class DelaunayTriangulator(Plugin):
    """Delaunay triangles on each object's pixels, minus those spanning holes, concavities or depth jumps."""

    name = "delaunay"
    requires = ("clouds",)
    provides = ("meshes",)
    lazy_imports = ("depthkit.meshing",)
    params = (
        Param("max_edge", float, 1.5, "longest 2-D triangle edge kept, pixels", minimum=1.0),
        Param("max_jump", float, 0.0, "drop triangles whose corner depths differ by more than this fraction "
              "(max/min - 1); 0 keeps all", minimum=0.0),
    )

    def run(self, frame: Frame) -> None:
        meshes, pixels = triangulate_clouds(frame.clouds, frame.aux.get("cloud_pixels"), frame.intrinsics,
                                            method="delaunay", max_edge=self["max_edge"], max_jump=self["max_jump"])
        store_meshes(frame, meshes, pixels, "delaunay")
