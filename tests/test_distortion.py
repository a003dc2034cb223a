"""Lens distortion beside pinhole intrinsics: read and checked, undone by `depthkit run`, refused elsewhere."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from depthkit.camera import Intrinsics
from depthkit.distortion import read_coefficients, undistort_pixels
from depthkit.errors import DataError
from depthkit.io.frames import load_frame

ROOM = Path(__file__).resolve().parents[1] / "samples" / "room"
LENS = [-0.25, 0.08, 0.001, -0.0005, 0.0]  # a moderate barrel lens: pixels move up to 16 px on the 320x240 room
CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


def distorted_room(folder: Path, coeffs: list[float]) -> np.ndarray:
    """The synthetic room as a lens with `coeffs` sees it (RGB, ground truth, samples at their rounded distorted
    pixels); returns the samples' pinhole truth N×3 (u, v, z)."""
    k = json.loads((ROOM / "intrinsics.json").read_text())
    m = np.array([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1.0]])
    d = np.asarray(coeffs, np.float64)
    v, u = np.mgrid[0:k["height"], 0:k["width"]].astype(np.float64)
    grid = np.stack([u.ravel(), v.ravel()], 1).reshape(-1, 1, 2)
    und = cv2.undistortPoints(grid, m, d, R=None, P=m, criteria=CRITERIA).reshape(*u.shape, 2).astype(np.float32)
    for name, interp in (("rgb.png", cv2.INTER_LINEAR), ("depth.png", cv2.INTER_NEAREST)):
        image = cv2.imread(str(ROOM / name), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(folder / name), cv2.remap(image, und[..., 0], und[..., 1], interp))
    pts = np.loadtxt(ROOM / "sparse.csv", delimiter=",", skiprows=1)
    rays = np.stack([(pts[:, 0] - k["cx"]) / k["fx"], (pts[:, 1] - k["cy"]) / k["fy"], np.ones(len(pts))], 1)
    seen, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), m, d)
    seen = np.rint(seen.reshape(-1, 2))
    ok = (seen[:, 0] >= 0) & (seen[:, 0] < k["width"]) & (seen[:, 1] >= 0) & (seen[:, 1] < k["height"])
    rows = "".join(f"{int(a)},{int(b)},{z:.4f}\n" for (a, b), z in zip(seen[ok], pts[ok, 2], strict=True))
    (folder / "sparse.csv").write_text("u,v,depth\n" + rows)
    (folder / "intrinsics.json").write_text(json.dumps({**k, "dist_coeffs": list(coeffs)}))
    return pts[ok]


def test_run_undoes_a_lens_distortion(tmp_path) -> None:
    truth = distorted_room(tmp_path, LENS)
    f = load_frame(tmp_path / "rgb.png", tmp_path / "sparse.csv", tmp_path / "intrinsics.json",
                   gt=tmp_path / "depth.png", gt_scale=1000)
    assert f.intrinsics == Intrinsics.from_json(ROOM / "intrinsics.json")  # the same K, now a pinhole camera
    assert f.log["undistorted"] == {"field": "dist_coeffs", "coefficients": LENS, "samples_dropped": 0}
    pinhole_gt = cv2.imread(str(ROOM / "depth.png"), cv2.IMREAD_UNCHANGED) / 1000.0
    v, u = np.nonzero(f.sparse > 0)
    assert len(u) >= 0.95 * len(truth)
    # every sample lies where the pinhole camera sees its point: its depth is the true depth of its pixel
    # (ignoring the lens, the samples sat up to 16 px off: median 18 mm, 95th percentile 212 mm off)
    assert np.percentile(np.abs(f.sparse[v, u] - pinhole_gt[v, u]), 95) < 0.01
    assert np.median(np.abs(f.gt - pinhole_gt)[f.gt > 0]) < 1e-3
    corners = np.array([[0.0, 0.0], [319.0, 239.0]])
    moved = undistort_pixels(corners, f.intrinsics, np.array(LENS))
    assert moved[0, 0] < -20 and moved[1, 0] > 339  # barrel: the corners move outwards
    k = f.intrinsics
    rays = np.stack([(moved[:, 0] - k.cx) / k.fx, (moved[:, 1] - k.cy) / k.fy, np.ones(2)], 1)
    back, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), k.matrix, np.array(LENS))
    assert np.abs(back.reshape(-1, 2) - corners).max() < 1e-6  # the lens takes them back where they were seen


def test_zero_coefficients_are_a_pinhole_camera(tmp_path) -> None:
    distorted_room(tmp_path, [0.0] * 5)
    f = load_frame(tmp_path / "rgb.png", tmp_path / "sparse.csv", tmp_path / "intrinsics.json")
    plain = load_frame(ROOM / "rgb.png", ROOM / "sparse.csv", ROOM / "intrinsics.json")
    assert "undistorted" not in f.log
    assert np.array_equal(f.rgb, plain.rgb) and np.array_equal(f.sparse, plain.sparse)


@pytest.mark.parametrize("data, found", [
    ({"dist_coeffs": [0, 0, 0, 0]}, None),
    ({"k1": 0.0, "k2": 0}, None),
    ({"D": [0.1, 0, 0, 0, 0], "distortion_model": "plumb_bob"}, ("D", [0.1, 0, 0, 0, 0])),
    ({"k1": -0.2, "p2": 0.01}, ("k1", [-0.2, 0, 0, 0.01, 0])),
    ({"k1": 0.1, "k6": 0.01}, ("k1", [0.1, 0, 0, 0, 0, 0, 0, 0.01])),
    ({"distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.1, 0, 0, 0, 0]}},
     ("distortion_coefficients", [0.1, 0, 0, 0, 0])),
])
def test_coefficients_are_read_in_opencvs_order(data, found) -> None:
    got = read_coefficients(data, "k.json")
    assert (got is None) if found is None else (got[0] == found[0] and got[1].tolist() == found[1])


@pytest.mark.parametrize("data, message", [
    ({"dist_coeffs": [0.1, 0.2, 0.3]}, r"k.json: field 'dist_coeffs' must be a list of 4, 5, 8, 12 or 14"),
    ({"dist_coeffs": "0.1 0 0 0"}, r"field 'dist_coeffs' must be a list"),
    ({"coeffs": [0.1, None, 0, 0, 0]}, r"field 'coeffs\[1\]' must be a finite distortion coefficient, got None"),
    ({"k1": float("nan")}, r"field 'k1' must be a finite"),
    ({"k1": True}, r"field 'k1' must be a finite"),
    ({"D": [0.1, 0, 0, 0], "distortion_model": "equidistant"}, r"field 'distortion_model' is 'equidistant'"),
])
def test_bad_coefficients_are_one_line(data, message) -> None:
    with pytest.raises(DataError, match=message):
        read_coefficients(data, "k.json")


def test_a_distortion_no_lens_has_is_refused(tmp_path) -> None:
    distorted_room(tmp_path, [0.0] * 5)
    k = json.loads((tmp_path / "intrinsics.json").read_text())
    (tmp_path / "intrinsics.json").write_text(json.dumps({**k, "dist_coeffs": [-5.0, 0, 0, 0, 0]}))
    with pytest.raises(DataError, match=r"intrinsics.json: field 'dist_coeffs' \(-5, 0, 0, 0, 0\) cannot be "
                                        r"undistorted: the distortion folds over"):
        load_frame(tmp_path / "rgb.png", tmp_path / "sparse.csv", tmp_path / "intrinsics.json")


def test_readers_that_do_not_undistort_refuse_a_distortion() -> None:
    data = {"fx": 30.0, "fy": 30.0, "cx": 20, "cy": 15, "width": 40, "height": 30, "k1": -0.1}
    with pytest.raises(DataError, match=r"^k.json: field 'k1' gives lens distortion \(-0.1, 0, 0, 0, 0\), but this "
                                        r"input takes undistorted \(pinhole\) images only: undistort them first"):
        Intrinsics.from_dict(data, source="k.json")
    assert Intrinsics.from_dict({**data, "k1": 0}).fx == 30.0


def test_the_api_undoes_a_lens_distortion_as_run_does(tmp_path) -> None:
    from depthkit.api import as_intrinsics, complete

    distorted_room(tmp_path, LENS)
    run = load_frame(tmp_path / "rgb.png", tmp_path / "sparse.csv", tmp_path / "intrinsics.json")
    done = complete(tmp_path / "rgb.png", tmp_path / "sparse.csv", tmp_path / "intrinsics.json",
                    pipeline=[{"stage": "predict", "plugin": "linear"}])
    assert done.frame.log["undistorted"]["coefficients"] == LENS
    assert np.array_equal(done.frame.sparse, run.sparse) and np.array_equal(done.frame.rgb, run.rgb)
    with pytest.raises(DataError, match=r"^intrinsics: field 'k1' gives lens distortion"):
        as_intrinsics({"fx": 280.0, "fy": 280.0, "cx": 160, "cy": 120, "k1": 0.1}, (320, 240))  # other callers


@pytest.mark.parametrize("data, field", [
    ({"camera_model": "OPENCV_FISHEYE", "k1": 0.1, "k2": 0, "k3": 0, "k4": 0}, "camera_model"),  # nerfstudio's
    ({"model": "Inverse Brown Conrady", "coeffs": [0, 0, 0, 0, 0]}, "model"),  # RealSense's inverse model
    ({"camera_model": "equidistant"}, "camera_model"),  # no pinhole camera even without coefficients
])
def test_a_model_other_than_opencvs_is_refused(data, field) -> None:
    with pytest.raises(DataError, match=rf"k.json: field '{field}' is .*; depthkit undoes OpenCV's radial-tangential"):
        read_coefficients(data, "k.json")
    assert read_coefficients({"model": "Kinect v2"}, "k.json") is None  # a device name beside a pinhole camera
    assert read_coefficients({"camera_model": "OPENCV", "k1": 0.1}, "k.json")[1].tolist() == [0.1, 0, 0, 0, 0]
