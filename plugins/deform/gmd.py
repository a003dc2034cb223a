"""`deform.gmd`: global mesh deformation — one lattice mesh for the whole frame, ARAP onto every sample.

Reads `depth_pred`, `sparse`, `rgb` (colours) and `labels` (optional, only to cut the
result into objects). Builds one grid mesh over every pixel with depth_pred > 0 (no
seams, triangles across object boundaries included), deforms its anchored components
with Open3D ARAP (anchor-less components kept), then cuts the deformed mesh into
per-object pieces that together hold every triangle (see `depthkit.meshing.cut_by_labels`).

Writes `meshes_deformed` {object id: piece}, `frame.aux["deformed_mesh_pixels"]`; when no
earlier stage wrote `meshes`, also `meshes` (the undeformed pieces) and
`frame.aux["mesh_pixels"]`. `frame.log["deform"]` as for `deform.smd`.
"""
from __future__ import annotations

import numpy as np

from depthkit.deformation import ARAP_PARAMS, DeformStats, arap_options, check_arap_params, gmd_vertices
from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.meshing import cut_by_labels, to_open3d_mesh
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("deform")
class GlobalMeshDeformation(Plugin):
    """Global mesh deformation: one whole-frame lattice mesh, ARAP onto all samples, cut into objects."""

    name = "gmd"
    requires = ("depth_pred",)
    provides = ("meshes", "meshes_deformed")
    uses = ("labels",)  # the whole-frame mesh is cut into the segments' objects
    lazy_imports = ("open3d", "depthkit.deformation", "depthkit.meshing")
    params = ARAP_PARAMS + (
        Param("robust", bool, True, "anchor only on trusted samples (frame.sample_weight ≥ 0.5, estimated by "
              "depthkit.robust when no earlier stage did)"),
    )

    @classmethod
    def check_params(cls, params) -> None:
        check_arap_params(params, cls.qualified_name())

    def run(self, frame: Frame) -> None:
        if frame.depth_pred is None:
            raise DataError("deform.gmd: the frame has no depth_pred (add a predict stage first)")
        if self["robust"]:
            from depthkit.robust import ensure_reliability

            ensure_reliability(frame, barriers=False)  # the depth must not depend on the labels
        samples = frame.trusted_sparse if self["robust"] else frame.sparse
        stats = DeformStats()
        arrays, before, after = gmd_vertices(frame.depth_pred, samples, frame.intrinsics, stats=stats,
                                             **arap_options(self))
        # vertex positions by pixel, so every piece reads the same deformed position for a shared pixel
        n = frame.depth_pred.size
        pos_before = np.zeros((n, 3))
        pos_after = np.zeros((n, 3))
        pos_before[arrays.pixels] = before
        pos_after[arrays.pixels] = after
        colors = frame.rgb.reshape(-1, 3).astype(np.float64) / 255.0
        pieces = cut_by_labels(arrays, frame.labels)
        deformed, original, pixels = {}, {}, {}
        for oid, piece in pieces.items():
            deformed[oid] = to_open3d_mesh(pos_after[piece.pixels], piece.triangles, colors[piece.pixels])
            original[oid] = to_open3d_mesh(pos_before[piece.pixels], piece.triangles, colors[piece.pixels])
            pixels[oid] = piece.pixels
        frame.meshes_deformed = deformed
        frame.aux["deformed_mesh_pixels"] = pixels
        if not frame.meshes:
            frame.meshes = original
            frame.aux["mesh_pixels"] = dict(pixels)
        else:  # a project/triangulate pair before it ran for nothing, its settings unused: said once per frame
            import logging

            logging.getLogger("depthkit").warning(
                "%s: deform.gmd deforms a whole-frame mesh of its own, built from depth_pred: the %d mesh(es) an "
                "earlier stage made (triangulate) were not deformed and its settings change nothing GMD does (those "
                "meshes are written as objects_original only); leave project and triangulate out before deform.gmd",
                frame.name, len(frame.meshes))
        stats.warn_failed(f"{frame.name}: {self.qualified_name()}")
        log = stats.to_dict()
        log["pieces"] = len(pieces)
        frame.log["deform"] = log
