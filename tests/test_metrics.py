from __future__ import annotations

import numpy as np
import pytest

from depthkit.errors import DataError
from depthkit.metrics import (
    PooledMetrics,
    compute_metrics,
    interpolate_background,
    kitti_markdown,
    kitti_metrics,
    mean_kitti,
    mean_metrics,
)


def test_hand_computed_example() -> None:
    gt = np.array([[1.0, 2.0], [4.0, 0.0]])      # the 0 pixel is invalid and ignored
    pred = np.array([[1.5, 2.0], [3.0, 9.0]])
    m = compute_metrics(pred, gt)
    # errors 0.5, 0, 1 over 3 valid pixels
    assert m["mae"] == pytest.approx(0.5)
    assert m["rmse"] == pytest.approx(np.sqrt((0.25 + 0 + 1) / 3))
    assert m["rel"] == pytest.approx((0.5 / 1 + 0 + 1 / 4) / 3)
    # ratios 1.5, 1, 1.333: δ1 counts < 1.25 -> 1/3; δ2 (<1.5625) -> 1
    assert m["delta1"] == pytest.approx(1 / 3)
    assert m["delta2"] == pytest.approx(1.0)
    assert m["imae"] == pytest.approx(1000 * (abs(1 / 1.5 - 1) + 0 + abs(1 / 3 - 1 / 4)) / 3)


def test_pooled_versus_per_image_mean() -> None:
    gt_a, pred_a = np.ones((1, 1)), np.full((1, 1), 2.0)          # 1 pixel, error 1
    gt_b, pred_b = np.ones((1, 3)), np.ones((1, 3))               # 3 pixels, error 0
    pool = PooledMetrics()
    pool.add(pred_a, gt_a)
    pool.add(pred_b, gt_b)
    assert pool.result()["mae"] == pytest.approx(0.25)
    assert mean_metrics([compute_metrics(pred_a, gt_a), compute_metrics(pred_b, gt_b)])["mae"] == pytest.approx(0.5)


def test_errors() -> None:
    with pytest.raises(DataError, match="no valid ground-truth"):
        compute_metrics(np.ones((2, 2)), np.zeros((2, 2)))
    with pytest.raises(DataError, match="does not match"):
        compute_metrics(np.ones((2, 2)), np.ones((3, 2)))


# -- the KITTI devkit metrics ---------------------------------------------------------------------


def test_kitti_devkit_metrics_hand_computed() -> None:
    gt = np.array([[10.0, 20.0], [40.0, 0.0]])     # the 0 pixel has no ground truth
    pred = np.array([[12.0, 20.0], [32.0, 7.0]])
    m = kitti_metrics(pred, gt)
    # errors 2, 0, 8 m over 3 pixels
    assert m["mae_mm"] == pytest.approx(1000 * 10 / 3)
    assert m["rmse_mm"] == pytest.approx(1000 * np.sqrt((4 + 0 + 64) / 3))
    inv = [abs(1 / 10 - 1 / 12), 0.0, abs(1 / 40 - 1 / 32)]   # 1/m
    assert m["imae_1km"] == pytest.approx(1000 * sum(inv) / 3)
    assert m["irmse_1km"] == pytest.approx(1000 * np.sqrt(sum(x * x for x in inv) / 3))
    d = [np.log(10 / 12), 0.0, np.log(40 / 32)]            # log(gt) - log(pred)
    assert m["log_rmse"] == pytest.approx(np.sqrt(sum(x * x for x in d) / 3))
    assert m["silog"] == pytest.approx(100 * np.sqrt(sum(x * x for x in d) / 3 - (sum(d) / 3) ** 2))
    assert m["abs_rel"] == pytest.approx((2 / 10 + 0 + 8 / 40) / 3)
    assert m["sq_rel"] == pytest.approx((4 / 100 + 0 + 64 / 1600) / 3)
    assert mean_kitti([m, m])["mae_mm"] == pytest.approx(m["mae_mm"])
    assert "mae_mm (mm)" in kitti_markdown(mean_kitti([m]))


def test_kitti_holes_are_filled_like_the_devkit() -> None:
    pred = np.array([[0.0, 5.0, 0.0, 0.0, 3.0, 0.0], [0.0] * 6])
    filled = interpolate_background(pred)
    # interior run: min of its two neighbours; ends: the nearest valid value; empty row: the nearest row
    assert filled[0].tolist() == [5.0, 5.0, 3.0, 3.0, 3.0, 3.0]
    assert filled[1].tolist() == filled[0].tolist()
    gt = np.full((2, 6), 4.0)
    assert kitti_metrics(pred, gt)["mae_mm"] == pytest.approx(1000 * np.mean(np.abs(filled - 4.0)))
