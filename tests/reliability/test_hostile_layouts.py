"""Hostile dataset layouts at the command line (CliRunner, in process): each case was accepted silently with a wrong
result, or refused with a line that blamed the wrong file, before.

Every dataset is built here, a few pixels large; a refusal is one line naming the file, exit 1, no --out left and
the inputs unchanged. A frame that is bad inside a good dataset is recorded in failures.csv, as `batch` does.
"""
from __future__ import annotations

import csv
import hashlib
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames, write_sequence

from depthkit.cli.main import main
from depthkit.datasets import open_dataset

DRIVE = "2011_09_26_drive_0002_sync"


def digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def evaluate(tmp_path: Path, dataset: Path, *extra: str):
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    args = ["-q", "evaluate", tmp_path / "linear.yaml", "--dataset", dataset, "--out", tmp_path / "out", *extra]
    return CliRunner().invoke(main, [str(a) for a in args])


def refused(tmp_path: Path, dataset: Path, *needles: str) -> str:
    """The one line of an `evaluate` that is refused with exit 1, which leaves no --out and the inputs as they were."""
    before = digest(dataset)
    line = one_line(evaluate(tmp_path, dataset), 1, *needles)
    assert not (tmp_path / "out").exists() and digest(dataset) == before
    return line


# -- TUM ---------------------------------------------------------------------------------------------
def test_a_depth_time_stamp_listed_with_two_files_is_refused(tmp_path):
    """depth.txt naming two files at one time stamp: frame 100.0 was scored against frame 100.2's depth (the first
    of the two), exit 0."""
    seq, _ = write_sequence(tmp_path / "data")
    lines = (seq / "depth.txt").read_text().splitlines()
    (seq / "depth.txt").write_text("\n".join(["100.000000 depth/100.200000.png", *lines]) + "\n")
    refused(tmp_path, seq, f"{seq / 'depth.txt'}: time stamp 100.000000 is listed twice, with 100.200000.png and "
                           "100.000000.png; which file is the frame at that time cannot be told")
    (seq / "depth.txt").write_text("\n".join([*lines, lines[0]]) + "\n")  # a line repeated as it is: harmless
    assert [f.name for f in (open_dataset(seq).files(i)[1] for i in range(3))] == [
        "100.000000.png", "100.100000.png", "100.200000.png"]


@pytest.mark.parametrize("kind", ["folder", "broken link"])
def test_a_groundtruth_txt_that_is_no_file_is_refused(tmp_path, kind):
    """A groundtruth.txt that is a folder or a broken link was skipped: the sequence ran without its poses, exit 0."""
    seq, _ = write_sequence(tmp_path / "data")
    (seq / "groundtruth.txt").unlink()
    if kind == "folder":
        (seq / "groundtruth.txt").mkdir()
        refused(tmp_path, seq, f"{seq / 'groundtruth.txt'}: trajectory path is a folder, not a file")
    else:
        (seq / "groundtruth.txt").symlink_to(tmp_path / "gone.txt")
        refused(tmp_path, seq, f"{seq / 'groundtruth.txt'}: trajectory file is a broken symbolic link (to "
                               f"{tmp_path / 'gone.txt'}, which does not exist)")


# -- Open3D layout -------------------------------------------------------------------------------------
def _open3d(root: Path, depth_stems: tuple[str, ...]) -> Path:
    from depthkit.io.images import write_depth_png, write_png

    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    for i in range(3):
        write_png(root / "color" / f"{i:06d}.png", np.full((12, 16, 3), 40 * i, np.uint8))
    for i, stem in enumerate(depth_stems):
        write_depth_png(root / "depth" / f"{stem}.png", np.full((12, 16), 1.0 + i, np.float32))
    (root / "camera_intrinsic.json").write_text(json.dumps(
        {"width": 16, "height": 12, "intrinsic_matrix": [20.0, 0, 0, 0, 20.0, 0, 7.5, 5.5, 1]}))
    return root


def test_open3d_pairs_in_order_only_when_no_name_is_shared(tmp_path):
    """color/ 0..2 beside depth/ 0, 2, 3 (frame 1's depth missing, an extra one): paired in sorted order, frame 1
    took frame 2's depth and frame 2 the extra one's, exit 0."""
    data = _open3d(tmp_path / "data", ("000000", "000002", "000003"))
    refused(tmp_path, data, f"{data / 'color' / '000001.png'}: has no matching depth file with the same name",
            "(2 unmatched file(s))")
    other = _open3d(tmp_path / "other", ("d0", "d1", "d2"))  # no name shared: Open3D's pairing in order, as before
    assert [float(s.gt[0, 0]) for s in open_dataset(other)] == [1.0, 2.0, 3.0]


# -- KITTI -----------------------------------------------------------------------------------------------
def _kitti_dc(root: Path, calib: str = "50.0 0 30.5 0 51.0 10.25 0 0 1\n") -> Path:
    """A val_selection_cropped copy of two 60x20 frames with per-frame K files."""
    rng = np.random.default_rng(0)
    for d in ("image", "velodyne_raw", "groundtruth_depth", "intrinsics"):
        (root / d).mkdir(parents=True)
    for frame in ("0000000005_image_02", "0000000006_image_02"):
        cv2.imwrite(str(root / "image" / f"{DRIVE}_image_{frame}.png"), rng.integers(0, 255, (20, 60, 3), np.uint8))
        gt = rng.integers(256, 60 * 256, (20, 60)).astype(np.uint16)
        cv2.imwrite(str(root / "groundtruth_depth" / f"{DRIVE}_groundtruth_depth_{frame}.png"), gt)
        velo = np.where(rng.random((20, 60)) < 0.2, gt, 0).astype(np.uint16)
        cv2.imwrite(str(root / "velodyne_raw" / f"{DRIVE}_velodyne_raw_{frame}.png"), velo)
        (root / "intrinsics" / f"{DRIVE}_image_{frame}.txt").write_text(calib)
    return root


def test_a_transposed_kitti_camera_matrix_is_refused(tmp_path):
    """K written column-major (cx, cy in the last row): read as a principal point of (0, 0), scored, exit 0."""
    data = _kitti_dc(tmp_path / "data", calib="50.0 0 0 0 51.0 0 30.5 10.25 1\n")
    refused(tmp_path, data, f"{data / 'intrinsics' / f'{DRIVE}_image_0000000005_image_02.txt'}: K (9 numbers, "
                            "row-major) must have the last row (0, 0, 1) of a camera matrix, got (30.5, 10.25, 1)")


def test_a_kitti_camera_matrix_with_skew_fails_its_frame_only(tmp_path):
    """A skew in one frame's K was dropped (the frame scored with another camera); now that frame is recorded in
    failures.csv and the others run, as any frame that does not load."""
    data = _kitti_dc(tmp_path / "data")
    bad = data / "intrinsics" / f"{DRIVE}_image_0000000006_image_02.txt"
    bad.write_text("50.0 5 30.5 0 51.0 10.25 0 0 1\n")
    one_line(evaluate(tmp_path, data, "--sampler", "dataset"), 1, "1 of 2 frames failed")
    with open(tmp_path / "out" / "failures.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["frame"], r["stage"]) for r in rows] == [(f"{DRIVE}_image_0000000006_image_02", "load")]
    assert rows[0]["reason"] == f"{bad}: K (9 numbers, row-major) entries 2 and 4 (skew) must be 0, got 5 and 0"


CAM_TO_CAM = ("P_rect_02: 7.215377e+01 0.000000e+00 3.095593e+01 4.485728e+01 0.000000e+00 7.215377e+01 "
              "1.128540e+01 2.163791e-01 0.000000e+00 0.000000e+00 {last} 2.745884e-03\n")


def _kitti_tree(root: Path) -> Path:
    """The official trees of one 64x24 frame of image_02 (ground truth only); returns its calib_cam_to_cam.txt."""
    rng = np.random.default_rng(0)
    gt_dir = root / "data_depth_annotated" / "val" / DRIVE / "proj_depth" / "groundtruth" / "image_02"
    rgb_dir = root / "raw" / DRIVE[:10] / DRIVE / "image_02" / "data"
    for d in (gt_dir, rgb_dir):
        d.mkdir(parents=True)
    cv2.imwrite(str(gt_dir / "0000000005.png"), rng.integers(256, 60 * 256, (24, 64)).astype(np.uint16))
    cv2.imwrite(str(rgb_dir / "0000000005.png"), rng.integers(0, 255, (24, 64, 3), np.uint8))
    calib = root / "raw" / DRIVE[:10] / "calib_cam_to_cam.txt"
    calib.write_text(CAM_TO_CAM.format(last="1.000000e+00"))
    assert open_dataset(root)[0].intrinsics.fx == 72.15377
    return calib


def test_a_kitti_p_rect_that_is_no_camera_matrix_is_refused_at_open(tmp_path):
    """P_rect_02 with the third row (0, 0, 0, t): accepted and scored, exit 0; now refused before any frame (the
    calibration of every frame of the camera)."""
    calib = _kitti_tree(tmp_path / "data")
    calib.write_text(CAM_TO_CAM.format(last="0.000000e+00"))
    refused(tmp_path, tmp_path / "data", f"{calib} P_rect_02: P_rect (12 numbers, row-major) must have the last "
                                         "row (0, 0, 1) of a camera matrix, got (0, 0, 0)")


def test_a_second_p_rect_line_with_other_numbers_is_refused(tmp_path):
    """Two P_rect_02 lines (an edited copy appended): the first was used, silently; the same line twice is fine."""
    calib = _kitti_tree(tmp_path / "data")
    calib.write_text(CAM_TO_CAM.format(last="1.000000e+00") * 2)
    assert open_dataset(tmp_path / "data")[0].intrinsics.fx == 72.15377
    calib.write_text(CAM_TO_CAM.format(last="1.000000e+00") + CAM_TO_CAM.format(last="1.000000e+00").replace(
        "7.215377e+01", "9.0e+01"))
    refused(tmp_path, tmp_path / "data", f"{calib}:2: a second P_rect_02 line with other numbers than line 1's; "
                                         "which is the camera's cannot be told (keep one)")


# -- frame folders ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["link to a folder", "broken link", "link loop"])
def test_an_image_entry_that_is_no_file_is_named(tmp_path, kind):
    """rgb/0001.png a symbolic link to a folder, a broken link or a loop: it was skipped, and the line blamed
    depth/0001.png for "no matching RGB file"."""
    data = write_gradient_frames(tmp_path / "data", 3)
    entry = data / "rgb" / "0001.png"
    entry.unlink()
    target = {"link to a folder": data / "depth", "broken link": tmp_path / "gone.png", "link loop": entry}[kind]
    entry.symlink_to(target)
    problem = {"link to a folder": f"is a symbolic link to the folder {data / 'depth'}, not a file",
               "broken link": f"is a broken symbolic link (to {tmp_path / 'gone.png'}, which does not exist)",
               "link loop": "is a symbolic link loop (it never reaches a file)"}[kind]
    line = refused(tmp_path, data, f"{entry}: {problem}; expected a png/jpg/jpeg file")
    assert "depth/0001.png" not in line and os.path.islink(entry)


# -- frame folders -----------------------------------------------------------------------------------------
def test_a_float_npy_depth_above_1000_m_does_not_blame_the_depth_scale(tmp_path):
    """A float .npy is read as metres whatever depth_scale says; its frame's reason blamed intrinsics.json's
    depth_scale."""
    data = write_gradient_frames(tmp_path / "data", 2)
    (data / "depth" / "0001.png").unlink()
    np.save(data / "depth" / "0001.npy", np.full((36, 48), 1500.0, np.float32))  # millimetres saved as floats
    one_line(evaluate(tmp_path, data), 1, "1 of 2 frames failed")
    with open(tmp_path / "out" / "failures.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["frame"], r["stage"]) for r in rows] == [("0001", "load")]
    assert rows[0]["reason"] == (f"{data / 'depth' / '0001.npy'}: depth 1500 m at pixel (u=0, v=0) is above 1000 m "
                                 "(a float .npy is read as metres, the depth_scale does not apply to it; save "
                                 "metres, or integers)")


@pytest.mark.parametrize("name, what", [("rgb.txt", "TUM sequence's list of RGB images"),
                                        ("frames.csv", "frame folder's frame-to-scene list")])
def test_a_layout_list_that_is_a_folder_is_named(tmp_path, name, what):
    """rgb.txt as a folder made the folder a plain frame folder ("intrinsics.json ... depth_scale"); a frames.csv
    folder was ignored, so --scene then failed with a line that did not name it."""
    data = write_gradient_frames(tmp_path / "data", 2)
    (data / name).mkdir()
    refused(tmp_path, data, f"{data / name}: is a folder, not a file; expected the {what} as a text file")


def test_a_depth_scale_that_makes_every_depth_micrometres_is_refused(tmp_path):
    """depth_scale 1e9 read the millimetre PNGs as micrometres, and the frames were scored, exit 0."""
    data = write_gradient_frames(tmp_path / "data", 1)
    meta = json.loads((data / "intrinsics.json").read_text())
    (data / "intrinsics.json").write_text(json.dumps(dict(meta, depth_scale=1e9)))
    depth = data / "depth" / "0000.png"
    refused(tmp_path, data, f"{depth}: the deepest depth is 2.15e-06 m, at pixel (u=47, v=35): no scene is under 1 mm "
            f"deep (stored value / 1e+09, the depth_scale of {data / 'intrinsics.json'}; the scale is wrong (1000 "
            "for millimetres, 5000 for TUM, 256 for KITTI))")
