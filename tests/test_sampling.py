from __future__ import annotations

import numpy as np
import pytest

from depthkit.errors import DataError
from depthkit.sampling import sample_sparse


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
