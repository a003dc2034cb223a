"""Datasets: NYU-style frame folders, Ma et al.'s NYU .h5 files, KITTI depth completion.

    from depthkit.datasets import open_dataset
    ds = open_dataset("../shared/data/nyu_depth_v2")     # layout detected, Ma et al. protocol applied
    frame = ds[0].to_frame(samples=200, seed=0)          # a depthkit.frame.Frame

Images are read lazily when a sample is indexed.
"""
from __future__ import annotations

from depthkit.datasets.base import PROTOCOLS, Dataset, Sample, detect_layout, open_dataset, sample_seed

__all__ = ["Dataset", "Sample", "open_dataset", "sample_seed", "detect_layout", "PROTOCOLS"]
