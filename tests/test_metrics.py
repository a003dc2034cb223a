from __future__ import annotations

import numpy as np
import pytest

from depthkit.errors import DataError
from depthkit.metrics import PooledMetrics, compute_metrics, mean_metrics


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
