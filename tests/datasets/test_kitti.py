"""KITTI depth-completion folders (depthkit.datasets.kitti): the real annotated frames and a tiny DC layout."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from depthkit.camera import Intrinsics
from depthkit.datasets import open_dataset
from depthkit.errors import DataError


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
    with pytest.raises(DataError, match="protocol 'ma'"):
        open_dataset(tmp_path, protocol="ma")
