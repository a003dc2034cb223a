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
