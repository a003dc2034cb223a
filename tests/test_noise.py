"""depthkit.noise: each model's statistics, parsing, seeding, and the parallax bleed."""
from __future__ import annotations

import numpy as np
import pytest

from depthkit.camera import Intrinsics
from depthkit.errors import UsageError
from depthkit.noise import OUTLIER_FACTORS, apply_noise, hidden_layer, parse_noise


def _samples(n: int = 20000, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    sp = np.zeros((200, 200), np.float32)
    idx = rng.choice(sp.size, n, replace=False)
    sp.flat[idx] = rng.uniform(1.0, 8.0, n)
    return sp


def test_relative_noise_has_the_asked_relative_spread():
    sp = _samples()
    out = apply_noise(sp, "relative:0.05", seed=0)
    m = sp > 0
    r = out[m] / sp[m] - 1.0
    assert abs(r.mean()) < 0.002 and abs(r.std() - 0.05) < 0.002
    assert np.array_equal(out > 0, m)  # no sample appears or disappears


def test_stereo_noise_grows_with_depth_squared():
    sp = _samples()
    out = apply_noise(sp, "stereo:0.01", seed=0)
    m = sp > 0
    d, e = sp[m], (out[m] - sp[m])
    for lo, hi in ((1.0, 2.0), (6.0, 8.0)):
        sel = (d >= lo) & (d < hi)
        expected = 0.01 * np.sqrt(np.mean(d[sel] ** 4))  # σ = c·d² over the band
        assert abs(e[sel].std() / expected - 1.0) < 0.05


def test_outliers_hit_the_asked_share_with_the_documented_factors():
    sp = _samples(1000)
    info: dict = {}
    out = apply_noise(sp, "outliers:0.1", seed=3, info=info)
    bad = info["outliers"]
    assert bad.sum() == 100 and np.all(sp[bad] > 0)
    factors = np.round((out[bad].astype(np.float64) / sp[bad]), 3)
    assert set(factors.tolist()) == set(OUTLIER_FACTORS)
    assert np.array_equal(out[~bad], sp[~bad])  # the others are untouched
    # at least one outlier, however few samples
    tiny = np.zeros((5, 5), np.float32)
    tiny[2, 2], tiny[0, 0] = 2.0, 3.0
    info = {}
    apply_noise(tiny, "outliers:0.01", seed=0, info=info)
    assert info["outliers"].sum() == 1


def test_quantize_rounds_to_the_step():
    sp = _samples(500)
    out = apply_noise(sp, "quantize:0.05", seed=0)
    m = sp > 0
    assert np.allclose(out[m] / 0.05, np.round(out[m] / 0.05), atol=1e-3)
    assert np.abs(out[m] - sp[m]).max() <= 0.025 + 1e-5


def test_models_compose_in_order_and_are_seeded():
    sp = _samples(2000)
    a = apply_noise(sp, "relative:0.02,outliers:0.05", seed=7)
    b = apply_noise(sp, "relative:0.02,outliers:0.05", seed=7)
    c = apply_noise(sp, "relative:0.02,outliers:0.05", seed=8)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # adding a model at the end leaves the draws of the earlier ones alone
    rel = apply_noise(sp, "relative:0.02", seed=7)
    info: dict = {}
    both = apply_noise(sp, "relative:0.02,outliers:0.05", seed=7, info=info)
    assert np.array_equal(both[~info["outliers"]], rel[~info["outliers"]])


def test_parse_gives_one_line_errors_and_a_canonical_text():
    assert parse_noise("Relative:0.050, outliers:0.1").text == "relative:0.05,outliers:0.1"
    assert parse_noise("outliers").text == "outliers:0.05"
    assert not parse_noise("none") and not parse_noise("")
    for bad, needle in (("foo:1", "unknown model 'foo'"), ("relative:-0.1", "expected a number ≥ 0"),
                        ("relative:nan", "must be numbers, got 'nan'"), ("outliers:1", "fraction in [0, 1)"),
                        ("quantize:0", "number > 0"), ("relative:a", "must be numbers"),
                        ("relative:0.1:2", "takes 0 or 1 parameter"), ("relative:0.1,,outliers", "empty model")):
        with pytest.raises(UsageError) as err:
            parse_noise(bad)
        assert needle in str(err.value) and "\n" not in str(err.value)


def test_parallax_bleeds_background_onto_the_foreground_beside_an_edge():
    # a box 2 m away in front of a wall 6 m away; a sensor 0.3 m above the camera
    h, w = 120, 160
    gt = np.full((h, w), 6.0, np.float32)
    gt[40:80, 50:110] = 2.0
    k = Intrinsics(100.0, 100.0, w / 2 - 0.5, h / 2 - 0.5, w, h)
    sp = np.zeros_like(gt)
    sp[::3, ::3] = gt[::3, ::3]
    assert hidden_layer(gt)[41, 80] == pytest.approx(6.0)  # the wall continued under the box's edge
    out = apply_noise(sp, "parallax:0.3", seed=0, gt=gt, intrinsics=k)
    box = np.zeros((h, w), bool)
    box[40:80, 50:110] = True
    bled = box & (out > 0) & (out > 4.0)  # wall depth on box pixels
    assert bled.sum() > 5
    rows = np.nonzero(bled)[0]
    assert rows.min() >= 40 and rows.max() < 52  # along the box's top edge: the sensor looks over it
    # away from the edges every return is where the camera sees it, at its depth
    inner = np.zeros_like(box)
    inner[55:75, 60:100] = True
    assert np.allclose(out[inner & (out > 0)], 2.0)
    with pytest.raises(UsageError, match="parallax: needs the dense ground truth"):
        apply_noise(sp, "parallax:0.3", seed=0)


@pytest.mark.parametrize("spec,needle", [
    ("relative:1e300", "at most 10"), ("stereo:1e300", "at most 10"), ("quantize:1e300", "from 1e-06 to 100"),
    ("quantize:1e-320", "number > 0"), (",".join(["relative:0.01"] * 33), "33 models, at most 32"),
])
def test_parameters_past_their_bounds_are_refused(spec, needle):
    """1e300 turned every sample into inf (refused later as 'sparse: contains NaN'); 1e-320 divided into inf."""
    with pytest.raises(UsageError, match=needle):
        parse_noise(spec)
    assert parse_noise("relative:10,stereo:10,quantize:100,quantize:1e-6").text
