from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest

from depthkit.camera import Intrinsics, backproject, project
from depthkit.errors import DataError


def test_open3d_round_trip(tmp_path) -> None:
    k = Intrinsics(259.43, 259.73, 154.79, 120.87, 304, 228)
    o = k.to_open3d()
    assert isinstance(o, o3d.camera.PinholeCameraIntrinsic)
    assert Intrinsics.from_open3d(o) == k
    path = tmp_path / "k.json"
    path.write_text(json.dumps(k.to_open3d_json()))
    assert Intrinsics.from_json(path) == k
    # Open3D itself reads the file we write
    read = o3d.io.read_pinhole_camera_intrinsic(str(path))
    assert np.allclose(read.intrinsic_matrix, k.matrix)


def test_backproject_matches_open3d_create_from_depth_image() -> None:
    k = Intrinsics(60.0, 62.0, 31.5, 23.5, 64, 48)
    v, u = np.mgrid[0:48, 0:64]
    depth = (2.0 + 0.01 * u + 0.02 * v).astype(np.float32)
    ours = backproject(depth, k).reshape(-1, 3)
    cloud = o3d.geometry.PointCloud.create_from_depth_image(
        o3d.geometry.Image(depth), k.to_open3d(), depth_scale=1.0, depth_trunc=1e6, project_valid_depth_only=False)
    assert np.allclose(np.asarray(cloud.points), ours, atol=1e-5)
    uu, vv, zz = project(ours, k)
    assert (np.allclose(uu, u.ravel(), atol=1e-6) and np.allclose(vv, v.ravel(), atol=1e-6)
            and np.allclose(zz, depth.ravel()))


def test_raycast_rays_pass_through_pixel_centres() -> None:
    k = Intrinsics(60.0, 62.0, 31.5, 23.5, 64, 48)
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(k.raycast_intrinsic_matrix()), o3d.core.Tensor(np.eye(4)), k.width, k.height).numpy()
    d = rays[..., 3:]
    u = d[..., 0] / d[..., 2] * k.fx + k.cx
    v = d[..., 1] / d[..., 2] * k.fy + k.cy
    gv, gu = np.mgrid[0:48, 0:64]
    assert np.allclose(u, gu, atol=1e-4) and np.allclose(v, gv, atol=1e-4)


@pytest.mark.parametrize("data,needle", [
    ({"fx": 1, "fy": 1, "cx": 100, "cy": 1, "width": 10, "height": 10}, "outside"),
    ({"fx": -1, "fy": 1, "cx": 1, "cy": 1, "width": 10, "height": 10}, "positive"),
    ({"fx": 1, "fy": 1, "cx": 1, "cy": 1, "width": 0, "height": 10}, "width"),
    ({"fx": "a", "fy": 1, "cx": 1, "cy": 1, "width": 10, "height": 10}, "'fx'"),
    ({"fy": 1, "cx": 1, "cy": 1, "width": 10, "height": 10}, r"missing field\(s\) fx"),
])
def test_bad_intrinsics(data, needle) -> None:
    with pytest.raises(DataError, match=needle):
        Intrinsics.from_dict(data, "k.json")


def test_scaled_and_cropped() -> None:
    k = Intrinsics(518.0, 519.0, 325.0, 253.0, 640, 480)
    s = k.scaled(0.5)
    assert (s.fx, s.width, s.height) == (259.0, 320, 240)
    assert (s.cx, s.cy) == (162.25, 126.25)  # pixel-centre convention: (c + 0.5) * 0.5 - 0.5
    c = s.cropped(8, 6, 304, 228)
    assert (c.cx, c.cy, c.width, c.height) == (154.25, 120.25, 304, 228)


@pytest.mark.parametrize("matrix,needle", [
    ([500, 0, 320, 0, 500, 240, 0, 0, 1], "looks row-major"),
    ([500, 0, 0, 0, 500, 0, "320", 240, 1], r"intrinsic_matrix\[6\] must be a finite number"),
    ([500, 0, 0, 0, 500, 0, 320, 240, 2], "must end with the row"),
    ([500, 0, 0, 3, 500, 0, 320, 240, 1], "skew"),
    ([500, 0, 0], "list of 9 numbers"),
])
def test_malformed_open3d_matrix(matrix, needle) -> None:
    with pytest.raises(DataError, match=needle):
        Intrinsics.from_dict({"width": 640, "height": 480, "intrinsic_matrix": matrix})


def test_an_integer_too_large_for_a_float_is_one_data_error():
    """`Intrinsics(10**400, …)` from Python: math.isfinite would raise OverflowError (an internal error)."""
    import pytest

    from depthkit.camera import Intrinsics
    from depthkit.errors import DataError

    with pytest.raises(DataError, match=r"intrinsics.fx: .* about 400 digits"):
        Intrinsics(10**400, 40, 20, 15, 40, 30)


def test_zero_dimensional_arrays_and_tensors_are_numbers_but_a_one_element_array_is_not() -> None:
    """A dict built in Python from computed values: a 0-d torch tensor was 'must be a number, got tensor(40.)'
    while a numpy scalar passed; a bool tensor is still no number, a 1-element array still not a scalar."""
    import torch

    k = Intrinsics.from_dict({"fx": torch.tensor(40.0), "fy": np.array(41.0), "cx": np.float32(24), "cy": 18,
                              "width": torch.tensor(48), "height": np.array(36)})
    assert (k.fx, k.fy, k.cx, k.width, k.height) == (40.0, 41.0, 24.0, 48, 36)
    for bad in (torch.tensor([40.0]), torch.tensor(True), np.array([40.0])):
        with pytest.raises(DataError, match="field 'fx' must be a number"):
            Intrinsics.from_dict({"fx": bad, "fy": 40, "cx": 24, "cy": 18, "width": 48, "height": 36})
