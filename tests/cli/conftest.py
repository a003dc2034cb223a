"""A small frame on disk for CLI tests: a tilted plane seen by a 64×48 camera."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from depthkit.io.images import write_depth_png, write_png
from depthkit.sampling import sample_sparse


def make_plane_frame(folder: Path, width: int = 64, height: int = 48, n: int = 60, seed: int = 0) -> dict[str, Path]:
    """Write rgb.png, gt.png (mm), sparse.csv, sparse.png, labels.png, intrinsics.json; return their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:height, 0:width]
    gt = (2.0 + 0.01 * u + 0.005 * v).astype(np.float32)
    labels = np.where(u < width // 2, 1, 2).astype(np.uint16)
    rgb = np.where(labels[..., None] == 1, [200, 60, 40], [40, 90, 210]).astype(np.uint8)
    rgb = np.clip(rgb + rng.integers(-10, 10, rgb.shape), 0, 255).astype(np.uint8)
    sparse = sample_sparse(gt, n, seed)
    paths = {
        "rgb": folder / "rgb.png", "gt": folder / "gt.png", "sparse_png": folder / "sparse.png",
        "sparse": folder / "sparse.csv", "labels": folder / "labels.png", "intrinsics": folder / "intrinsics.json",
    }
    write_png(paths["rgb"], rgb)
    write_depth_png(paths["gt"], gt)
    write_depth_png(paths["sparse_png"], sparse)
    write_png(paths["labels"], labels)
    vs, us = np.nonzero(sparse)
    paths["sparse"].write_text("u,v,depth\n"
                               + "".join(f"{a},{b},{sparse[b, a]:.4f}\n" for a, b in zip(us, vs, strict=True)))
    paths["intrinsics"].write_text(json.dumps({"fx": 60.0, "fy": 60.0, "cx": width / 2 - 0.5, "cy": height / 2 - 0.5,
                                               "width": width, "height": height}))
    return paths


@pytest.fixture
def plane_frame(tmp_path: Path) -> dict[str, Path]:
    return make_plane_frame(tmp_path / "in")


@pytest.fixture
def linear_pipeline(tmp_path: Path) -> Path:
    path = tmp_path / "linear.yaml"
    path.write_text("- {stage: predict, plugin: linear}\n")
    return path
