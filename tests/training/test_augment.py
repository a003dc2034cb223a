"""Augmentation consistency: geometry is shared by every array and depths are divided by s."""
from __future__ import annotations

import numpy as np
import pytest

from depthkit.training.augment import AugmentConfig, augment


def _scene(h=60, w=80):
    gt = np.full((h, w), 3.0, np.float32)
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[20:30, 30:40] = (255, 0, 0)  # a red square on a 2 m box
    gt[20:30, 30:40] = 2.0
    edges = np.zeros((h, w), bool)
    edges[20:30, 30] = edges[20:30, 39] = True
    sparse = np.zeros((h, w), np.float32)
    sparse[25, 35] = 2.0  # a known point inside the box
    sparse[5, 5] = 3.0
    return rgb, gt, edges, sparse


@pytest.mark.parametrize("seed", range(6))
def test_known_point_keeps_its_depth_divided_by_s(seed):
    rgb, gt, edges, sparse = _scene()
    out = augment(rgb, gt, (64, 48), np.random.default_rng(seed), AugmentConfig(brightness=0, contrast=0, saturation=0),
                  edges=edges, sparse=sparse)
    assert 1.0 <= out.scale <= 1.5 and abs(out.angle_deg) <= 5
    u, v = np.rint(out.matrix @ np.array([35.0, 25.0, 1.0])).astype(int)
    assert out.sparse[v, u] == pytest.approx(2.0 / out.scale)
    assert out.gt[v, u] == pytest.approx(2.0 / out.scale)           # same place in the ground truth
    assert tuple(out.rgb[v, u]) == (255, 0, 0)                       # and in the RGB
    valid = out.gt[out.gt > 0]
    assert set(np.round(valid * out.scale, 5)) <= {2.0, 3.0}         # every depth divided by the same s
    assert out.edges.shape == (48, 64) and out.edges.any()
    assert np.count_nonzero(out.sparse) <= 2


def test_flip_happens_about_half_the_time_and_mirrors():
    rgb, gt, edges, sparse = _scene()
    flips = [augment(rgb, gt, (64, 48), np.random.default_rng(s)).flip for s in range(200)]
    assert 70 < sum(flips) < 130
    cfg = AugmentConfig(scale=(1.0, 1.0), rotation_deg=0, brightness=0, contrast=0, saturation=0, flip_p=1.0)
    out = augment(rgb, gt, (80, 60), np.random.default_rng(0), cfg)
    assert np.array_equal(out.gt, gt[:, ::-1])
    assert np.array_equal(out.rgb, rgb[:, ::-1])


def test_colour_jitter_changes_colour_not_geometry():
    rgb, gt, _, _ = _scene()
    rgb = rgb + 60
    cfg = AugmentConfig(scale=(1.0, 1.0), rotation_deg=0, flip_p=0.0)
    out = augment(rgb, gt, (80, 60), np.random.default_rng(3), cfg)
    assert np.array_equal(out.gt, gt)
    assert not np.array_equal(out.rgb, rgb)


def test_disabled_is_a_centre_crop_and_repeats():
    rgb, gt, _, _ = _scene()
    out = augment(rgb, gt, (64, 48), np.random.default_rng(0), AugmentConfig(enabled=False))
    assert np.array_equal(out.gt, gt[6:54, 8:72])
    a = augment(rgb, gt, (64, 48), np.random.default_rng(7))
    b = augment(rgb, gt, (64, 48), np.random.default_rng(7))
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.gt, b.gt)
