"""`deform.smd`: semantic mesh deformation — ARAP of each object's mesh onto its own samples.

Reads `meshes` (+ `frame.aux["mesh_pixels"]`, else vertices are projected to find their
pixels), `sparse`, and `depth_pred` when a correction field is asked for; writes
`meshes_deformed` (same vertex order and triangles as `meshes`) and
`frame.aux["deformed_mesh_pixels"]` (= the input's vertex pixels) and, with a correction
field, `frame.aux["correction_ratio"]` (H×W deformed/predicted depth ratio that
`rasterize.*` with `fallback: vertices` applies to pixels no vertex covers).

Each connected component of a mesh is deformed (Open3D ARAP, cotangent weights) only if
it holds an anchor; the others are kept — Open3D would collapse them silently. With
`sampleless: keep` (the paper's choice, default) a mesh without any sample is an
identical copy of the input. `sampleless: field` scales such vertices along their rays by
an inverse-distance interpolation of the sample/prediction ratios; `sampleless: gmd` by
the ratio of a whole-frame ARAP (GMD) result (one more ARAP solve, slower).
`min_anchors` (with field/gmd) sends meshes with fewer anchors than that to the field too:
one or two samples on a small object are a noisy estimate of its placement.
`align` fits each object's depth scale (and offset) to its anchors before ARAP;
`on_rays` (default) puts each deformed vertex back on its own pixel's ray.
`frame.log["deform"]`: counts of meshes, components, anchors, failures, collapsed
vertices (reverted) and the seconds spent inside Open3D's ARAP.
"""
from __future__ import annotations

import time

import numpy as np

from depthkit.deformation import (ARAP_PARAMS, DeformStats, arap_options, deform_vertices, gmd_ratio,
                                  sample_ratio_field)
from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.geometry import mesh_pixels
from depthkit.meshing import copy_mesh
from depthkit.plugin import Param, Plugin
from depthkit.registry import register

@register("deform")
class SemanticMeshDeformation(Plugin):
    """Semantic mesh deformation: ARAP of each object's mesh onto its own samples (components guarded)."""

    name = "smd"
    requires = ("meshes",)
    provides = ("meshes_deformed",)
    params = ARAP_PARAMS + (
        Param("sampleless", str, "keep", "vertices no sample reaches: keep (paper), field (interpolated "
              "sample ratios) or gmd (ratio of a whole-frame ARAP)", choices=("keep", "field", "gmd")),
        Param("min_anchors", int, 1, "with sampleless field/gmd, meshes with fewer anchors than this take the "
              "field too instead of ARAP", minimum=1),
    )

    def run(self, frame: Frame) -> None:
        opts = arap_options(self)
        ratio = None
        t0 = time.perf_counter()
        if self["sampleless"] != "keep":
            if frame.depth_pred is None:
                raise DataError(f"deform.smd: sampleless={self['sampleless']} needs depth_pred (add a predict stage)")
            if self["sampleless"] == "field":
                ratio = sample_ratio_field(frame.depth_pred, frame.sparse).ravel()
            else:
                ratio = gmd_ratio(frame.depth_pred, frame.sparse, frame.intrinsics, **opts).ravel()
        t_field = time.perf_counter() - t0
        stats = DeformStats()
        sparse = frame.sparse.ravel()
        out, pixels_out, untouched = {}, {}, 0
        for oid in sorted(frame.meshes):
            mesh = frame.meshes[oid]
            pix = mesh_pixels(frame, oid, mesh)
            new, anchored = deform_vertices(np.asarray(mesh.vertices), np.asarray(mesh.triangles), pix, sparse,
                                            fallback_ratio=ratio, stats=stats, min_anchors=self["min_anchors"],
                                            **opts)
            result = copy_mesh(mesh)
            if anchored or ratio is not None:
                import open3d as o3d

                result.vertices = o3d.utility.Vector3dVector(new)
            else:
                untouched += 1
            out[oid] = result
            pixels_out[oid] = pix
        frame.meshes_deformed = out
        frame.aux["deformed_mesh_pixels"] = pixels_out
        if ratio is not None:
            frame.aux["correction_ratio"] = ratio.reshape(frame.shape).astype(np.float32)
        else:
            frame.aux.pop("correction_ratio", None)
        log = stats.to_dict()
        log["meshes_unchanged"] = untouched
        log["field_seconds"] = round(t_field, 4)
        frame.log["deform"] = log
