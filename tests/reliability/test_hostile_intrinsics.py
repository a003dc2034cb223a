"""Hostile intrinsics files for `depthkit run` (CliRunner, in process): each case ran with a silently wrong camera, or
was refused with a line that did not say what is read, before.

Every frame is 48x36 and built here; a refusal is one line naming the file, exit 1, no --out left and the inputs
unchanged. Cases already pinned elsewhere (NaN, 1e400, a list, strings, booleans, a size that disagrees with the RGB,
fisheye models, k1 = 1e6) are not repeated.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from cli_result import one_line
from click.testing import CliRunner

from depthkit.cli.main import main

W, H = 48, 36
PINHOLE = {"fx": 40.0, "fy": 40.0, "cx": 23.5, "cy": 17.5, "width": W, "height": H}


def frame(tmp_path: Path, intrinsics: str, name: str = "k.json") -> Path:
    """A 48x36 frame (rgb.png, sparse.png: 2 m every 6 px) with the intrinsics file `name` holding `intrinsics`."""
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = np.arange(W) * 5
    rgb[..., 1] = np.arange(H)[:, None] * 7
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    sparse = np.zeros((H, W), np.uint16)
    sparse[::6, ::6] = 2000
    cv2.imwrite(str(tmp_path / "sparse.png"), sparse)
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    (tmp_path / name).write_text(intrinsics)
    return tmp_path / name


def run(tmp_path: Path, k: Path):
    args = ["-q", "run", tmp_path / "linear.yaml", "--rgb", tmp_path / "rgb.png", "--sparse", tmp_path / "sparse.png",
            "--intrinsics", k, "--out", tmp_path / "out"]
    return CliRunner().invoke(main, [str(a) for a in args])


def digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha1(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def refused(tmp_path: Path, k: Path, *needles: str) -> str:
    before = digest(tmp_path)
    line = one_line(run(tmp_path, k), 1, f"{k}: ", *needles)
    assert not (tmp_path / "out").exists() and digest(tmp_path) == before
    return line


def written(tmp_path: Path, k: Path) -> dict:
    result = run(tmp_path, k)
    assert result.exit_code == 0, result.output
    return json.loads((tmp_path / "out" / "intrinsics.json").read_text())


# -- duplicate keys ---------------------------------------------------------------------------------
def test_a_key_given_twice_is_refused(tmp_path):
    """{"fx": 40, "fx": 400, ...}: Python's json keeps the last, so the frame ran with fx = 400, exit 0."""
    k = frame(tmp_path, '{"fx": 40, "fx": 400, "fy": 40, "cx": 23.5, "cy": 17.5, "width": 48, "height": 36}')
    assert refused(tmp_path, k) == f"depthkit: error: {k}: duplicate key 'fx' (each key may appear once)"


def test_a_nested_open3d_camera_given_twice_is_refused(tmp_path):
    """Two "intrinsic" blocks of Open3D's PinholeCameraParameters: the second (fx = 80) was used, exit 0."""
    blocks = [json.dumps({"width": W, "height": H, "intrinsic_matrix": [f, 0, 0, 0, f, 0, 23.5, 17.5, 1]})
              for f in (40, 80)]
    k = frame(tmp_path, f'{{"intrinsic": {blocks[0]}, "intrinsic": {blocks[1]}}}')
    refused(tmp_path, k, "duplicate key 'intrinsic' (each key may appear once)")


# -- files that are no JSON -------------------------------------------------------------------------
@pytest.mark.parametrize("name, text", [
    ("cameras.txt", "# Camera list with one line of data per camera:\n1 PINHOLE 48 36 40 40 23.5 17.5\n"),  # COLMAP
    ("calib.txt", "P0: 40 0 23.5 0 0 40 17.5 0 0 0 1 0\n"),  # KITTI
    ("k.yaml", "fx: 40\nfy: 40\ncx: 23.5\ncy: 17.5\nwidth: 48\nheight: 36\n"),
])
def test_a_file_in_another_format_is_told_which_formats_are_read(tmp_path, name, text):
    """A COLMAP cameras.txt, KITTI calib or YAML file: 'not valid JSON (Expecting value at line 1)', which did not
    say that only JSON is read, nor in which forms."""
    k = frame(tmp_path, text, name)
    line = refused(tmp_path, k, "not valid JSON (Expecting value at line 1) (an intrinsics file is JSON: "
                                "{fx, fy, cx, cy, width, height}, Open3D's PinholeCameraIntrinsic JSON")
    assert "a COLMAP cameras.txt, KITTI calib or YAML file is not read" in line


def test_broken_json_keeps_its_short_message(tmp_path):
    k = frame(tmp_path, json.dumps(PINHOLE)[:-1] + ",}")  # a trailing comma
    assert refused(tmp_path, k) == (f"depthkit: error: {k}: not valid JSON (Expecting property name enclosed in "
                                    "double quotes at line 1)")


# -- distortion given twice ---------------------------------------------------------------------------
@pytest.mark.parametrize("extra, needle", [
    ({"dist_coeffs": [0.1, 0, 0, 0], "k1": 0.2},
     "field 'dist_coeffs' gives distortion (0.1, 0, 0, 0) but field 'k1' gives (0.2, 0, 0, 0, 0)"),
    ({"dist_coeffs": [0.1, 0, 0, 0], "D": [0.2, 0, 0, 0]},
     "field 'dist_coeffs' gives distortion (0.1, 0, 0, 0) but field 'D' gives (0.2, 0, 0, 0)"),
    ({"dist_coeffs": [0, 0, 0, 0], "k1": 0.01, "p2": 0.001},  # an all-zero list made the frame a pinhole one
     "field 'dist_coeffs' gives distortion (all zero) but fields 'k1', 'p2' give (0.01, 0, 0, 0.001, 0)"),
])
def test_distortion_given_in_two_spellings_that_differ_is_refused(tmp_path, extra, needle):
    """The first spelling (LIST_KEYS order, then k1 …) was used and the other silently ignored, exit 0."""
    k = frame(tmp_path, json.dumps({**PINHOLE, **extra}))
    refused(tmp_path, k, needle, "; keep one of them, or make them agree")


def test_distortion_inside_open3d_parameters_that_differs_from_the_top_level_is_refused(tmp_path):
    """Open3D's {"intrinsic": {..., "D": ...}} beside a top-level dist_coeffs: the inner one was ignored."""
    inner = {"width": W, "height": H, "intrinsic_matrix": [40, 0, 0, 0, 40, 0, 23.5, 17.5, 1], "D": [0.01, 0, 0, 0]}
    k = frame(tmp_path, json.dumps({"intrinsic": inner, "dist_coeffs": [0.02, 0, 0, 0]}))
    refused(tmp_path, k, "field 'dist_coeffs' gives distortion (0.02, 0, 0, 0) but field 'intrinsic.D' gives "
                         "(0.01, 0, 0, 0)")


def test_distortion_given_twice_alike_runs_as_once(tmp_path):
    """Two spellings that agree (a 4- and a 5-coefficient list, a list and k1) are one lens: it is undone once."""
    (tmp_path / "a").mkdir()
    once = written(tmp_path / "a", frame(tmp_path / "a", json.dumps({**PINHOLE, "dist_coeffs": [0.01, 0, 0, 0]})))
    depth_once = np.load(tmp_path / "a" / "out" / "depth.npy")
    for i, extra in enumerate(({"dist_coeffs": [0.01, 0, 0, 0], "D": [0.01, 0, 0, 0, 0]},
                               {"dist_coeffs": [0.01, 0, 0, 0], "k1": 0.01})):
        folder = tmp_path / f"b{i}"
        folder.mkdir()
        assert written(folder, frame(folder, json.dumps({**PINHOLE, **extra}))) == once
        assert np.array_equal(np.load(folder / "out" / "depth.npy"), depth_once)


def test_all_zero_distortion_is_a_pinhole_camera(tmp_path):
    """All-zero coefficients (14 of them, and as k1 … k6) change nothing: the same depth as no coefficients."""
    depths = []
    for i, extra in enumerate(({}, {"dist_coeffs": [0.0] * 14}, {"k1": 0, "k2": 0.0, "p1": 0, "k6": 0})):
        folder = tmp_path / str(i)
        folder.mkdir()
        assert written(folder, frame(folder, json.dumps({**PINHOLE, **extra})))["fx"] == 40.0
        depths.append(np.load(folder / "out" / "depth.npy"))
    assert np.array_equal(depths[0], depths[1]) and np.array_equal(depths[0], depths[2])


# -- units --------------------------------------------------------------------------------------------
def test_a_focal_length_in_millimetres_is_refused_where_the_sensor_size_says_so(tmp_path):
    """fx = fy = 4 beside focal_length_mm 4 and a 6.4 x 4.8 mm sensor: fx was read as 4 px (a 161-degree view
    instead of 77), exit 0."""
    mm = {"focal_length_mm": 4.0, "sensor_width_mm": 6.4, "sensor_height_mm": 4.8}
    k = frame(tmp_path, json.dumps({**PINHOLE, "fx": 4.0, "fy": 4.0, **mm}))
    assert refused(tmp_path, k) == (f"depthkit: error: {k}: fx=4 px disagrees with focal_length_mm=4 and "
                                    "sensor_width_mm=6.4 (30 px on a 48 px width); fx, fy, cx, cy are read in "
                                    "pixels, not millimetres")
    k.write_text(json.dumps({**PINHOLE, "fx": 30.0, "fy": 30.2, **mm}))  # pixels that agree: read as given
    assert written(tmp_path, k)["fy"] == 30.2
    # a calibrated fx 10 % off the nominal focal length, or a cropped image (its fx kept): within a factor of 2
    k.write_text(json.dumps({**PINHOLE, "fx": 33.0, "fy": 45.0, **mm}))
    assert written(tmp_path, k)["fx"] == 33.0
