"""The 32×24 frame the Python-API hostile tests share: a tilted plane 2 m away, a colour gradient, every 5th row and
6th column sampled, and the linear pipeline."""
from __future__ import annotations

import numpy as np

from depthkit.camera import Intrinsics

H, W = 24, 32
K = Intrinsics(40.0, 40.0, 15.5, 11.5, W, H)
V, U = np.mgrid[0:H, 0:W]
GT = (2.0 + 0.02 * U + 0.01 * V).astype(np.float32)
RGB = np.dstack([U * 8, V * 10, np.full_like(U, 90)]).astype(np.uint8)
SP = np.zeros((H, W), np.float32)
SP[::5, ::6] = GT[::5, ::6]
LIN = [{"stage": "predict", "plugin": "linear"}]
