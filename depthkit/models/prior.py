"""The weight-free dense prior fed to 5-channel models: linear interpolation of the samples."""
from __future__ import annotations

import numpy as np


def dense_prior(sparse: np.ndarray) -> np.ndarray:
    """H×W float32 metres: Delaunay-linear interpolation of the samples (sparse > 0), nearest outside.

    >>> s = np.zeros((3, 3), np.float32); s[0, 0] = s[0, 2] = 1; s[2, 0] = s[2, 2] = 3
    >>> dense_prior(s)[1].tolist()
    [2.0, 2.0, 2.0]
    """
    from depthkit.interpolation import linear_fill

    v, u = np.nonzero(sparse > 0)
    return linear_fill(u, v, sparse[v, u], sparse.shape)
