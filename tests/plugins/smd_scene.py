"""A tiny synthetic scene for the project/triangulate/deform/rasterize tests (not a test module).

40×30 pixels: a tilted background plane (label 0), a box (object 1) in front of it and a
ring-shaped object 2 (a mask with a hole). `scene()` returns (Frame, true depth, labels);
the prediction is the true depth × `scale`, samples come from the true depth.
"""
from __future__ import annotations

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.frame import Frame

H, W = 30, 40
K = Intrinsics(40.0, 40.0, 19.5, 14.5, W, H)


def true_depth() -> tuple[np.ndarray, np.ndarray]:
    """(H×W depth in metres, H×W int32 labels)."""
    v, u = np.mgrid[0:H, 0:W]
    depth = 3.0 + 0.02 * u + 0.01 * v
    labels = np.zeros((H, W), np.int32)
    box = (v >= 8) & (v < 20) & (u >= 6) & (u < 18)
    labels[box] = 1
    depth[box] = 1.5 + 0.01 * v[box]
    ring = (v >= 4) & (v < 16) & (u >= 24) & (u < 36)
    hole = (v >= 8) & (v < 12) & (u >= 28) & (u < 32)
    labels[ring & ~hole] = 2
    depth[ring & ~hole] = 2.0 + 0.005 * u[ring & ~hole]
    return depth.astype(np.float32), labels


def scene(scale: float = 1.08, sample_pixels=None, labels=None, seed: int = 0) -> tuple[Frame, np.ndarray, np.ndarray]:
    """Frame with rgb (a colour per label), sparse samples of the true depth, labels and depth_pred."""
    depth, lab = true_depth()
    if labels is not None:
        lab = labels
    rng = np.random.default_rng(seed)
    sparse = np.zeros((H, W), np.float32)
    if sample_pixels is None:
        idx = rng.choice(H * W, size=40, replace=False)
        sample_pixels = [(int(i % W), int(i // W)) for i in idx]
    for u, v in sample_pixels:
        sparse[v, u] = depth[v, u]
    palette = np.array([[90, 90, 90], [200, 40, 40], [40, 200, 40], [40, 40, 200]], np.uint8)
    rgb = palette[np.clip(lab, 0, 3)]
    frame = Frame(rgb=rgb, sparse=sparse, intrinsics=K, gt=depth, name="scene")
    frame.set_labels(lab)
    frame.set_depth_pred(depth * scale)
    return frame, depth, lab


def run(frame: Frame, *stages: tuple[str, str, dict]) -> Frame:
    """Run (stage, plugin, params) stages in order on `frame`."""
    from depthkit.registry import get

    for stage, plugin, params in stages:
        get(stage, plugin)(**params)(frame)
    return frame


CHAIN = (("project", "pinhole", {}), ("triangulate", "grid", {}), ("deform", "smd", {}), ("rasterize", "raycast", {}))
