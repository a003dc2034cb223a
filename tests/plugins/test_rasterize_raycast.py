"""rasterize.raycast: one scene of every mesh, z-depth at pixel centres, object ids, fallbacks."""
from __future__ import annotations

import numpy as np
import pytest
from smd_scene import run, scene

UNDEFORMED = (("project", "pinhole", {}), ("triangulate", "grid", {"step": 1}), ("deform", "none", {}))


def test_undeformed_meshes_give_back_the_prediction_and_the_labels():
    frame, _, labels = scene()
    run(frame, *UNDEFORMED, ("rasterize", "raycast", {"fallback": "zero"}))
    hit = frame.depth > 0
    assert hit.mean() > 0.8
    assert np.abs(frame.depth[hit] - frame.depth_pred[hit]).max() < 1e-4
    assert np.array_equal(frame.object_ids[hit], labels[hit])
    assert frame.log["rasterize"]["covered"] == int(hit.sum())


@pytest.mark.parametrize("fallback", ["prediction", "vertices"])
def test_fallbacks_fill_every_pixel_with_valid_prediction(fallback):
    frame, _, labels = scene()
    run(frame, *UNDEFORMED, ("rasterize", "raycast", {"fallback": fallback}))
    assert np.all(frame.depth > 0)
    assert np.allclose(frame.depth, frame.depth_pred, atol=1e-4)
    if fallback == "vertices":
        assert frame.log["rasterize"]["from_own_vertex"] > 0
        assert np.array_equal(frame.object_ids, labels)  # every pixel has its own vertex here


def test_no_meshes_at_all_fall_back_entirely():
    frame, _, labels = scene()
    frame.set_labels(np.full_like(labels, 3))
    frame.labels[::2, :] = 4
    frame.labels[:, ::2] = 5  # a checkerboard-like pattern: no 2x2 block, no triangle anywhere
    run(frame, *UNDEFORMED, ("rasterize", "raycast", {}))
    assert frame.meshes_deformed == {} or all(len(m.triangles) == 0 for m in frame.meshes_deformed.values())
    assert np.allclose(frame.depth, frame.depth_pred)
    assert not frame.object_ids.any()


def test_pixels_without_vertex_take_the_deform_stages_correction():
    frame, depth, labels = scene(scale=1.08)
    lab = labels.copy()
    lab[25, 5] = 7  # a one-pixel object: no triangle, no vertex
    frame.set_labels(lab)
    run(frame, ("project", "pinhole", {}), ("triangulate", "grid", {"step": 1}),
        ("deform", "smd", {"sampleless": "field"}), ("rasterize", "raycast", {}))
    ratio = np.asarray(frame.aux["correction_ratio"])
    assert frame.depth[25, 5] == pytest.approx(frame.depth_pred[25, 5] * ratio[25, 5], rel=1e-5)
    assert abs(frame.depth[25, 5] - depth[25, 5]) < 0.5 * abs(frame.depth_pred[25, 5] - depth[25, 5])
    assert frame.log["rasterize"]["from_corrected_prediction"] >= 1
    run(frame, ("rasterize", "raycast", {"fallback": "prediction"}))
    assert frame.depth[25, 5] == frame.depth_pred[25, 5]
