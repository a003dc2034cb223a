"""triangulate.grid: lattice meshes per object, vertex colours, pixel map, holes and tiny objects."""
from __future__ import annotations

import numpy as np
from smd_scene import W, run, scene


def test_meshes_per_object_with_colours_and_vertex_pixels():
    frame, _, labels = scene()
    run(frame, ("project", "pinhole", {}), ("triangulate", "grid", {"step": 1}))
    assert set(frame.meshes) == {0, 1, 2}
    for oid, mesh in frame.meshes.items():
        pix = frame.aux["mesh_pixels"][oid]
        cloud_pix = frame.aux["cloud_pixels"][oid]
        cloud_pts = np.asarray(frame.clouds[oid].points)
        pos = np.searchsorted(cloud_pix, pix)
        assert np.allclose(np.asarray(mesh.vertices), cloud_pts[pos])
        assert np.allclose(np.asarray(mesh.vertex_colors), frame.rgb.reshape(-1, 3)[pix] / 255.0)
        assert np.all(labels.ravel()[pix] == oid)
        assert len(mesh.triangles) > 0
    box = frame.meshes[1]
    assert len(box.vertices) == 12 * 12 and len(box.triangles) == 2 * 11 * 11


def test_ring_mask_keeps_its_hole():
    frame, _, _ = scene()
    run(frame, ("project", "pinhole", {}), ("triangulate", "grid", {"step": 1}))
    pix = frame.aux["mesh_pixels"][2]
    tri = pix[np.asarray(frame.meshes[2].triangles)]
    u, v = tri % W, tri // W
    cu, cv = u.mean(1), v.mean(1)
    assert not np.any((cu > 28) & (cu < 31) & (cv > 8) & (cv < 11))  # nothing spans the hole


def test_one_pixel_objects_and_isolated_pixels_get_no_mesh():
    frame, _, labels = scene()
    lab = labels.copy()
    lab[25, 5] = 7  # a one-pixel object
    frame.set_labels(lab)
    run(frame, ("project", "pinhole", {}), ("triangulate", "grid", {"step": 1}))
    assert 7 in frame.clouds and 7 not in frame.meshes
    assert frame.log["triangulate"]["points_without_vertex"] >= 1


def test_max_jump_splits_a_mesh_across_a_depth_step():
    frame, _, labels = scene()
    pred = frame.depth_pred.copy()
    pred[:, 20:][labels[:, 20:] == 0] += 1.0  # a 1 m step inside the background object
    frame.set_depth_pred(pred)
    run(frame, ("project", "pinhole", {}), ("triangulate", "grid", {"max_jump": 0.1, "step": 1}))
    pix = frame.aux["mesh_pixels"][0]
    tri = pix[np.asarray(frame.meshes[0].triangles)]
    u = tri % W
    assert not np.any((u.min(1) < 20) & (u.max(1) >= 20))
