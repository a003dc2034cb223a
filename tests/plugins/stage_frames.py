"""Small frames for the segment/edge/predict plugin tests (not a test module)."""
from __future__ import annotations

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.frame import Frame


def make_frame(shape: tuple[int, int] = (24, 32), rgb: np.ndarray | None = None, sparse: np.ndarray | None = None,
               labels: np.ndarray | None = None, gt_labels: np.ndarray | None = None, name: str = "frame") -> Frame:
    """A Frame of `shape` (H, W); black image and one 1 m sample in the centre unless given."""
    h, w = shape if rgb is None else rgb.shape[:2]
    if rgb is None:
        rgb = np.zeros((h, w, 3), np.uint8)
    if sparse is None:
        sparse = np.zeros((h, w), np.float32)
        sparse[h // 2, w // 2] = 1.0
    return Frame(rgb=rgb, sparse=sparse, intrinsics=Intrinsics(float(w), float(w), w / 2, h / 2, w, h),
                 labels=labels, gt_labels=gt_labels, name=name)


def two_halves(shape: tuple[int, int] = (30, 60), near: float = 1.0, far: float = 4.0):
    """(labels, sparse, true depth): left half object 1 at `near` m, right half object 2 at `far` m."""
    h, w = shape
    labels = np.ones((h, w), np.int32)
    labels[:, w // 2:] = 2
    depth = np.where(labels == 1, near, far).astype(np.float32)
    sparse = np.zeros((h, w), np.float32)
    sparse[5::10, 5:w // 2 - 2:10] = near
    sparse[5::10, w // 2 + 5::10] = far
    return labels, sparse, depth
