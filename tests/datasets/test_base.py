"""open_dataset's layout detection, its one-line errors, sample_seed and the lazy Dataset."""
from __future__ import annotations

import zlib

import numpy as np
import pytest

from depthkit.camera import Intrinsics
from depthkit.datasets import Dataset, Sample, open_dataset, sample_seed
from depthkit.errors import DataError, UsageError


def _one_line(err) -> str:
    msg = str(err.value)
    assert "\n" not in msg
    return msg


def test_missing_folder(tmp_path):
    with pytest.raises(DataError) as err:
        open_dataset(tmp_path / "nope")
    assert str(tmp_path / "nope") in _one_line(err)


def test_unknown_layout_names_folder_and_expectations(tmp_path):
    (tmp_path / "images").mkdir()
    with pytest.raises(DataError) as err:
        open_dataset(tmp_path)
    msg = _one_line(err)
    assert str(tmp_path) in msg
    for expected in ("rgb/", "depth/", ".h5", "groundtruth/"):
        assert expected in msg


def test_rgb_without_depth_is_not_a_dataset(tmp_path):
    (tmp_path / "rgb").mkdir()
    with pytest.raises(DataError, match="not a dataset folder"):
        open_dataset(tmp_path)


def test_a_file_that_is_not_h5(tmp_path):
    path = tmp_path / "frames.txt"
    path.write_text("x")
    with pytest.raises(DataError) as err:
        open_dataset(path)
    assert str(path) in _one_line(err)


def test_bad_protocol_and_limit(tmp_path):
    with pytest.raises(UsageError, match="protocol"):
        open_dataset(tmp_path, protocol="nyu")
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    (tmp_path / "intrinsics.json").write_text('{"fx": 1, "fy": 1, "cx": 1, "cy": 1, "width": 2, "height": 2, '
                                              '"depth_scale": 1000}')
    with pytest.raises(UsageError, match="limit"):
        open_dataset(tmp_path, limit=0)


def test_sample_seed_mixes_crc32_of_the_name_with_the_seed():
    expected = int(np.random.SeedSequence([zlib.crc32(b"0001"), 7]).generate_state(1)[0])
    assert sample_seed(7, "0001") == expected == sample_seed(7, "0001")
    assert 0 <= sample_seed(-1, "x") < 2**32
    assert len({sample_seed(s, n) for s in range(3) for n in ("a", "b", "c")}) == 9


def _toy_dataset(n=5, loads=None):
    k = Intrinsics(10.0, 10.0, 2.0, 2.0, 4, 4)

    class Rec:
        def __init__(self, i):
            self.name, self.scene = f"f{i}", "even" if i % 2 == 0 else "odd"

    def load(rec):
        if loads is not None:
            loads.append(rec.name)
        return Sample(rec.name, np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32), k, scene=rec.scene)

    return Dataset("/toy", "toy", [Rec(i) for i in range(n)], load)


def test_dataset_is_lazy_and_sequence_like():
    loads: list[str] = []
    ds = _toy_dataset(5, loads)
    assert len(ds) == 5 and ds.names == [f"f{i}" for i in range(5)] and loads == []
    assert ds[-1].name == "f4" and loads == ["f4"]
    sub = ds[1:4]
    assert isinstance(sub, Dataset) and sub.names == ["f1", "f2", "f3"]
    assert ds.by_scene(["even"]).names == ["f0", "f2", "f4"]
    assert [s.name for s in ds.subset([3, 0])] == ["f3", "f0"]
    assert ds.index("f2") == 2
    with pytest.raises(IndexError):
        ds[5]
    with pytest.raises(DataError, match="no frame"):
        ds.index("zz")


def test_to_frame_rejects_bad_sample_counts():
    s = _toy_dataset(1)[0]
    with pytest.raises(UsageError):
        s.to_frame(samples=2.5)
    with pytest.raises(DataError, match="16 valid"):
        s.to_frame(samples=17)
    assert (s.to_frame(samples=16).sparse > 0).sum() == 16


def test_more_random_samples_than_pixels_is_refused_before_any_work():
    from depthkit.datasets.base import check_sampler_input

    ds = _toy_dataset(2)  # 4x4 frames
    with pytest.raises(UsageError, match=r"--samples 17: more than the 4x4 = 16 pixels of a frame \(f0"):
        check_sampler_input(ds, {"sampler": "random", "samples": 17})
    with pytest.raises(UsageError, match="keypoints samples"):
        check_sampler_input(ds, {"sampler": "keypoints", "samples": 10**20})
    check_sampler_input(ds, {"sampler": "random", "samples": 16})
    check_sampler_input(ds, {"sampler": "lidar", "samples": 10**6})  # lidar and dataset only cap: any count


def test_two_frames_with_one_name_are_refused():
    from depthkit.datasets.base import check_unique_names

    toy = _toy_dataset(2)
    toy._records[1].name = "f0"
    with pytest.raises(DataError, match="two frames are named 'f0' .frame 0 and frame 1."):
        check_unique_names(toy)


def test_a_sub_folder_of_a_dataset_names_the_dataset(tmp_path):
    for d in ("rgb", "depth"):
        (tmp_path / "ds" / d).mkdir(parents=True)
    with pytest.raises(DataError, match=r"ds/rgb: not a dataset but a folder inside the frame folder .*ds; "
                                        "give that folder"):
        open_dataset(tmp_path / "ds" / "rgb")


def test_frames_above_max_pixels_are_refused_before_any_work():
    from depthkit.datasets.base import check_frame_size

    ds = _toy_dataset(2)  # 4x4 frames
    check_frame_size(ds, 16)
    with pytest.raises(DataError, match=r"f0: the frames are 4x4 = 1.6e-05 megapixels, above --max-pixels 15 .*pass "
                                        r"--max-pixels 16"):
        check_frame_size(ds, 15)


def test_a_file_of_a_dataset_or_a_quoted_tilde(tmp_path):
    for d in ("rgb", "depth"):
        (tmp_path / "ds" / d).mkdir(parents=True)
    (tmp_path / "ds" / "intrinsics.json").write_text("{}")
    with pytest.raises(DataError, match=r"intrinsics\.json: not a dataset but a file inside the frame folder"):
        open_dataset(tmp_path / "ds" / "intrinsics.json")
    with pytest.raises(DataError, match=r"a '~' in quotes is not your home folder"):
        open_dataset(tmp_path / "~" / "data")
