"""triangulate.delaunay: the paper's Delaunay meshes, without triangles across holes or concavities."""
from __future__ import annotations

import numpy as np
from smd_scene import W, run, scene


def test_same_topology_as_grid_on_these_masks():
    frame, _, _ = scene()
    run(frame, ("project", "pinhole", {}), ("triangulate", "delaunay", {}))
    tri_d = {k: len(m.triangles) for k, m in frame.meshes.items()}
    frame2, _, _ = scene()
    run(frame2, ("project", "pinhole", {}), ("triangulate", "grid", {"step": 1}))
    tri_g = {k: len(m.triangles) for k, m in frame2.meshes.items()}
    assert tri_d == tri_g
    assert frame.log["triangulate"]["method"] == "delaunay"
    for oid, mesh in frame.meshes.items():
        assert mesh.has_vertex_colors()
        assert len(mesh.vertices) == len(frame.aux["mesh_pixels"][oid])


def test_no_triangle_spans_the_hole_or_the_concavity():
    frame, _, labels = scene()
    run(frame, ("project", "pinhole", {}), ("triangulate", "delaunay", {"max_edge": 1.5}))
    for oid, mesh in frame.meshes.items():
        pix = frame.aux["mesh_pixels"][oid]
        tri = pix[np.asarray(mesh.triangles)]
        u, v = tri % W, tri // W
        assert np.ptp(u, axis=1).max() <= 1 and np.ptp(v, axis=1).max() <= 1
        cen = np.rint(v.mean(1)).astype(int) * W + np.rint(u.mean(1)).astype(int)
        assert np.all(labels.ravel()[cen] == oid)


def test_collinear_and_tiny_objects_are_skipped():
    frame, _, labels = scene()
    lab = labels.copy()
    lab[25, 2:9] = 8  # a one-row object: collinear pixels
    lab[27, 30] = 9
    frame.set_labels(lab)
    run(frame, ("project", "pinhole", {}), ("triangulate", "delaunay", {}))
    assert 8 not in frame.meshes and 9 not in frame.meshes
    assert {0, 1, 2} <= set(frame.meshes)
