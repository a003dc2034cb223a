"""Tiny synthetic RGB-D frames for tests and smoke runs (no files needed).

Each frame is a tilted floor-to-wall plane with a few boxes in front of it; every box
has its own flat colour, so RGB edges coincide with depth edges (what a network can
learn from 4 frames). Items are `depthkit.datasets.Sample`s (with `gt_labels` = the boxes)
and the dataset object pickles, so DDP workers can use it.

>>> ds = SyntheticDataset(3, width=40, height=30)
>>> len(ds), ds[0].rgb.shape, ds[0].gt.shape, ds[0].scene
(3, (30, 40, 3), (30, 40), 'synthetic_0')
"""
from __future__ import annotations

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.datasets import Sample


class SyntheticDataset:
    """`n` deterministic frames of `width`×`height` pixels; frames alternate between `scenes` scene ids."""

    def __init__(self, n: int = 8, width: int = 64, height: int = 48, seed: int = 0, scenes: int = 2) -> None:
        self.n, self.width, self.height, self.seed, self.scenes = n, width, height, seed, scenes

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> Sample:
        if not 0 <= i < self.n:
            raise IndexError(i)
        rng = np.random.default_rng([self.seed, i])
        h, w = self.height, self.width
        v, u = np.mgrid[0:h, 0:w].astype(np.float32)
        gt = (4.0 + rng.uniform(-1, 1)) - 2.0 * v / h + rng.uniform(-0.5, 0.5) * u / w
        shade = np.clip(40 + 150 * (gt - gt.min()) / max(np.ptp(gt), 1e-6), 0, 255)
        rgb = np.stack([shade, shade * 0.8, 255 - shade], axis=-1)
        labels = np.zeros((h, w), np.int32)
        for k in range(3):
            bw, bh = rng.integers(w // 6, w // 3), rng.integers(h // 6, h // 3)
            x0, y0 = rng.integers(0, w - bw), rng.integers(0, h - bh)
            gt[y0:y0 + bh, x0:x0 + bw] = rng.uniform(1.0, 2.5)
            rgb[y0:y0 + bh, x0:x0 + bw] = rng.integers(0, 256, size=3)
            labels[y0:y0 + bh, x0:x0 + bw] = k + 1
        intr = Intrinsics(fx=0.8 * w, fy=0.8 * w, cx=w / 2, cy=h / 2, width=w, height=h)
        return Sample(name=f"syn{i:04d}", rgb=rgb.astype(np.uint8), gt=gt.astype(np.float32), intrinsics=intr,
                               scene=f"synthetic_{i % self.scenes}", gt_labels=labels)
