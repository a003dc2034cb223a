"""`deform.smd`: semantic mesh deformation — ARAP of each object's mesh onto its own samples.

Reads `meshes` (+ `frame.aux["mesh_pixels"]`, else vertices are projected to find their
pixels), `sparse`, `depth_pred` and `frame.aux["object_map"]` (from `project.pinhole`:
which object owns each sample); writes `meshes_deformed` (same vertex order and triangles
as `meshes`), `frame.aux["deformed_mesh_pixels"]` (= the input's vertex pixels) and, when
a correction field was computed, `frame.aux["correction_ratio"]` (H×W, the interpolated
sample/prediction ratio of every sample, `depthkit.deformation.sample_ratio_field`, or the
GMD ratio) and `frame.aux["kept_vertices"]` ({object id: (V,) bool}, vertices ARAP did not
move; only with `sampleless` field/gmd).

What each output carries:
- `meshes_deformed`: the ARAP result. Each connected component of a mesh is deformed
  (Open3D ARAP, cotangent weights) only if it holds an anchor; every other component, and
  every mesh of an object without a sample, is an identical copy of the input (Open3D would
  collapse them silently; the paper leaves them unchanged).
- the depth map (`rasterize.*`): the deformed meshes, and for the parts marked in
  `kept_vertices` (`sampleless: field`, the default) the prediction-relative correction of
  the surrounding samples: their depth × `correction_ratio`. `sampleless: keep` is the
  paper's behaviour (their depth stays the prediction).

Before ARAP each mesh is moved towards its anchors (`align`; ARAP keeps local shape and
metric size, so it cannot fix scale by itself). `auto` (default) chooses per object between
two starts: `field`, the ratio field of every sample in the frame, when the other objects'
samples predict this object's samples at least as well as its own samples predict each
other (leave one out; `depthkit.deformation.context_agrees`): the object moves with its
surroundings; else `own_field`, the same interpolation of the object's own samples only:
the object is misplaced on its own. ARAP then meets every anchor exactly. The paper:
`align: none, sampleless: keep` (and `triangulate.grid` `step: 1`).

A sample with no vertex at its pixel (a coarse `triangulate.grid` lattice, a mask border)
anchors the nearest vertex of its own object within `snap_radius` pixels, at its own
sample/prediction ratio (`depthkit.deformation.snap_samples`).
`on_rays` (default) puts each deformed vertex back on its own pixel's ray.
`coarse` (default 0.25): a lattice component of more than 64 vertices is deformed on a
sub-lattice spaced up to that fraction of the mean sample spacing √(H·W/N) (at 304×228 with
200 samples: every 4th pixel of a step-2 grid, 4× fewer unknowns) and the displacement is
carried to every vertex bilinearly, anchors met exactly (`depthkit.deformation.arap_by_component`);
the correction field is smooth on the scale of the sample spacing, and on the 34 NYU frames the
EDNet + SMD MAE moved by +0.001 % (0.114179 → 0.114180 m) at a third of the ARAP time.
`coarse: 0` solves every vertex (the paper). All meshes are deformed as one packed set of arrays
(`depthkit.meshing.PackedMeshes`); components whose anchors are met already skip Open3D.
`frame.log["deform"]`: counts of meshes, components, anchors, failures, collapsed
vertices (reverted), objects per chosen start, and the seconds spent inside Open3D's ARAP.
"""
from __future__ import annotations

import time

import numpy as np

from depthkit.deformation import (
    ALIGN_MODES,
    ARAP_PARAMS,
    DeformStats,
    RatioField,
    arap_options,
    check_arap_params,
    context_agrees,
    deform_packed,
    gmd_ratio,
    sample_ratio_field,
    snap_samples,
)
from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.geometry import mesh_pixels
from depthkit.meshing import copy_mesh, pack_meshes
from depthkit.plugin import Param, Plugin
from depthkit.registry import register


@register("deform")
class SemanticMeshDeformation(Plugin):
    """Semantic mesh deformation: ARAP of each object's mesh onto its own samples (components guarded)."""

    name = "smd"
    requires = ("meshes",)
    provides = ("meshes_deformed",)
    uses = ("depth_pred",)  # the whole-frame field that aligns each object before its ARAP
    lazy_imports = ("open3d", "depthkit.deformation", "depthkit.meshing")
    params = tuple(p for p in ARAP_PARAMS if p.name != "align") + (
        Param("align", str, "auto", "start of each object's ARAP: auto (field or own_field, whichever predicts "
              "the object's samples better), field (ratio field of every sample), own_field (of the object's own "
              "samples), scale, scale_offset or none (the paper)", choices=ALIGN_MODES),
        Param("sampleless", str, "field", "depth of what no anchor reaches (meshes stay identical either way): "
              "field (x the interpolated sample ratios), gmd (x the ratio of a whole-frame ARAP) or keep (the "
              "prediction, the paper)", choices=("keep", "field", "gmd")),
        Param("min_anchors", int, 1, "meshes with fewer anchors than this are not deformed (treated as "
              "sample-less)", minimum=1),
        Param("snap_radius", float, 2.0, "a sample with no vertex at its pixel anchors the nearest vertex of its "
              "own object within this many pixels, at its own depth ratio; 0 = only samples on a vertex",
              minimum=0.0, maximum=1000.0),
        Param("coarse", float, 0.25, "coarse-to-fine ARAP: a component of more than 64 vertices is deformed on a "
              "sub-lattice spaced up to this fraction of the mean sample spacing sqrt(H*W/N) and its displacement "
              "carried to every vertex (bilinear; anchors met exactly); 0 = every vertex (the paper)", minimum=0.0),
        Param("robust", bool, True, "anchor only on trusted samples (frame.sample_weight ≥ 0.5, estimated by "
              "depthkit.robust when no earlier stage did): ARAP never pulls a mesh onto a sample the others "
              "contradict"),
    )

    @classmethod
    def check_params(cls, params) -> None:
        check_arap_params(params, cls.qualified_name())

    def run(self, frame: Frame) -> None:
        opts = arap_options(self)
        align, sampleless = self["align"], self["sampleless"]
        if self["robust"]:
            from depthkit.robust import ensure_reliability

            ensure_reliability(frame)
        samples = frame.trusted_sparse if self["robust"] else frame.sparse
        needs_field = sampleless != "keep" or align in ("field", "auto")
        if (needs_field or align == "own_field") and frame.depth_pred is None:
            raise DataError(f"deform.smd: align={align}, sampleless={sampleless} needs depth_pred "
                            "(add a predict stage)")
        t0 = time.perf_counter()
        ratio = None
        if needs_field:
            assert frame.depth_pred is not None  # checked above
            if sampleless == "gmd":
                ratio = gmd_ratio(frame.depth_pred, samples, frame.intrinsics, **opts).ravel()
            else:
                ratio = sample_ratio_field(frame.depth_pred, samples, lazy=True)  # computed where read
        owner = frame.aux.get("object_map")
        modes = self._starts(frame, owner, samples) if align == "auto" else {}
        t_field = time.perf_counter() - t0
        pixels = {oid: mesh_pixels(frame, oid, m) for oid, m in frame.meshes.items()}
        if self["snap_radius"] > 0 and owner is not None and frame.depth_pred is not None:
            sparse = snap_samples(samples, frame.depth_pred, owner, pixels, self["snap_radius"])
        else:
            sparse = samples.ravel()
        stats = DeformStats()
        packed = pack_meshes(frame.meshes)
        n_samples = int(np.count_nonzero(samples > 0))
        coarse = self["coarse"] * float(np.sqrt(samples.size / n_samples)) if n_samples else 0.0
        new, moved = deform_packed(packed, packed.gather(pixels, -1, np.int64), sparse,
                                   [modes.get(oid, align) for oid in packed.ids.tolist()], stats=stats,
                                   min_anchors=self["min_anchors"], align_ratio=ratio, width=frame.shape[1],
                                   coarse_pixels=coarse, **{k: v for k, v in opts.items() if k != "align"})
        out, kept, untouched = {}, {}, 0
        for m, oid in enumerate(packed.ids.tolist()):
            a, b = int(packed.vstart[m]), int(packed.vstart[m + 1])
            result = copy_mesh(frame.meshes[oid])
            if moved[a:b].any():
                import open3d as o3d

                result.vertices = o3d.utility.Vector3dVector(new[a:b])
            else:
                untouched += 1
            if not moved[a:b].all():
                kept[oid] = ~moved[a:b]
            out[oid] = result
        frame.meshes_deformed = out
        frame.aux["deformed_mesh_pixels"] = pixels
        if ratio is not None:
            frame.aux["correction_ratio"] = (ratio.astype(np.float32) if isinstance(ratio, RatioField)
                                             else ratio.reshape(frame.shape).astype(np.float32))
        else:
            frame.aux.pop("correction_ratio", None)
        if sampleless != "keep":
            frame.aux["kept_vertices"] = kept
        else:
            frame.aux.pop("kept_vertices", None)
        stats.warn_failed(f"{frame.name}: {self.qualified_name()}")
        log = stats.to_dict()
        log["meshes_unchanged"] = untouched
        log["field_seconds"] = round(t_field, 4)
        if modes:
            log["starts"] = {m: sum(1 for v in modes.values() if v == m) for m in ("field", "own_field")}
        frame.log["deform"] = log

    @staticmethod
    def _starts(frame: Frame, owner, samples: np.ndarray) -> dict[int, str]:
        """{object id: "field" or "own_field"} for `align: auto` (objects absent: "field")."""
        if owner is None:
            return {}
        assert frame.depth_pred is not None  # align auto: depth_pred checked in run
        flat_sparse, flat_pred = samples.ravel(), frame.depth_pred.ravel()
        sp = np.flatnonzero((flat_sparse > 0) & (flat_pred > 0) & (owner.ravel() >= 0))
        if sp.size == 0:
            return {}
        w = frame.shape[1]
        agree = context_agrees(np.stack([sp % w, sp // w], axis=1), flat_sparse[sp] / flat_pred[sp],
                               owner.ravel()[sp])
        return {oid: "field" if a else "own_field" for oid, a in agree.items()}
