import numpy as np
import pytest

from depthkit.errors import DataError
from depthkit.interpolation import linear_fill, nearest_fill, per_mask_fill


def test_linear_reproduces_planes_inside_the_hull(rng):
    h, w = 20, 30
    vv, uu = np.mgrid[0:h, 0:w]
    plane = 1.0 + 0.05 * uu + 0.02 * vv
    u = np.array([0, w - 1, 0, w - 1, 12, 7])
    v = np.array([0, 0, h - 1, h - 1, 9, 15])
    d = linear_fill(u, v, plane[v, u], (h, w))
    assert np.allclose(d, plane, atol=1e-5)


def test_linear_degenerate_samples_fall_back_to_nearest():
    d = linear_fill(np.array([1, 5]), np.array([2, 2]), np.array([1.0, 2.0]), (4, 8))
    assert set(np.unique(d).tolist()) == {1.0, 2.0}
    with pytest.raises(DataError):
        linear_fill(np.array([], int), np.array([], int), np.array([]), (4, 4))
    with pytest.raises(DataError):
        nearest_fill(np.array([], int), np.array([], int), np.array([]), (4, 4))


def test_linear_with_mask_only_fills_the_mask():
    mask = np.zeros((6, 6), bool)
    mask[:3] = True
    d = linear_fill(np.array([0, 5, 0]), np.array([0, 0, 2]), np.array([1.0, 1.0, 1.0]), (6, 6), mask=mask)
    assert np.all(d[mask] == 1.0) and np.all(d[~mask] == 0)


def test_per_mask_fill_counts():
    labels = np.zeros((10, 10), int)
    labels[:, :5] = 1
    labels[:, 5:] = 2
    u = np.array([0, 4, 0, 9])
    v = np.array([0, 0, 9, 9])
    z = np.array([1.0, 1.0, 1.0, 5.0])
    out, counts = per_mask_fill(u, v, z, labels, np.full((10, 10), 7.0, np.float32), min_samples=3)
    assert counts == {"objects_filled": 1, "objects_fallback": 1}
    assert np.all(out[:, :5] == 1.0) and np.all(out[:, 5:] == 7.0)
