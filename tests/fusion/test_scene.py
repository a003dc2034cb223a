"""SceneFusion on the synthetic orbit: the fused surface lies on the known room, objects keep their ids."""
from __future__ import annotations

import numpy as np
import pytest

from depthkit.errors import DataError
from depthkit.fusion.compare import surface_distances
from depthkit.fusion.scene import FusionSettings, SceneFusion
from depthkit.samplegen import room_meshes


def _room():
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh()
    for m in room_meshes().values():
        mesh += m
    return mesh


def _fuse(frames, names, voxel=0.02, relabel=None):
    fusion = SceneFusion(FusionSettings(voxel=voxel, depth_max=6.0))
    reports = []
    for i, f in enumerate(frames):
        labels = f["labels"] if relabel is None else relabel[i][f["labels"]]
        lnames = names if relabel is None else {int(relabel[i][k]): v for k, v in names.items()}
        reports.append(fusion.add(f["depth"], f["rgb"], f["intrinsics"], f["pose"], labels, lnames, f"f{i}"))
    return fusion, reports


def test_orbit_with_exact_poses_fuses_to_the_room_within_a_voxel(orbit, orbit_names):
    voxel = 0.02
    fusion, _ = _fuse(orbit, orbit_names, voxel)
    mesh = fusion.scene_mesh()
    assert len(mesh.triangles) > 10_000 and mesh.has_vertex_colors()
    d = surface_distances(np.asarray(mesh.vertices), _room())
    assert np.median(d) < voxel / 2
    assert np.mean(d <= voxel) > 0.97 and d.max() < 2 * voxel  # grazing views of the side wall reach ~1.8 voxels
    # each object's mesh lies on that object
    objects = fusion.object_meshes(mesh)
    truth = room_meshes()
    by_name = {}
    for name, part in objects.values():
        by_name.setdefault(name, []).append(part)
    assert sorted(by_name) == ["box", "cylinder", "floor", "sphere", "wall"]
    (sphere,) = by_name["sphere"]
    ds = surface_distances(np.asarray(sphere.vertices), truth[6])
    assert np.median(ds) < voxel / 2 and np.mean(ds <= voxel) > 0.95


def test_fusion_is_deterministic(orbit):
    def run():
        fusion = SceneFusion(FusionSettings(voxel=0.04, depth_max=6.0, objects=False))
        for i, f in enumerate(orbit[:3]):
            fusion.add(f["depth"], f["rgb"], f["intrinsics"], f["pose"], name=str(i))
        m = fusion.scene_mesh()
        return (np.asarray(m.vertices).tobytes() + np.asarray(m.triangles).tobytes()
                + np.asarray(m.vertex_colors).tobytes())

    assert run() == run()


def test_object_seen_in_two_frames_keeps_one_id(orbit, orbit_names):
    # frame-local ids differ between the two frames (a segmenter numbers each frame afresh)
    rng = np.random.default_rng(0)
    relabel = [np.arange(8), np.concatenate([[0], rng.permutation(np.arange(1, 8)) + 10])]
    fusion, (r0, r1) = _fuse(orbit[:2], orbit_names, relabel=relabel)
    for obj in range(1, 8):
        if obj in r0.objects:  # seen in frame 0
            assert r1.objects[int(relabel[1][obj])] == r0.objects[obj]
    assert len(set(r0.objects.values())) == len(r0.objects)  # distinct objects stay distinct
    assert fusion.tracker.name(r0.objects[6]) == "sphere"


def test_voxel_budget_exceeded_is_one_line_naming_the_frame(orbit):
    fusion = SceneFusion(FusionSettings(voxel=0.02, depth_max=6.0, max_blocks=50, objects=False))
    f = orbit[0]
    with pytest.raises(DataError, match=r"frame f0: the TSDF needs \d+ voxel blocks, over the budget of 50") as err:
        fusion.add(f["depth"], f["rgb"], f["intrinsics"], f["pose"], name="f0")
    assert "\n" not in str(err.value)
    assert fusion.volume.capacity <= 50


def test_non_rigid_pose_is_refused(orbit):
    fusion = SceneFusion(FusionSettings(voxel=0.05, objects=False))
    f = orbit[0]
    pose = f["pose"].copy()
    pose[:3, :3] *= 1.1
    with pytest.raises(DataError, match="frame f0: pose: not a rigid transform"):
        fusion.add(f["depth"], f["rgb"], f["intrinsics"], pose, name="f0")


def test_a_trajectory_far_from_the_origin_fuses_as_at_the_origin(orbit, orbit_names):
    """UTM-like coordinates (5,000 km): the TSDF works about the first camera, so the surface and the objects are the
    ones fused at the origin, moved (before: float32 voxel coordinates left 2 % of the surface, the label map none)."""
    offset = np.array([5e6, 3e5, 0.0])

    def run(shift):
        fusion = SceneFusion(FusionSettings(voxel=0.05, depth_max=6.0))
        for i, f in enumerate(orbit[:3]):
            pose = f["pose"].copy()
            pose[:3, 3] += shift
            fusion.add(f["depth"], f["rgb"], f["intrinsics"], pose, f["labels"], orbit_names, f"f{i}")
        mesh = fusion.scene_mesh()
        return mesh, fusion.object_meshes(mesh)

    (near, near_objects), (far, far_objects) = run(np.zeros(3)), run(offset)
    assert abs(len(far.triangles) - len(near.triangles)) < 0.01 * len(near.triangles) and len(near.triangles) > 1000
    d = surface_distances(np.asarray(far.vertices) - offset, near)  # the grid starts at another metre: resampled
    assert np.median(d) < 0.005 and np.mean(d < 0.05) > 0.99  # (a few border voxels come and go)
    names = sorted(n for n, _ in near_objects.values())
    assert sorted(n for n, _ in far_objects.values()) == names and len(names) >= 3
    for (n, m), (n2, m2) in zip(near_objects.values(), far_objects.values(), strict=True):
        assert n == n2 and abs(len(m.triangles) - len(m2.triangles)) <= 0.05 * len(m.triangles) + 10
