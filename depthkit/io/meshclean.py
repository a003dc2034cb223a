"""Light export meshes: pymeshlab clean-up, quadric edge-collapse decimation and a Hausdorff report.

`simplify_mesh(mesh, target_faces=None, ratio=None, min_component_faces=0)` takes an Open3D
`TriangleMesh` (metres, optional vertex colours) and returns (simplified TriangleMesh,
`SimplifyReport`): small isolated pieces (fewer than `min_component_faces` triangles) are
removed, then quadric edge collapse brings the mesh to `target_faces` triangles or to
`ratio` × its faces (boundary and normals preserved, so per-object meshes keep their
outlines and do not flip), and pymeshlab's Hausdorff filter measures the distance between
the result and the input in both directions (metres).

`simplify_meshes(meshes, ...)` does it for a {object id: mesh} dict (what
`frame.meshes_deformed` holds) before `depthkit.io.outputs.write_outputs`.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from depthkit.errors import UsageError


@dataclass
class SimplifyReport:
    """Faces and vertices before/after, and Hausdorff distances (metres) between the meshes."""

    faces_before: int
    faces_after: int
    vertices_before: int
    vertices_after: int
    pieces_removed_faces: int
    hausdorff_max: float  # symmetric: max of both directions
    hausdorff_mean: float  # mean distance of the simplified mesh's samples to the input
    hausdorff_rms: float

    def to_dict(self) -> dict:
        return asdict(self)


def _to_meshset(mesh):
    import pymeshlab

    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.triangles, dtype=np.int32)
    kwargs = {"vertex_matrix": v, "face_matrix": f}
    if mesh.has_vertex_colors():
        rgb = np.clip(np.asarray(mesh.vertex_colors, dtype=np.float64), 0, 1)
        kwargs["v_color_matrix"] = np.concatenate([rgb, np.ones((len(rgb), 1))], axis=1)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(**kwargs))
    return ms


def _to_open3d(m, colours: bool):
    from depthkit.meshing import to_open3d_mesh

    cols = None
    if colours and m.has_vertex_color():
        cols = np.asarray(m.vertex_color_matrix())[:, :3]
    return to_open3d_mesh(np.asarray(m.vertex_matrix()), np.asarray(m.face_matrix()), cols)


def _hausdorff(ms, sampled: int, target: int, n: int) -> dict:
    return ms.get_hausdorff_distance(sampledmesh=sampled, targetmesh=target, samplevert=True, sampleface=True,
                                     samplenum=int(n))


def simplify_mesh(mesh, target_faces: int | None = None, ratio: float | None = None,
                  min_component_faces: int = 0):
    """Clean and decimate one mesh; returns (Open3D TriangleMesh, SimplifyReport).

    Give `target_faces` (≥ 1) or `ratio` (0 < ratio ≤ 1), or neither to only remove small
    pieces. An empty mesh is returned unchanged with a zero report.
    """
    if target_faces is not None and ratio is not None:
        raise UsageError("meshclean: give target_faces or ratio, not both")
    if target_faces is not None and target_faces < 1:
        raise UsageError(f"meshclean: target_faces must be ≥ 1, got {target_faces}")
    if ratio is not None and not 0 < ratio <= 1:
        raise UsageError(f"meshclean: ratio must be in (0, 1], got {ratio}")
    n_faces, n_verts = len(mesh.triangles), len(mesh.vertices)
    if n_faces == 0:
        from depthkit.meshing import copy_mesh

        return copy_mesh(mesh), SimplifyReport(0, 0, n_verts, n_verts, 0, 0.0, 0.0, 0.0)
    ms = _to_meshset(mesh)
    ms.add_mesh(ms.current_mesh())  # mesh 1: the working copy; mesh 0 stays the input
    if min_component_faces > 0:
        ms.meshing_remove_connected_component_by_face_number(mincomponentsize=int(min_component_faces),
                                                             removeunref=True)
    after_clean = ms.current_mesh().face_number()
    goal = None
    if target_faces is not None:
        goal = int(target_faces)
    elif ratio is not None:
        goal = max(1, int(round(after_clean * ratio)))
    if goal is not None and goal < after_clean and after_clean > 0:
        ms.meshing_decimation_quadric_edge_collapse(targetfacenum=goal, preserveboundary=True, boundaryweight=1.0,
                                                    preservenormal=True, optimalplacement=True, autoclean=True)
    out = ms.current_mesh()
    if out.face_number() == 0:
        hmax = hmean = hrms = float("nan")
    else:
        n = max(1000, n_faces)
        fwd = _hausdorff(ms, 1, 0, n)
        back = _hausdorff(ms, 0, 1, n)
        hmax, hmean, hrms = max(fwd["max"], back["max"]), fwd["mean"], fwd["RMS"]
    result = _to_open3d(out, mesh.has_vertex_colors())
    report = SimplifyReport(n_faces, int(out.face_number()), n_verts, int(out.vertex_number()),
                            n_faces - after_clean, float(hmax), float(hmean), float(hrms))
    return result, report


def simplify_meshes(meshes: dict, target_faces: int | None = None, ratio: float | None = None,
                    min_component_faces: int = 0) -> tuple[dict, dict]:
    """`simplify_mesh` for every mesh of {object id: mesh}; returns (meshes, {object id: report dict})."""
    out, reports = {}, {}
    for oid, mesh in meshes.items():
        out[oid], rep = simplify_mesh(mesh, target_faces, ratio, min_component_faces)
        reports[oid] = rep.to_dict()
    return out, reports
