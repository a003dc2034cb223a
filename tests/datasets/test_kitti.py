"""KITTI depth-completion folders (depthkit.datasets.kitti): the real annotated frames and a tiny DC layout."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from depthkit.camera import Intrinsics
from depthkit.datasets import open_dataset
from depthkit.datasets.transforms import KITTI_CROP_SIZE, kitti_crop_offset
from depthkit.errors import DataError, UsageError


def test_real_kitti_depth_is_value_over_256(kitti_dir):
    ds = open_dataset(kitti_dir)
    assert ds.kind == "kitti" and len(ds) == 2
    s = ds[0]
    png = cv2.imread(str(kitti_dir / "groundtruth" / f"{s.name}.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16
    assert np.allclose(s.gt, png / 256.0, atol=1e-5)
    assert s.rgb.shape == (375, 1242, 3) and s.sparse is None  # no velodyne_raw/ in this folder
    meta = json.loads((kitti_dir / "intrinsics.json").read_text())
    assert s.intrinsics == Intrinsics.from_dict(meta)
    assert s.to_frame(500, 0).sparse.astype(bool).sum() == 500
    with pytest.raises(DataError, match="sparse input"):
        s.to_frame(None)


def _dc_layout(tmp_path, w=60, h=20, drop_velo=False):
    rng = np.random.default_rng(0)
    for d in ("image", "velodyne_raw", "groundtruth_depth", "intrinsics"):
        (tmp_path / d).mkdir()
    drive, frame = "2011_09_26_drive_0002_sync", "0000000005_image_02"
    cv2.imwrite(str(tmp_path / "image" / f"{drive}_image_{frame}.png"), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
    gt = rng.integers(0, 80 * 256, (h, w)).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "groundtruth_depth" / f"{drive}_groundtruth_depth_{frame}.png"), gt)
    velo = np.where(rng.random((h, w)) < 0.1, gt, 0).astype(np.uint16)
    if not drop_velo:
        cv2.imwrite(str(tmp_path / "velodyne_raw" / f"{drive}_velodyne_raw_{frame}.png"), velo)
    (tmp_path / "intrinsics" / f"{drive}_image_{frame}.txt").write_text("50.0 0 30.5 0 51.0 10.25 0 0 1\n")
    return gt, velo


def test_dc_layout_sparse_calibration_and_scene(tmp_path):
    gt, velo = _dc_layout(tmp_path)
    ds = open_dataset(tmp_path)
    assert ds.kind == "kitti" and ds.scenes == ["2011_09_26_drive_0002_sync"]
    s = ds[0]
    assert np.allclose(s.gt, gt / 256.0) and np.allclose(s.sparse, velo / 256.0)
    assert s.intrinsics == Intrinsics(50.0, 51.0, 30.5, 10.25, 60, 20)
    frame = s.to_frame(None)
    assert np.array_equal(frame.sparse, s.sparse)


def test_dc_layout_missing_velodyne_file(tmp_path):
    _dc_layout(tmp_path, drop_velo=True)
    with pytest.raises(DataError, match="velodyne_raw"):
        open_dataset(tmp_path)


def test_kitti_refuses_the_nyu_protocol(tmp_path):
    _dc_layout(tmp_path)
    with pytest.raises(UsageError, match="protocol 'ma'"):  # an option that does not fit the dataset: exit 2
        open_dataset(tmp_path, protocol="ma")


# -- the KITTI benchmark crop and the official trees ---------------------------------------------------


def test_kitti_crop_on_the_real_frames(kitti_dir):
    full, crop = open_dataset(kitti_dir)[0], open_dataset(kitti_dir, protocol="kitti")[0]
    assert crop.rgb.shape == (352, 1216, 3) and crop.gt.shape == (352, 1216)
    assert kitti_crop_offset(1242, 375) == (13, 23)   # the offsets the data's own notes give
    assert np.array_equal(crop.rgb, full.rgb[23:, 13:13 + 1216]) and np.array_equal(crop.gt, full.gt[23:, 13:13 + 1216])
    assert crop.intrinsics == Intrinsics(707.0493, 707.0493, 604.0814 - 13, 180.5066 - 23, *KITTI_CROP_SIZE)
    frame = crop.to_frame(sampler="lidar", beams=64)
    assert frame.aux["dataset"] == "kitti" and frame.aux["depth_png_scale"] == 256.0
    assert frame.aux["sampling"] == {"sampler": "lidar", "samples": None, "seed": 0, "beams": 64}


def test_kitti_crop_refuses_small_frames_and_crops_velodyne(tmp_path):
    gt, velo = _dc_layout(tmp_path, w=1230, h=360)
    s = open_dataset(tmp_path, protocol="kitti")[0]
    x0, y0 = kitti_crop_offset(1230, 360)
    assert (x0, y0) == (7, 8)
    assert np.allclose(s.sparse, velo[y0:, x0:x0 + 1216] / 256.0) and s.intrinsics.cx == pytest.approx(30.5 - x0)
    small = tmp_path / "small"
    small.mkdir()
    _dc_layout(small)
    with pytest.raises(DataError, match="1216x352 crop does not fit in a 60x20 image"):
        open_dataset(small, protocol="kitti")[0]


# KITTI's calib_cam_to_cam.txt format (values scaled to the 64x24 test images)
CAM_TO_CAM = ("calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 6.4e+01 2.4e+01\n"
              "P_rect_02: 7.215377e+01 0.000000e+00 3.095593e+01 4.485728e+01 "
              "0.000000e+00 7.215377e+01 1.128540e+01 2.163791e-01 0.000000e+00 0.000000e+00 "
              "1.000000e+00 2.745884e-03\n"
              "P_rect_03: 7.0e+01 0 3.0e+01 -3.4e+01 0 7.1e+01 1.2e+01 2.3e+00 0 0 1 3.7e-03\n")


def _official_tree(root, w=64, h=24, frames=("0000000005", "0000000006"), cameras=("02", "03"), raw="raw",
                   velodyne=True):
    """data_depth_annotated/ + data_depth_velodyne/ (val) + raw/<date>/<drive>/image_0X/data + calib, tiny images."""
    rng = np.random.default_rng(1)
    drive = "2011_09_26_drive_0002_sync"
    written = {}
    for cam in cameras:
        for stem in frames:
            gt = rng.integers(256, 80 * 256, (h, w)).astype(np.uint16)
            gt[rng.random((h, w)) < 0.6] = 0
            velo = np.where(rng.random((h, w)) < 0.1, gt, 0).astype(np.uint16)
            for tree, kind, img in (("data_depth_annotated", "groundtruth", gt),
                                    ("data_depth_velodyne", "velodyne_raw", velo)):
                if kind == "velodyne_raw" and not velodyne:
                    continue
                d = root / tree / "val" / drive / "proj_depth" / kind / f"image_{cam}"
                d.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(d / f"{stem}.png"), img)
            rgb_dir = root / raw / drive[:10] / drive / f"image_{cam}" / "data"
            rgb_dir.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(rgb_dir / f"{stem}.png"), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
            written[(cam, stem)] = (gt, velo)
    (root / raw / drive[:10] / "calib_cam_to_cam.txt").write_text(CAM_TO_CAM)
    return drive, written


def test_official_trees_load_with_velodyne_and_calibration(tmp_path):
    drive, written = _official_tree(tmp_path)
    ds = open_dataset(tmp_path)
    assert ds.kind == "kitti" and len(ds) == 4
    assert ds.names[0] == f"{drive}_0000000005_image_02" and set(ds.scenes) == {drive}
    s = ds[0]
    gt, velo = written[("02", "0000000005")]
    assert np.allclose(s.gt, gt / 256.0) and np.allclose(s.sparse, velo / 256.0)
    assert s.intrinsics == Intrinsics(72.15377, 72.15377, 30.95593, 11.2854, 64, 24)
    assert ds[ds.index(f"{drive}_0000000005_image_03")].intrinsics.fx == 70.0  # P_rect_03 for image_03
    frame = s.to_frame(sampler="dataset")
    assert np.array_equal(frame.sparse, s.sparse) and frame.aux["sampling"]["sampler"] == "dataset"
    # one split folder of the annotated tree works too (raw data found two levels up)
    assert len(open_dataset(tmp_path / "data_depth_annotated" / "val")) == 4


def test_official_trees_bad_input(tmp_path):
    _official_tree(tmp_path, raw="kitti_raw")
    drive = "2011_09_26_drive_0002_sync"
    (tmp_path / "data_depth_velodyne" / "val" / drive / "proj_depth" / "velodyne_raw" / "image_02"
     / "0000000006.png").unlink()
    with pytest.raises(DataError, match=r"0000000006\.png: has no matching velodyne_raw file"):
        open_dataset(tmp_path)
    other = tmp_path / "other"
    _official_tree(other, velodyne=False)
    (other / "raw" / drive[:10] / "calib_cam_to_cam.txt").write_text("P_rect_02: 1 2 3\n")
    with pytest.raises(DataError, match="P_rect_02 must hold 12 numbers"):
        open_dataset(other)[0]
    (other / "raw" / drive[:10] / "calib_cam_to_cam.txt").write_text(CAM_TO_CAM)
    with pytest.raises(DataError, match="--sampler dataset: .* has no sparse input"):
        open_dataset(other)[0].to_frame(sampler="dataset")


def test_calibration_bad_values_name_the_file_and_bom_or_indent_is_read(tmp_path):
    _dc_layout(tmp_path)
    calib = next((tmp_path / "intrinsics").iterdir())
    calib.write_text("nan 0 30.5 0 51.0 10.25 0 0 1\n")
    with pytest.raises(DataError, match=rf"{calib.name}: calibration must be 9 \(K\) or 12 \(P_rect\) finite decimal "
                                        "numbers, got 'nan'"):
        open_dataset(tmp_path)[0]
    tree = tmp_path / "tree"
    drive, _ = _official_tree(tree, velodyne=False, frames=("0000000005",), cameras=("02",))
    cam = tree / "raw" / drive[:10] / "calib_cam_to_cam.txt"
    cam.write_bytes(b"\xef\xbb\xbf" + "".join("  " + ln + "\n" for ln in CAM_TO_CAM.splitlines()).encode())
    assert open_dataset(tree)[0].intrinsics.fx == 72.15377  # a byte-order mark and indented lines: still KITTI's file
    cam.write_text(CAM_TO_CAM.replace("P_rect_02: 7.215377e+01", "P_rect_02: 0"))
    with pytest.raises(DataError, match=r"calib_cam_to_cam\.txt: P_rect_02 must be a camera matrix with finite "
                                        "numbers and positive focal lengths"):
        open_dataset(tree)  # at open: a broken calibration breaks every frame of the camera
