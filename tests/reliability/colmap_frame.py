"""The two-image, four-point COLMAP text model the hostile COLMAP tests start from (known cameras and points)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from depthkit.colmap_model import CameraInfo, ImageInfo, write_text_model
from depthkit.io.images import write_png

W, H, F = 48, 36, 40.0
XYZ = np.array([[0.0, 0.0, 2.0], [0.2, 0.1, 2.5], [-0.3, 0.2, 3.0], [0.1, -0.2, 2.2]])


def write_two_image_model(root: Path, unit: float = 1.0) -> None:
    """`root/sparse/0` (text: a PINHOLE camera, images 1-2 a baseline of 0.1 apart observing all of XYZ, both
    times `unit`) and `root/images/f0.png`, `f1.png` (W×H, flat grey)."""
    images, observations = [], []
    for i, tx in enumerate((0.0, 0.1 * unit)):
        w2c = np.eye(4)
        w2c[0, 3] = -tx
        cam = XYZ * unit + w2c[:3, 3]
        uv = F * cam[:, :2] / cam[:, 2:] + [W / 2, H / 2]
        observations.append(np.column_stack([uv, np.arange(len(XYZ))]))
        images.append(ImageInfo(i + 1, f"f{i}.png", 1, w2c))
    write_text_model(root / "sparse" / "0", [CameraInfo(1, "PINHOLE", W, H, (F, F, W / 2, H / 2))], images,
                     XYZ * unit, observations)
    (root / "images").mkdir()
    for i in range(2):
        write_png(root / "images" / f"f{i}.png", np.full((H, W, 3), 60 + 40 * i, np.uint8))
