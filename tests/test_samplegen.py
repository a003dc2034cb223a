"""The committed demo room in samples/room/ is what depthkit.samplegen makes, and its geometry is exact."""
from __future__ import annotations

import json

import numpy as np
import pytest

from depthkit.camera import Intrinsics, backproject
from depthkit.io.images import read_depth, read_labels, read_rgb
from depthkit.io.points import read_points
from depthkit.samplegen import make_room_scene

FILES = ("rgb.png", "depth.png", "labels.png", "labels.json", "intrinsics.json", "sparse.csv", "sparse.png",
         "scene.json")


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    return make_room_scene(tmp_path_factory.mktemp("room"))


def test_committed_files_are_small(samples_dir):
    room = samples_dir / "room"
    sizes = {name: (room / name).stat().st_size for name in FILES}
    assert sum(sizes.values()) < 300 * 1024, sizes


def test_regenerated_scene_matches_committed(samples_dir, regenerated):
    room = samples_dir / "room"
    d_new, d_old = read_depth(regenerated / "depth.png"), read_depth(room / "depth.png")
    assert np.mean(np.abs(d_new - d_old) <= 0.001) > 0.999
    l_new, l_old = read_labels(regenerated / "labels.png"), read_labels(room / "labels.png")
    assert np.mean(l_new == l_old) > 0.999
    rgb_diff = np.abs(read_rgb(regenerated / "rgb.png").astype(int) - read_rgb(room / "rgb.png").astype(int))
    assert np.mean(rgb_diff <= 2) > 0.999
    for name in ("labels.json", "intrinsics.json"):
        assert json.loads((regenerated / name).read_text()) == json.loads((room / name).read_text())
    assert np.array_equal(read_points(regenerated / "sparse.csv"), read_points(room / "sparse.csv"))


def test_scene_contents(regenerated):
    k = Intrinsics.from_json(regenerated / "intrinsics.json")
    depth, labels = read_depth(regenerated / "depth.png"), read_labels(regenerated / "labels.png")
    names = {int(i): n for i, n in json.loads((regenerated / "labels.json").read_text()).items()}
    assert depth.shape == labels.shape == (k.height, k.width) == (240, 320)
    assert set(np.unique(labels)) == set(names)          # every object is visible, no unhit pixel
    assert np.all((depth > 0) == (labels > 0))
    assert {"floor", "wall", "box", "sphere", "cylinder"} <= set(names.values())
    pts = read_points(regenerated / "sparse.csv")
    assert pts.shape == (300, 3)
    u, v = pts[:, 0].astype(int), pts[:, 1].astype(int)
    assert np.allclose(pts[:, 2], depth[v, u], atol=1e-4)  # samples are the stored ground truth
    sparse_png = read_depth(regenerated / "sparse.png")
    assert np.count_nonzero(sparse_png) == 300 and np.allclose(sparse_png[v, u], pts[:, 2], atol=1e-4)


def test_floor_backprojects_onto_the_floor_plane(regenerated):
    """Back-projecting the stored (mm) depth of floor pixels lands on the analytic floor plane within 1 mm.

    The raycast used Intrinsics.raycast_intrinsic_matrix(); without that half-pixel shift the
    same test is off by several millimetres, which this also checks.
    """
    k = Intrinsics.from_json(regenerated / "intrinsics.json")
    depth, labels = read_depth(regenerated / "depth.png"), read_labels(regenerated / "labels.png")
    plane = json.loads((regenerated / "scene.json").read_text())["floor_plane_camera"]
    n, offset = np.asarray(plane["normal"]), plane["offset_m"]
    floor = labels == 1
    assert floor.sum() > 10000
    dist = np.abs(backproject(depth, k)[floor] @ n - offset)
    assert dist.max() < 1e-3
    shifted = Intrinsics(k.fx, k.fy, k.cx + 0.5, k.cy + 0.5, k.width, k.height)
    assert np.abs(backproject(depth, shifted)[floor] @ n - offset).max() > 3e-3


def test_orbit_poses_look_at_the_target_and_are_rigid():
    from depthkit.poses import check_rigid
    from depthkit.samplegen import ORBIT_TARGET, orbit_poses

    poses = orbit_poses(5, span_deg=40.0, radius=2.0)
    for pose in poses:
        check_rigid(pose)
        forward = pose[:3, 2]
        to_target = np.asarray(ORBIT_TARGET) - pose[:3, 3]
        assert np.allclose(forward, to_target / np.linalg.norm(to_target))
        assert pose[1, 0] == 0.0  # x axis stays horizontal (no roll)
