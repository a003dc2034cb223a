"""The Ma et al. NYU transform and the centre crop (depthkit.datasets.transforms)."""
from __future__ import annotations

import numpy as np
import pytest

from depthkit.camera import Intrinsics
from depthkit.datasets.nyu_h5 import NYU_INTRINSICS
from depthkit.datasets.transforms import apply_protocol, center_crop, ma_intrinsics, ma_nyu_transform
from depthkit.errors import DataError


def _frame(w=640, h=480):
    v, u = np.mgrid[0:h, 0:w]
    rgb = np.stack([u % 256, v % 256, (u + v) % 256], axis=-1).astype(np.uint8)
    depth = (1.0 + u * 1e-3 + v * 1e-2).astype(np.float32)
    labels = (u // 100 + 10 * (v // 100)).astype(np.int32)
    return rgb, depth, labels


def test_ma_transform_pixels_and_size():
    rgb, depth, labels = _frame()
    r, d, lab, k = ma_nyu_transform(rgb, depth, labels, NYU_INTRINSICS)
    assert r.shape == (228, 304, 3) and d.shape == lab.shape == (228, 304)
    rows, cols = np.mgrid[0:228, 0:304]
    src_v, src_u = 2 * (rows + 6) + 1, 2 * (cols + 8) + 1  # nearest ×0.5 (PIL: 2x+1), crop at x=8, y=6
    assert np.array_equal(d, depth[src_v, src_u]) and np.array_equal(lab, labels[src_v, src_u])
    assert np.array_equal(r, rgb[src_v, src_u])
    assert lab.dtype == np.int32 and (k.width, k.height) == (304, 228)


def test_ma_intrinsics_match_the_published_values():
    """Simple ×0.5 then minus the crop offset: the published fx 259.429, fy 259.735, cx 154.791, cy 120.868."""
    k = ma_intrinsics(NYU_INTRINSICS)
    assert k.fx == pytest.approx(NYU_INTRINSICS.fx / 2) and k.fy == pytest.approx(NYU_INTRINSICS.fy / 2)
    assert k.cx == pytest.approx(NYU_INTRINSICS.cx / 2 - 8) and k.cy == pytest.approx(NYU_INTRINSICS.cy / 2 - 6)
    assert (round(k.fx, 3), round(k.fy, 3), round(k.cx, 3), round(k.cy, 3)) == (259.429, 259.735, 154.791, 120.868)
    exact = NYU_INTRINSICS.scaled(0.5).cropped(8, 6, 304, 228)  # the half-pixel-exact variant differs by 0.25 px
    assert k.cx - exact.cx == pytest.approx(0.25)


def test_eval_intrinsics_override_is_used():
    rgb, depth, labels = _frame()
    given = Intrinsics(250.0, 251.0, 150.0, 110.0, 304, 228)
    assert ma_nyu_transform(rgb, depth, None, NYU_INTRINSICS, given)[3] == given


def test_ma_transform_refuses_other_sizes():
    rgb, depth, labels = _frame(320, 240)
    with pytest.raises(DataError, match="640x480"):
        ma_nyu_transform(rgb, depth, labels, Intrinsics(200.0, 200.0, 160.0, 120.0, 320, 240))


def test_center_crop_shifts_the_principal_point():
    rgb, depth, labels = _frame(320, 240)
    k = Intrinsics(200.0, 200.0, 160.0, 120.0, 320, 240)
    r, d, lab, kc = center_crop(rgb, depth, labels, k, 304, 228)
    assert np.array_equal(d, depth[6:234, 8:312]) and r.shape == (228, 304, 3)
    assert (kc.cx, kc.cy, kc.fx) == (152.0, 114.0, 200.0)


def test_apply_protocol_rules():
    rgb, depth, labels = _frame(320, 240)
    k = Intrinsics(200.0, 200.0, 160.0, 120.0, 320, 240)
    assert apply_protocol("auto", False, rgb, depth, labels, k)[0].shape == (240, 320, 3)
    assert apply_protocol("none", True, rgb, depth, labels, k)[0].shape == (240, 320, 3)
    assert apply_protocol("auto", True, rgb, depth, labels, k)[0].shape == (228, 304, 3)
    odd = _frame(100, 80)
    k_odd = Intrinsics(90.0, 90.0, 50.0, 40.0, 100, 80)
    assert apply_protocol("auto", True, *odd, k_odd)[0].shape == (80, 100, 3)
    with pytest.raises(DataError, match="100x80"):
        apply_protocol("ma", True, *odd, k_odd)
