"""`triangulate.grid`: image-lattice triangles inside each object's mask.

Reads `clouds` (and `frame.aux["cloud_pixels"]` from `project.pinhole`, else projects
the points); writes `meshes` {object id: TriangleMesh with vertex colours} and
`frame.aux["mesh_pixels"]` {object id: (V,) int64 flat pixel index of each vertex}.
Each 2×2 pixel block inside one mask gives two triangles, a block with three mask
pixels one; only referenced pixels become vertices (isolated pixels and one-pixel
objects get none). Far cheaper than Delaunay and the same topology for full masks.

`step` (default 2) keeps a vertex every `step` pixels in u and v: about step² fewer vertices
and ARAP unknowns. `deform.smd` snaps samples to the nearest vertex of their object and
`rasterize.raycast` still gives every pixel a depth (the prediction × the interpolated
correction), so on `benchmarks/smd.py` step 2 was as accurate as step 1 at a third of the
time; `step: 1` is the paper's per-pixel mesh.
"""
from __future__ import annotations

from depthkit.frame import Frame
from depthkit.meshing import store_meshes, triangulate_clouds
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("triangulate")
class GridTriangulator(Plugin):
    """Image-lattice triangles inside each object's mask (two per 2x2 block); cheap, clean meshes."""

    name = "grid"
    requires = ("clouds",)
    provides = ("meshes",)
    lazy_imports = ("depthkit.meshing",)
    params = (
        Param("max_jump", float, 0.0, "drop triangles whose corner depths differ by more than this fraction "
              "(max/min - 1); 0 keeps all", minimum=0.0),
        Param("step", int, 2, "lattice spacing in pixels: a vertex every `step` pixels in u and v (about "
              "step^2 fewer vertices; rasterize.raycast still gives every pixel a depth)", minimum=1, maximum=64),
    )

    def run(self, frame: Frame) -> None:
        meshes, pixels = triangulate_clouds(frame.clouds, frame.aux.get("cloud_pixels"), frame.intrinsics,
                                            method="grid", max_jump=self["max_jump"], step=self["step"])
        store_meshes(frame, meshes, pixels, "grid")
