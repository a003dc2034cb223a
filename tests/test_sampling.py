from __future__ import annotations

import math

import numpy as np
import pytest

from depthkit.camera import Intrinsics
from depthkit.errors import DataError, UsageError
from depthkit.sampling import (
    draw_samples,
    lidar_beam_angles,
    sample_dataset,
    sample_keypoints,
    sample_lidar,
    sample_sparse,
)


def test_exactly_n_from_valid_pixels_and_repeatable() -> None:
    rng = np.random.default_rng(1)
    gt = rng.uniform(1, 5, (40, 50)).astype(np.float32)
    gt[rng.random(gt.shape) < 0.5] = 0
    s = sample_sparse(gt, 200, seed=3)
    assert int((s > 0).sum()) == 200
    assert np.all(gt[s > 0] > 0) and np.allclose(s[s > 0], gt[s > 0])
    assert np.array_equal(s, sample_sparse(gt, 200, seed=3))
    assert not np.array_equal(s, sample_sparse(gt, 200, seed=4))


def test_too_few_valid_pixels() -> None:
    with pytest.raises(DataError, match="only 3 valid"):
        sample_sparse(np.array([[1.0, 2.0, 3.0, 0.0]]), 4)


# -- lidar, keypoints, dataset samplers ---------------------------------------------------------------
K = Intrinsics(200.0, 200.0, 160.0, 60.0, 321, 121)


def test_lidar_rows_are_the_beam_rows() -> None:
    gt = np.full((K.height, K.width), 10.0, np.float32)
    s = sample_lidar(gt, K, beams=64, elevation=(-24.9, 2.0))
    # on the column through the principal point (azimuth 0) a beam at elevation θ hits row cy − fy·tan θ
    theta = np.radians(np.linspace(2.0, -24.9, 64))
    rows = np.rint(K.cy - K.fy * np.tan(theta))
    expected = sorted(int(r) for r in rows if 0 <= r < K.height)
    assert sorted(np.flatnonzero(s[:, int(K.cx)] > 0).tolist()) == expected
    # every sample lies on some beam's row at its own azimuth
    v, u = np.nonzero(s)
    phi = np.arctan((u - K.cx) / K.fx)
    beam_rows = K.cy - K.fy * np.tan(theta)[:, None] / np.cos(phi)[None, :]
    assert np.all(np.min(np.abs(beam_rows - v[None, :]), axis=0) <= 0.5 + 0.6)  # rounding of u and of v
    assert np.allclose(s[v, u], 10.0)


def test_lidar_count_scales_with_beams_and_samples_caps() -> None:
    gt = np.full((K.height, K.width), 5.0, np.float32)
    n64 = int(np.count_nonzero(sample_lidar(gt, K, beams=64)))
    n32 = int(np.count_nonzero(sample_lidar(gt, K, beams=32)))
    n16 = int(np.count_nonzero(sample_lidar(gt, K, beams=16)))
    assert 1.85 < n64 / n32 < 2.15 and 1.85 < n32 / n16 < 2.15
    assert int(np.count_nonzero(sample_lidar(gt, K, beams=64, samples=300))) == 300


def test_lidar_misses_holes_and_same_seed_same_pattern() -> None:
    gt = np.full((K.height, K.width), 5.0, np.float32)
    gt[:, :100] = 0.0
    a = sample_lidar(gt, K, beams=32, seed=7, samples=500)
    assert np.array_equal(a, sample_lidar(gt, K, beams=32, seed=7, samples=500))
    assert not np.array_equal(a, sample_lidar(gt, K, beams=32, seed=8, samples=500))
    assert not np.any(a[:, :100])


def test_lidar_bad_options() -> None:
    gt = np.ones((K.height, K.width), np.float32)
    with pytest.raises(UsageError, match="beams"):
        sample_lidar(gt, K, beams=0)
    with pytest.raises(UsageError, match="elevation"):
        lidar_beam_angles(8, (5.0, -5.0))
    with pytest.raises(DataError, match="no LiDAR beam falls on the image"):  # the view, not the ground truth
        sample_lidar(gt, K, beams=4, elevation=(60.0, 80.0))
    with pytest.raises(DataError, match="hits no valid"):
        sample_lidar(np.zeros_like(gt), K, beams=4)


def _boxes() -> tuple[np.ndarray, list[tuple[int, int]]]:
    """A dark image with three bright rectangles; returns it and their corner pixels."""
    img = np.full((150, 180, 3), 30, np.uint8)
    corners = []
    for x0, y0, x1, y1 in ((30, 25, 70, 60), (100, 30, 150, 80), (40, 95, 90, 130)):
        img[y0:y1 + 1, x0:x1 + 1] = 220
        corners += [(x0, y0), (x1, y0), (x0, y1), (x1, y1)]
    return img, corners


def test_keypoints_sit_on_corners_with_valid_depth() -> None:
    img, corners = _boxes()
    gt = np.full(img.shape[:2], 3.0, np.float32)
    gt[88:, :] = 0.0  # the third box has no depth
    for detector, tol in (("fast", 3.0), ("orb", 7.5)):  # ORB: 2 px at its coarsest level (scale 1.2**7)
        s = sample_keypoints(img, gt, 50, detector=detector, seed=0)
        v, u = np.nonzero(s)
        assert 4 <= u.size <= 50
        c = np.asarray(corners, dtype=float)
        dist = np.min(np.hypot(c[:, 0][:, None] - u[None, :], c[:, 1][:, None] - v[None, :]), axis=0)
        assert np.all(dist <= tol), (detector, dist.max())
        assert np.all(gt[v, u] > 0)
        found = {i for i in range(8) if np.any(np.hypot(u - c[i, 0], v - c[i, 1]) <= tol)}
        assert len(found) >= 6  # the first two boxes' corners (all in valid depth) are found
        assert np.array_equal(s, sample_keypoints(img, gt, 50, detector=detector, seed=0))


def test_keypoints_spread_and_cap() -> None:
    rng = np.random.default_rng(0)
    img = (rng.random((96, 128, 3)) * 255).astype(np.uint8)
    gt = np.full((96, 128), 2.0, np.float32)
    s = sample_keypoints(img, gt, 40, seed=1)
    v, u = np.nonzero(s)
    assert u.size == 40
    # one per grid cell first: 40 cells of ~17 px, so the samples cover most of the 8x6 cell grid
    assert len({(a // 17, b // 17) for a, b in zip(u, v, strict=True)}) >= 30
    with pytest.raises(DataError, match="no FAST corner"):
        sample_keypoints(np.zeros((20, 20, 3), np.uint8), np.ones((20, 20), np.float32), 10)


def test_dataset_sampler_and_dispatch() -> None:
    given = np.zeros((10, 10), np.float32)
    given[2, 3], given[5, 5], given[7, 1] = 1.0, 2.0, 3.0
    assert np.array_equal(sample_dataset(given), given)
    assert int(np.count_nonzero(sample_dataset(given, samples=2, seed=0))) == 2
    with pytest.raises(DataError, match="--sampler dataset: kitti_dir has no sparse input"):
        sample_dataset(None, source="kitti_dir")
    gt = np.ones((10, 10), np.float32)
    assert np.array_equal(draw_samples("dataset", gt, given=given), given)
    assert int(np.count_nonzero(draw_samples("random", gt, samples=5))) == 5
    with pytest.raises(UsageError, match="--sampler: expected one of"):
        draw_samples("grid", gt)
    with pytest.raises(UsageError, match="does not take --beams"):
        draw_samples("random", gt, beams=16)
    assert math.isclose(float(np.degrees(lidar_beam_angles(1, (-10.0, 10.0)))[0]), 0.0)
