"""deform.none: identical copies of the meshes (the no-deformation baseline)."""
from __future__ import annotations

import numpy as np
from smd_scene import run, scene


def test_copies_are_identical_and_independent():
    frame, _, _ = scene()
    run(frame, ("project", "pinhole", {}), ("triangulate", "grid", {"step": 1}), ("deform", "none", {}))
    assert frame.meshes_deformed.keys() == frame.meshes.keys()
    for oid, mesh in frame.meshes.items():
        copy = frame.meshes_deformed[oid]
        assert copy is not mesh
        assert np.array_equal(np.asarray(copy.vertices), np.asarray(mesh.vertices))
        assert np.array_equal(np.asarray(copy.triangles), np.asarray(mesh.triangles))
    assert frame.aux["deformed_mesh_pixels"].keys() == frame.meshes.keys()
