"""depthkit.io.meshclean: pymeshlab small-piece removal, quadric decimation, Hausdorff report."""
from __future__ import annotations

import numpy as np
import pytest

from depthkit.camera import Intrinsics, backproject
from depthkit.errors import UsageError
from depthkit.io.meshclean import simplify_mesh, simplify_meshes
from depthkit.meshing import grid_triangles, to_open3d_mesh

K = Intrinsics(60.0, 60.0, 24.5, 19.5, 50, 40)


def wavy_mesh(with_speck: bool = False):
    v, u = np.mgrid[0:K.height, 0:K.width]
    depth = 2.0 + 0.2 * np.sin(u / 8.0) * np.cos(v / 6.0)
    objects = np.zeros(depth.shape, int)
    if with_speck:
        objects[:, 44] = -1  # cut off a 5-pixel-wide strip ...
        objects[:, 46:] = -1
        objects[10:12, 46:48] = 0  # ... and leave a tiny separate piece
        objects[:, 45] = -1
    arr = grid_triangles(objects, depth)[0]
    pts = backproject(depth, K).reshape(-1, 3)[arr.pixels]
    colors = np.stack([u.ravel() / K.width, v.ravel() / K.height, np.full(u.size, 0.5)], 1)[arr.pixels]
    return to_open3d_mesh(pts, arr.triangles, colors)


def test_ratio_decimation_reports_faces_and_a_small_hausdorff_distance():
    mesh = wavy_mesh()
    out, rep = simplify_mesh(mesh, ratio=0.25)
    assert rep.faces_before == len(mesh.triangles) == 2 * 39 * 49
    assert rep.faces_after == len(out.triangles)
    assert abs(rep.faces_after - 0.25 * rep.faces_before) <= 0.02 * rep.faces_before
    assert 0 < rep.hausdorff_max < 0.02  # metres, on a ~2 m wavy surface
    assert rep.hausdorff_mean <= rep.hausdorff_max
    assert out.has_vertex_colors()
    cols = np.asarray(out.vertex_colors)
    assert cols.min() >= 0 and cols.max() <= 1 and np.ptp(cols[:, 0]) > 0.5


def test_target_faces_and_small_piece_removal():
    mesh = wavy_mesh(with_speck=True)
    out, rep = simplify_mesh(mesh, target_faces=500, min_component_faces=10)
    assert rep.pieces_removed_faces == 2  # the 2x2 speck's two triangles
    assert rep.faces_after <= 500 and rep.faces_after >= 450
    cleaned, rep2 = simplify_mesh(mesh, min_component_faces=10)
    assert rep2.faces_after == rep2.faces_before - 2 and rep2.vertices_after == rep2.vertices_before - 4


def test_bad_arguments_and_empty_meshes():
    import open3d as o3d

    with pytest.raises(UsageError, match="not both"):
        simplify_mesh(wavy_mesh(), target_faces=10, ratio=0.5)
    with pytest.raises(UsageError, match="ratio"):
        simplify_mesh(wavy_mesh(), ratio=1.5)
    out, rep = simplify_mesh(o3d.geometry.TriangleMesh(), ratio=0.5)
    assert rep.faces_after == 0 and len(out.vertices) == 0
    meshes, reports = simplify_meshes({3: wavy_mesh()}, ratio=0.5)
    assert set(meshes) == set(reports) == {3} and reports[3]["faces_after"] < reports[3]["faces_before"]
