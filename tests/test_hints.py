"""`depthkit.hints.prior_weights`: SfM reliability hints -> one prior weight per sample."""
from __future__ import annotations

import numpy as np
import pytest

from depthkit.errors import DataError
from depthkit.hints import ANGLE_FULL, ANGLE_ZERO, ERROR_HALF, TRACK_FULL, prior_weights


def maps(**columns: list[float]) -> dict[str, np.ndarray]:
    """One-row H×W hint maps from per-pixel lists."""
    return {k: np.array([v], np.float32) for k, v in columns.items()}


def test_no_known_hint_gives_none():
    assert prior_weights({}, (2, 3)) is None
    assert prior_weights({"colour": np.ones((2, 3), np.float32)}, (2, 3)) is None


def test_zero_where_no_sample_and_one_for_a_well_triangulated_point():
    h = maps(track_length=[0, 12, 12], triangulation_angle=[0, 10, 10], reprojection_error=[0, 0, 0.5])
    w = prior_weights(h, (1, 3))
    assert w.dtype == np.float32 and w.shape == (1, 3)
    assert w[0, 0] == 0 and w[0, 1] == 1
    assert w[0, 2] == pytest.approx(1 / (1 + (0.5 / ERROR_HALF) ** 2))


def test_each_factor_at_its_constants():
    w = prior_weights(maps(triangulation_angle=[ANGLE_ZERO, (ANGLE_ZERO + ANGLE_FULL) / 2, ANGLE_FULL, 30]), (1, 4))
    assert w[0].tolist() == pytest.approx([0.0, 0.5, 1.0, 1.0])
    w = prior_weights(maps(track_length=[2, TRACK_FULL, 40]), (1, 3))
    assert w[0].tolist() == pytest.approx([1 / (TRACK_FULL - 1), 1.0, 1.0])
    w = prior_weights(maps(reprojection_error=[ERROR_HALF, 2 * ERROR_HALF], track_length=[9, 9]), (1, 2))
    assert w[0].tolist() == pytest.approx([0.5, 0.2])


def test_weights_fall_with_worse_hints_and_multiply():
    rng = np.random.default_rng(0)
    track = rng.integers(2, 30, (20, 30)).astype(np.float32)
    angle = rng.uniform(0.5, 20, (20, 30)).astype(np.float32)
    error = rng.uniform(0, 4, (20, 30)).astype(np.float32)
    w = prior_weights({"track_length": track, "triangulation_angle": angle, "reprojection_error": error}, (20, 30))
    assert np.all((w >= 0) & (w <= 1))
    parts = [prior_weights({k: v}, (20, 30)) for k, v in
             (("track_length", track), ("triangulation_angle", angle), ("reprojection_error", error))]
    np.testing.assert_allclose(w, parts[0] * parts[1] * parts[2], rtol=1e-6)
    worse = prior_weights({"track_length": track - 1, "triangulation_angle": angle * 0.8,
                           "reprojection_error": error + 0.5}, (20, 30))
    assert np.all(worse <= w + 1e-7) and np.mean(worse < w) > 0.9


def test_non_finite_hints_weigh_nothing_and_a_wrong_shape_is_refused():
    w = prior_weights(maps(track_length=[5, 5], reprojection_error=[np.nan, 1.0]), (1, 2))
    assert w[0, 0] == 0 and w[0, 1] > 0
    with pytest.raises(DataError, match="track_length"):
        prior_weights({"track_length": np.ones((3, 3), np.float32)}, (2, 3))


def test_weights_of_a_colmap_dataset_sample(tmp_path):
    """Three cameras 10 cm apart see a wall 2 m away: every sample of the model gets a weight, 0 elsewhere."""
    pytest.importorskip("pycolmap")
    from depthkit.colmap_model import CameraInfo, ImageInfo, write_text_model
    from depthkit.datasets import open_dataset
    from depthkit.io.images import write_png

    w, h, f = 64, 48, 50.0
    rng = np.random.default_rng(0)
    xyz = np.column_stack([rng.uniform(-0.8, 0.8, 40), rng.uniform(-0.6, 0.6, 40), np.full(40, 2.0)])
    (tmp_path / "images").mkdir()
    images, observations = [], []
    for i in range(3):
        w2c = np.eye(4)
        w2c[0, 3] = -0.1 * i  # camera centre at x = 0.1·i
        cam = xyz + w2c[:3, 3]
        obs = np.column_stack([f * cam[:, 0] / cam[:, 2] + w / 2, f * cam[:, 1] / cam[:, 2] + h / 2, np.arange(40)])
        inside = (obs[:, 0] > 0) & (obs[:, 0] < w) & (obs[:, 1] > 0) & (obs[:, 1] < h)
        observations.append(obs[inside])
        images.append(ImageInfo(i + 1, f"i{i}.png", 1, w2c))
        write_png(tmp_path / "images" / f"i{i}.png", np.full((h, w, 3), 100, np.uint8))
    write_text_model(tmp_path / "sparse" / "0", [CameraInfo(1, "PINHOLE", w, h, (f, f, w / 2, h / 2))], images, xyz,
                     observations, error=np.full(40, 0.5))
    s = open_dataset(tmp_path)[0]
    assert np.count_nonzero(s.sparse) > 10
    weights = prior_weights(s.sparse_hints, s.sparse.shape)
    assert weights is not None and not np.any(weights[s.sparse == 0]) and np.all(weights[s.sparse > 0] > 0)
    # up to 5.7° between the outer cameras: angle factor 1; tracks of 2-3 images; 0.5 px error
    assert weights.max() == pytest.approx((3 - 1) / (TRACK_FULL - 1) / (1 + (0.5 / ERROR_HALF) ** 2), rel=1e-5)
