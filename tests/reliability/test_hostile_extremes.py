"""Valid but extreme inputs that ran out of time instead of refusing or warning in one line.

A segmentation of thousands of tiny segments (one PLY file per object and kind, and a per-object pass over the
whole image for the point clouds), and a checkerboard of 0.5 m / 50 m samples whose far half was dropped without
a word. Every test runs in process on small frames (the whole file takes a few CPU-seconds).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import depthkit
from depthkit.io.exports import point_clouds

MESH = [{"stage": "segment", "plugin": "labels"}, {"stage": "predict", "plugin": "linear"},
        {"stage": "project", "plugin": "pinhole"}, {"stage": "triangulate", "plugin": "grid"}]


def blocks(h: int, w: int, side: int) -> np.ndarray:
    """H×W int32 labels: square segments of `side` pixels, ids from 1."""
    v, u = np.mgrid[0:h, 0:w]
    return ((v // side) * -(-w // side) + u // side + 1).astype(np.int32)


def tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_point_clouds_of_many_objects_take_one_pass_and_hold_the_same_points():
    """A boolean mask per object over the whole image: 22,500 segments of 300×300 took ~15 s for the point clouds
    alone (quadratic in the objects); one stable sort gives each object its pixels in the same row-major order."""
    h = w = 300
    labels = blocks(h, w, 2)
    labels[:10] = 0  # unlabelled rows keep their own cloud
    rgb = np.dstack([np.mgrid[0:h, 0:w][1] % 256] * 3).astype(np.uint8)
    sparse = np.zeros((h, w), np.float32)
    sparse[::7, ::7] = 2.0
    frame = depthkit.complete(rgb, sparse, {"fx": 300.0, "fy": 300.0, "cx": 150.0, "cy": 150.0},
                              MESH[:2], labels=labels).frame
    depth = frame.result_depth()
    depth[50, 50] = 0.0  # an invalid pixel is in no cloud
    t0 = time.perf_counter()
    clouds = point_clouds(frame, depth)
    assert time.perf_counter() - t0 < 8.0
    assert sorted(clouds) == np.unique(labels).tolist() and len(clouds) == 21_751
    from depthkit.camera import backproject

    pts = backproject(depth, frame.intrinsics)
    for oid in (0, 751, 752, 3776, 22_500):
        m = (labels == oid) & (depth > 0)
        assert np.array_equal(np.asarray(clouds[oid].points), pts[m]), oid
        assert np.array_equal(np.asarray(clouds[oid].colors), rgb[m] / 255.0), oid
    assert len(clouds[3776].points) == 3  # the block holding the invalid pixel (50, 50)
    assert point_clouds(frame, np.zeros_like(depth)) == {}  # no valid pixel: no cloud
