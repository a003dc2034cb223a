"""Ma et al.'s NYU .h5 files (depthkit.datasets.nyu_h5), on tiny files written with h5py."""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from depthkit.datasets import open_dataset
from depthkit.datasets.nyu_h5 import NYU_INTRINSICS
from depthkit.datasets.transforms import ma_intrinsics
from depthkit.errors import DataError


def _write(path, seed=0, depth=None):
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    with h5py.File(path, "w") as fh:
        fh["rgb"] = rng.integers(0, 256, (3, 480, 640), dtype=np.uint8)
        fh["depth"] = rng.uniform(0.5, 8.0, (480, 640)).astype(np.float32) if depth is None else depth
    return path


@pytest.fixture
def h5_root(tmp_path):
    _write(tmp_path / "train" / "kitchen_0001" / "00001.h5", 0)
    _write(tmp_path / "train" / "office_0002" / "00001.h5", 1)
    _write(tmp_path / "val" / "official" / "00001.h5", 2)
    return tmp_path


def test_folder_of_h5_names_scenes_and_protocol(h5_root):
    ds = open_dataset(h5_root)
    assert ds.kind == "nyu_h5"
    assert ds.names == ["train_kitchen_0001_00001", "train_office_0002_00001", "val_official_00001"]
    assert ds.scenes == ["kitchen_0001", "office_0002", "official"]
    s = ds[0]
    assert s.rgb.shape == (228, 304, 3) and s.rgb.dtype == np.uint8 and s.gt.dtype == np.float32
    assert s.intrinsics == ma_intrinsics(NYU_INTRINSICS)
    with h5py.File(h5_root / "train" / "kitchen_0001" / "00001.h5", "r") as fh:
        rgb = np.transpose(np.asarray(fh["rgb"]), (1, 2, 0))
        depth = np.asarray(fh["depth"])
    assert np.array_equal(s.gt, depth[13:469:2, 17:625:2])
    assert np.array_equal(s.rgb, rgb[13:469:2, 17:625:2])
    assert s.to_frame(100, 0).sparse.astype(bool).sum() == 100


def test_one_file_without_protocol(h5_root):
    ds = open_dataset(h5_root / "val" / "official" / "00001.h5", protocol="none")
    assert ds.names == ["00001"] and ds.scenes == [None]
    s = ds[0]
    assert s.rgb.shape == (480, 640, 3) and s.intrinsics == NYU_INTRINSICS


def test_nan_depth_becomes_invalid(tmp_path):
    depth = np.full((480, 640), 2.0, np.float32)
    depth[:10] = np.nan
    _write(tmp_path / "a.h5", depth=depth)
    gt = open_dataset(tmp_path, protocol="none")[0].gt
    assert np.all(gt[:10] == 0) and np.all(gt[10:] == 2.0)


def test_bad_h5_files(tmp_path):
    with h5py.File(tmp_path / "x.h5", "w") as fh:
        fh["rgb"] = np.zeros((3, 480, 640), np.uint8)
    ds = open_dataset(tmp_path)
    with pytest.raises(DataError, match="x.h5.*depth"):
        ds[0]
    (tmp_path / "x.h5").write_bytes(b"not hdf5")
    with pytest.raises(DataError, match="x.h5"):
        open_dataset(tmp_path)[0]


def test_depth_not_in_metres_is_refused(tmp_path):
    millimetres = (np.full((480, 640), 2500)).astype(np.uint16)
    with pytest.raises(DataError, match=r"x\.h5: depth must be float metres .* got uint16"):
        open_dataset(_write(tmp_path / "x.h5", depth=millimetres))[0]
    with pytest.raises(DataError, match=r"y\.h5: depth 2500 m at pixel .* above 1000 m"):
        open_dataset(_write(tmp_path / "y.h5", depth=millimetres.astype(np.float32)))[0]


def test_file_names_that_flatten_to_one_frame_name_and_a_bounded_search(tmp_path):
    for rel in ("a_b/c.h5", "a/b_c.h5"):  # both would be frame a_b_c: one frame's outputs would replace the other's
        (tmp_path / "clash" / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "clash" / rel).write_bytes(b"")  # opening reads no file
    with pytest.raises(DataError, match=r"two frames are named 'a_b_c' .*b_c\.h5 and .*c\.h5"):
        open_dataset(tmp_path / "clash")
    root = tmp_path / "tree"
    (root / "1" / "2" / "3" / "4" / "5").mkdir(parents=True)
    for rel in ("1/2/3/4/x.h5", "1/2/3/4/5/too_deep.h5", ".hidden/y.h5"):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(b"")
    (root / "1" / "loop").symlink_to("..")  # followed once, not round and round
    assert open_dataset(root).names == ["1_2_3_4_x"]
