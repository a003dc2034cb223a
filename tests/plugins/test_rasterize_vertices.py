"""rasterize.vertices: the paper's regeneration, each deformed vertex's depth at its own pixel."""
from __future__ import annotations

import numpy as np
from smd_scene import W, run, scene


def test_vertex_depths_land_on_their_own_pixels():
    frame, depth, labels = scene(scale=1.08)
    run(frame, ("project", "pinhole", {}), ("triangulate", "grid", {"step": 1}),
        ("deform", "smd", {"sampleless": "keep"}), ("rasterize", "vertices", {"fallback": "zero"}))
    for oid, mesh in frame.meshes_deformed.items():
        pix = frame.aux["deformed_mesh_pixels"][oid]
        assert np.allclose(frame.depth.ravel()[pix], np.asarray(mesh.vertices)[:, 2], atol=1e-6)
        assert np.all(frame.object_ids.ravel()[pix] == oid)
    v, u = np.nonzero(frame.sparse > 0)
    assert np.abs(frame.depth[v, u] - depth[v, u]).max() < 1e-5  # anchors are hard constraints
    assert frame.log["rasterize"]["covered"] == sum(len(p) for p in frame.aux["deformed_mesh_pixels"].values())


def test_missing_pixel_map_is_recovered_by_projection():
    frame, _, _ = scene()
    run(frame, ("project", "pinhole", {}), ("triangulate", "grid", {"step": 1}), ("deform", "none", {}))
    frame.aux.pop("deformed_mesh_pixels")
    frame.aux.pop("mesh_pixels")
    run(frame, ("rasterize", "vertices", {}))
    assert np.allclose(frame.depth, frame.depth_pred, atol=1e-5)
    assert frame.depth.shape[1] == W
