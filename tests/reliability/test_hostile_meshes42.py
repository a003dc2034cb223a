"""Hostile geometry on the mesh path and hostile checkpoints for the learned predictors (round 42), real Open3D and
torch: each case was a defect before (the docstring of each test says how); a refusal is one line naming the file
and what was wrong, with no --out left and the inputs unchanged.

- `triangulate.delaunay` after `project.pinhole background: none` on a label map of zeros only (no object, so no
  point): "internal error (ValueError: zip() argument 2 is longer than argument 1)"; it makes no mesh, and the
  run ends on the rasterizer's fallback as `triangulate.grid` does;
"""
from __future__ import annotations

import numpy as np
import pytest
from api_frame import RGB, SP, K

import depthkit
from depthkit.meshing import delaunay_triangles


# -- (1) Delaunay of no object at all ----------------------------------------------------------------------------
@pytest.mark.parametrize("triangulate", ["delaunay", "grid"])
@pytest.mark.parametrize("rasterize", ["raycast", "vertices"])
def test_delaunay_of_a_frame_without_any_object_pixel_makes_no_mesh(triangulate, rasterize):
    """Was an internal error (zip of no object id with one empty run of pixels) for delaunay; grid made no mesh."""
    pipe = [{"stage": "segment", "plugin": "labels"}, {"stage": "predict", "plugin": "linear"},
            {"stage": "project", "plugin": "pinhole", "params": {"background": "none"}},
            {"stage": "triangulate", "plugin": triangulate}, {"stage": "deform", "plugin": "smd"},
            {"stage": "rasterize", "plugin": rasterize}]
    result = depthkit.complete(RGB, SP, K, pipe, labels=np.zeros(SP.shape, np.int32))
    assert result.meshes == {} and np.isfinite(result.depth).all() and (result.depth > 0).all()
    assert np.allclose(result.depth, result.frame.depth_pred)  # nothing deformed: the prediction
    assert delaunay_triangles(np.full((3, 4), -1), np.ones((3, 4))) == {}
