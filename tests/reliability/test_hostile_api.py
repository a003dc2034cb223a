"""The Python API with the array kinds a user really passes: torch tensors (with grad), PIL images, masked arrays,
nested lists, odd dtypes and layouts. Each is either the same result as the plain array or one UsageError/DataError
naming the argument (never a numpy/torch internal exception)."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from api_frame import GT, LIN, RGB, SP, H, K, W
from api_frame import U as _U
from PIL import Image

import depthkit
from depthkit.camera import Intrinsics
from depthkit.datasets import open_dataset
from depthkit.errors import DataError, UsageError
from depthkit.noise import apply_noise


def _depth(rgb=RGB, sparse=SP, k=K, **kw) -> np.ndarray:
    return depthkit.complete(rgb, sparse, k, LIN, **kw).depth


@pytest.fixture(scope="module")
def ref() -> np.ndarray:
    return _depth()


def test_array_likes_give_the_plain_arrays_result(ref) -> None:
    grad_rgb = torch.tensor(RGB / 255.0, requires_grad=True)  # was torch's "Can't call numpy() ... requires grad"
    grad_sp = torch.tensor(SP, requires_grad=True)
    assert np.array_equal(_depth(grad_rgb, grad_sp, torch.tensor(K.matrix, requires_grad=True)), ref)
    assert np.array_equal(_depth(Image.fromarray(RGB)), ref)  # was "got Image"
    assert np.array_equal(_depth(Image.fromarray(RGB).convert("RGBA")), ref)
    assert np.array_equal(_depth(RGB.tolist()), ref)  # int64 0..255: was "expected uint8 colour values"
    assert np.array_equal(_depth(RGB.astype(np.uint16) * 257), ref)  # as a 16-bit PNG is read
    grey = RGB[:, :, 1].copy()
    expanded = _depth(np.repeat(grey[:, :, None], 3, axis=2))
    for g in (grey, grey[:, :, None], Image.fromarray(grey)):  # as read_rgb expands a grey file
        assert np.array_equal(_depth(g), expanded)


def test_masked_samples_are_no_samples(ref) -> None:
    assert np.array_equal(_depth(sparse=np.ma.masked_equal(SP, 0)), ref)
    hidden = np.ma.array(SP.copy(), mask=np.zeros(SP.shape, bool))
    hidden.mask[0, 0] = True  # was used: np.asarray drops the mask
    without = SP.copy()
    without[0, 0] = 0
    assert np.array_equal(_depth(sparse=hidden), _depth(sparse=without))


def test_results_do_not_alias_the_inputs() -> None:
    rgb = RGB.copy()
    r = depthkit.complete(rgb, SP, K, LIN)
    r.frame.rgb[...] = 0  # was the caller's own array
    assert np.array_equal(rgb, RGB)


@pytest.mark.parametrize(("kw", "error", "match"), [
    ({"sparse": [[1, 2, 3.0], [1, 2]]}, UsageError, "^sparse: .* got a ragged nested list"),
    ({"rgb": [[[1, 2, 3]], [[1, 2]]]}, UsageError, "^rgb: .* got a ragged nested list"),
    ({"rgb": torch.from_numpy(RGB.copy()).permute(2, 0, 1)}, UsageError, "^rgb: expected channels last"),
    ({"rgb": RGB.astype(np.float32)}, DataError, "^rgb: float colour values must lie in 0..1, got 0..248"),
    ({"rgb": RGB.astype(np.int16) - 100}, DataError, "^rgb: integer colour values must lie in 0..255"),
    ({"rgb": np.zeros((0, 0, 3), np.uint8)}, UsageError, "^rgb: expected a non-empty"),
    ({"k": K.matrix.T}, DataError, r"^intrinsics: a 3x3 K must be .* \(a transposed K\?\)"),  # was cx = cy = 0
    ({"sparse": SP > 0}, UsageError, "^sparse: .* dtype bool"),
    ({"gt": GT > 2}, UsageError, "^gt: .* boolean"),  # was 0/1 metres
])
def test_wrong_kinds_are_one_error_naming_the_argument(kw, error, match) -> None:
    with pytest.raises(error, match=match):
        _depth(**kw)


def test_limits_accept_numpy_and_integral_float_values(ref) -> None:
    assert np.array_equal(_depth(max_pixels=1e7, max_depth=np.float32(100)), ref)  # were UsageErrors
    labelled = [{"stage": "segment", "plugin": "labels"}, {"stage": "predict", "plugin": "linear"}]
    r = depthkit.complete(RGB, SP, K, labelled, labels=_U > 15)  # a boolean mask: was "expected integer labels"
    assert r.labels is not None and set(np.unique(r.labels)) <= {0, 1}


def test_apply_noise_checks_its_arguments() -> None:
    expected = apply_noise(SP, "relative:0.1", seed=1)
    assert np.array_equal(apply_noise(torch.tensor(SP, requires_grad=True), "relative:0.1", seed=1), expected)
    assert np.array_equal(apply_noise(np.asfortranarray(SP), "relative:0.1", seed=1), expected)
    for sparse, error, match in (("x.png", UsageError, "^sparse: expected an H×W array"),  # was float('x.png')
                                 (None, UsageError, "^sparse: expected"), (np.array([object()]), DataError, "^sparse"),
                                 (np.where(SP > 0, np.nan, 0), DataError, "^sparse: contains 30 NaN"),
                                 (-SP, DataError, "^sparse: contains 30 negative"), (SP.ravel(), DataError, "^sparse")):
        with pytest.raises(error, match=match):
            apply_noise(sparse, "relative:0.1", seed=1)
    with pytest.raises(UsageError, match="^seed: expected an integer, got 'a'"):  # was int()'s ValueError
        apply_noise(SP, "relative:0.1", seed="a")
    with pytest.raises(UsageError, match="^info: expected a dict"):
        apply_noise(SP, "outliers:0.1", seed=1, info=[])
    by_k = apply_noise(SP, "parallax:0.1", seed=1, gt=GT, intrinsics=K)  # a K or a dict: was AttributeError 'fx'
    assert np.array_equal(apply_noise(SP, "parallax:0.1", seed=1, gt=GT, intrinsics=K.matrix), by_k)
    assert np.array_equal(apply_noise(SP, "parallax:0.1", seed=1, gt=GT, intrinsics=K.to_dict()), by_k)
    with pytest.raises(DataError, match="^gt: contains 768 NaN"):  # was an IndexError in parallax_samples
        apply_noise(SP, "parallax:0.1", seed=1, gt=np.full((H, W), np.nan), intrinsics=K)


def test_open_dataset_and_to_frame_argument_kinds(tmp_path) -> None:
    with pytest.raises(UsageError, match="^path: expected a dataset folder"):  # was pathlib's TypeError
        open_dataset(None)
    with pytest.raises(UsageError, match="^intrinsics: expected an Intrinsics, a dict"):
        open_dataset(tmp_path, intrinsics=5)
    with pytest.raises(DataError, match="^intrinsics: missing field"):  # a dict is read, not passed to Path()
        open_dataset(tmp_path, intrinsics={"fx": 1.0})
    from depthkit.datasets.base import Sample

    sample = Sample(name="f", rgb=RGB, gt=GT, intrinsics=K)
    for seed in ("a", None, 1.5):  # were int()'s ValueError/TypeError, or 1.5 taken as 1
        with pytest.raises(UsageError, match="^seed: expected an integer"):
            sample.to_frame(seed=seed)


@pytest.mark.parametrize(("kw", "match"), [
    ({"sampling": [1]}, "^sampling: expected a dict"),  # was "'list' object is not a mapping"
    ({"poses": 3}, "^poses: expected 'dataset' or 'estimate' or a trajectory file path, got int"),  # pathlib's
    ({"settings": {"voxel": 0.1}}, "^settings: expected a FusionSettings"),  # was AttributeError 'check'
    ({"odometry": {"x": 1}}, "^odometry: expected an OdometrySettings"),
    ({"out_dir": 5}, "^out_dir: expected a folder path"),
])
def test_fuse_argument_kinds(tmp_path, kw, match) -> None:
    with pytest.raises(UsageError, match=match):
        depthkit.fuse(LIN, tmp_path, **kw)


def test_fusion_settings_refuse_text() -> None:
    from depthkit.fusion.scene import FusionSettings

    with pytest.raises(UsageError, match="^--voxel: expected a number of metres, got 'a'"):  # was isfinite's TypeError
        FusionSettings(voxel="a").check()


def test_save_argument_kinds(tmp_path) -> None:
    r = depthkit.complete(RGB, SP, K, LIN, predict={"robust": np.array(False)})  # a 0-d array: was refused
    with pytest.raises(UsageError, match="^output folder: expected a folder path"):  # was os.fspath's TypeError
        r.save(5)
    with pytest.raises(UsageError, match="^save: unknown keyword argument 'depth_png_scalee'"):  # was a TypeError
        r.save(tmp_path / "o", depth_png_scalee=3)
    with pytest.raises(UsageError, match="^color_max: expected a positive number of metres, got 'a'"):
        r.save(tmp_path / "o", color_max="a")  # the keyword, not the CLI's --color-max
    with pytest.raises(DataError, match=r"every depth \(up to .* m\) rounds to 0 .*; pass depth_png_scale=1000 \(mm"):
        r.save(tmp_path / "o", depth_png_scale=1e-9)
    assert not (tmp_path / "o").exists()


def test_numpy_scalars_in_intrinsics_and_buffers(ref) -> None:
    import json

    k = Intrinsics(np.float32(40), np.float64(40), 15.5, 11.5, np.int64(W), H)  # was "expected a finite number"
    assert type(k.fx) is float and type(k.width) is int and json.loads(json.dumps(k.to_dict()))["fx"] == 40
    assert k == K
    assert np.array_equal(_depth(memoryview(RGB), memoryview(SP)), ref)  # was "got memoryview"


def test_gt_scale_is_named_as_the_argument(tmp_path) -> None:
    from depthkit.io.images import write_depth_png

    write_depth_png(tmp_path / "gt.png", GT)
    with pytest.raises(UsageError, match="^gt_scale: expected a depth scale"):  # was named --sparse-scale
        _depth(gt=tmp_path / "gt.png", gt_scale="x")
