"""`deform.none`: copy `meshes` to `meshes_deformed` unchanged (a baseline for comparisons).

Also copies `frame.aux["mesh_pixels"]` to `frame.aux["deformed_mesh_pixels"]`.
"""
from __future__ import annotations

from depthkit.frame import Frame
from depthkit.meshing import copy_mesh
from depthkit.plugin import Plugin
from depthkit.registry import register


@register("deform")
class NoDeformation(Plugin):
    """Copy the meshes unchanged (no deformation; a baseline)."""

    name = "none"
    requires = ("meshes",)
    provides = ("meshes_deformed",)

    def run(self, frame: Frame) -> None:
        frame.meshes_deformed = {oid: copy_mesh(m) for oid, m in frame.meshes.items()}
        if "mesh_pixels" in frame.aux:
            frame.aux["deformed_mesh_pixels"] = dict(frame.aux["mesh_pixels"])
        frame.log["deform"] = {"meshes": len(frame.meshes), "meshes_unchanged": len(frame.meshes)}
