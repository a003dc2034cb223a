"""deform.gmd: one whole-frame mesh, ARAP onto every sample, cut into per-object pieces without gaps."""
from __future__ import annotations

import numpy as np
from smd_scene import H, W, run, scene

GMD = (("deform", "gmd", {}), ("rasterize", "raycast", {}))


def test_pieces_hold_every_triangle_and_cover_the_frame():
    frame, depth, labels = scene(scale=1.08)
    run(frame, *GMD)
    assert set(frame.meshes_deformed) == {0, 1, 2}
    assert sum(len(m.triangles) for m in frame.meshes_deformed.values()) == 2 * (H - 1) * (W - 1)
    assert frame.meshes and frame.aux["mesh_pixels"].keys() == frame.meshes.keys()  # written when absent
    inner = np.s_[1:-1, 1:-1]
    assert frame.log["rasterize"]["covered"] >= (H - 2) * (W - 2)
    assert np.abs(frame.depth - depth)[inner].mean() < 0.5 * np.abs(frame.depth_pred - depth)[inner].mean()
    for mesh in frame.meshes_deformed.values():
        assert mesh.has_vertex_colors()


def test_depth_does_not_depend_on_the_labels():
    a, _, _ = scene(scale=1.08)
    run(a, *GMD)
    b, _, labels = scene(scale=1.08)
    b.set_labels(np.zeros_like(labels))
    run(b, *GMD)
    assert list(b.meshes_deformed) == [0]
    assert np.allclose(a.depth, b.depth, atol=1e-6)


def test_existing_meshes_are_left_alone():
    frame, _, _ = scene()
    run(frame, ("project", "pinhole", {}), ("triangulate", "grid", {}))
    before = {k: len(m.vertices) for k, m in frame.meshes.items()}
    run(frame, ("deform", "gmd", {"iterations": 2}))
    assert {k: len(m.vertices) for k, m in frame.meshes.items()} == before
