"""Open3D's reconstruction-dataset layout (color/, depth/, camera_intrinsic.json), declared depth scales, sparse/."""
from __future__ import annotations

import json

import cv2
import numpy as np
import open3d as o3d
import pytest

from depthkit.camera import Intrinsics
from depthkit.datasets import open_dataset
from depthkit.datasets.base import detect_layout
from depthkit.errors import DataError


def test_open3d_layout_on_real_tum_frames(tmp_path, tum_frames_dir):
    """The real TUM frames laid out as Open3D's reconstruction system reads them; depth matches Open3D's own RGBD
    reading."""
    src = tum_frames_dir
    root = tmp_path / "o3d"
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    for i, stem in enumerate(("slambook2_ch7_1", "slambook2_ch7_2")):  # both freiburg2 (K from the data's notes)
        (root / "color" / f"{i:06d}.png").symlink_to(src / "rgb" / f"{stem}.png")
        (root / "depth" / f"{i:06d}.png").symlink_to(src / "depth" / f"{stem}.png")
    o3d.io.write_pinhole_camera_intrinsic(str(root / "camera_intrinsic.json"),
                                          o3d.camera.PinholeCameraIntrinsic(640, 480, 520.9, 521.0, 325.1, 249.7))
    (root / "config.json").write_text(json.dumps({"name": "tum copy", "depth_scale": 5000.0, "depth_max": 3.0}))
    assert detect_layout(root) == "open3d"
    ds = open_dataset(root)
    assert ds.kind == "open3d" and ds.names == ["000000", "000001"]
    s = ds[1]
    assert s.intrinsics == Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480)
    assert s.depth_png_scale == 5000.0 and s.dataset == "open3d"
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.io.read_image(str(root / "color" / "000001.png")), o3d.io.read_image(str(root / "depth" / "000001.png")),
        depth_scale=5000.0, depth_trunc=1e6, convert_rgb_to_intensity=False)
    assert np.allclose(np.asarray(rgbd.depth), s.gt, atol=1e-6)
    assert np.array_equal(np.asarray(rgbd.color), s.rgb)


def _o3d_layout(root, color_stems=("00000", "00001"), depth_stems=("00000", "00001"), intrinsic=None):
    rng = np.random.default_rng(0)
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    for s in color_stems:
        cv2.imwrite(str(root / "color" / f"{s}.jpg"), rng.integers(0, 255, (12, 16, 3), dtype=np.uint8))
    for s in depth_stems:
        cv2.imwrite(str(root / "depth" / f"{s}.png"), np.full((12, 16), 1500, np.uint16))
    data = intrinsic or {"width": 16, "height": 12, "intrinsic_matrix": [20.0, 0, 0, 0, 20.0, 0, 7.5, 5.5, 1]}
    (root / "camera_intrinsic.json").write_text(json.dumps(data))
    return root


def test_open3d_layout_default_scale_and_pairing_in_order(tmp_path):
    ds = open_dataset(_o3d_layout(tmp_path / "a"))
    assert np.allclose(ds[0].gt, 1.5) and ds[0].depth_png_scale == 1000.0  # Open3D's default depth_scale
    # Open3D pairs color/ and depth/ by sorted order when the names differ (e.g. frame-000001.color.jpg)
    ds = open_dataset(_o3d_layout(tmp_path / "b", color_stems=("c1", "c2"), depth_stems=("d1", "d2")))
    assert ds.names == ["c1", "c2"] and np.allclose(ds[1].gt, 1.5)


def test_camera_intrinsic_of_the_wrong_shape(tmp_path):
    root = _o3d_layout(tmp_path,
                       intrinsic={"width": 16, "height": 12,
                                  "intrinsic_matrix": [[20, 0, 7.5], [0, 20, 5.5], [0, 0, 1]]})
    with pytest.raises(DataError,
                       match=r"camera_intrinsic\.json: intrinsic_matrix must be a flat list of 9 numbers") as err:
        open_dataset(root)
    assert "\n" not in str(err.value)


def test_frame_folder_without_depth_scale_names_the_file_and_key(tmp_path):
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    cv2.imwrite(str(tmp_path / "rgb" / "a.png"), np.zeros((4, 4, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "depth" / "a.png"), np.full((4, 4), 1000, np.uint16))
    (tmp_path / "intrinsics.json").write_text(json.dumps({"fx": 4.0, "fy": 4.0, "cx": 2.0, "cy": 2.0, "width": 4,
                                                          "height": 4}))
    with pytest.raises(DataError, match=r"intrinsics\.json: no 'depth_scale' key"):
        open_dataset(tmp_path)


def test_sparse_folder_is_the_dataset_sampler(tmp_path):
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    (tmp_path / "sparse").mkdir()
    cv2.imwrite(str(tmp_path / "rgb" / "a.png"), np.zeros((8, 10, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "depth" / "a.png"), np.full((8, 10), 2000, np.uint16))
    (tmp_path / "sparse" / "a.csv").write_text("u,v,depth\n1,2,1.9\n7,5,2.1\n")
    (tmp_path / "intrinsics.json").write_text(json.dumps({"fx": 9.0, "fy": 9.0, "cx": 4.5, "cy": 3.5, "width": 10,
                                                          "height": 8,
                                                         "depth_scale": 1000}))
    s = open_dataset(tmp_path)[0]
    assert s.sparse[2, 1] == pytest.approx(1.9) and int(np.count_nonzero(s.sparse)) == 2
    frame = s.to_frame(sampler="dataset")
    assert np.array_equal(frame.sparse, s.sparse)
    (tmp_path / "sparse" / "a.csv").unlink()
    with pytest.raises(DataError, match="has no sparse file for frame 'a'"):
        open_dataset(tmp_path)


def test_real_frame_folders_carry_their_png_convention(nyu_dir, tum_frames_dir):
    nyu, tum = open_dataset(nyu_dir, limit=1)[0], open_dataset(tum_frames_dir, limit=1)[0]
    assert (nyu.dataset, nyu.depth_png_scale) == ("nyu", 1000.0)
    assert (tum.dataset, tum.depth_png_scale) == ("folder", 5000.0)
