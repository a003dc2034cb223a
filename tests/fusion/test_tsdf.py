"""TSDFVolume: frames (and confidence passes) whose depth misses Open3D's block-touch grid are skipped, not fatal."""
from __future__ import annotations

import numpy as np
import pytest

from depthkit.camera import Intrinsics
from depthkit.fusion.tsdf import TSDFSettings, TSDFVolume

K = Intrinsics(fx=300.0, fy=300.0, cx=160.0, cy=120.0, width=320, height=240)
RGB = np.zeros((240, 320, 3), np.uint8)


def test_depth_off_the_touch_grid_is_skipped_and_not_counted():
    vol = TSDFVolume(TSDFSettings())
    off = np.zeros((240, 320), np.float32)
    off[1, 1] = off[2, 3] = 1.5          # Open3D 0.20 aborts on this ("No block is touched")
    vol.integrate(off, RGB, K, np.eye(4), "off")
    assert vol.frames == 0 and vol.blocks == 0
    on = np.zeros((240, 320), np.float32)
    on[4, 4] = 1.5
    vol.integrate(on, RGB, K, np.eye(4), "on")
    assert vol.frames == 1 and vol.blocks > 0


def test_a_sparse_confidence_pass_off_the_grid_does_not_abort_the_frame():
    vol = TSDFVolume(TSDFSettings())
    depth = np.full((240, 320), 1.5, np.float32)
    weights = np.ones((240, 320), np.int64)
    weights[1, 1] = 3                    # the third pass holds one pixel, off the grid
    vol.integrate(depth, RGB, K, np.eye(4), "frame", weights=weights, full_weight=2)
    assert vol.frames == 1 and vol.blocks > 0


def test_settings_that_cannot_work_are_refused_before_any_work():
    from depthkit.errors import UsageError
    from depthkit.fusion.tsdf import TSDFSettings, physical_memory

    assert physical_memory() and physical_memory() > 2**30
    with pytest.raises(UsageError, match=r"--max-blocks 1000000000000: a budget of [\d,.]+ GiB of voxel blocks \(6 KiB "
                                         r"each\) is more than this machine's [\d,.]+ GiB of memory; give at most \d+"):
        TSDFSettings(max_blocks=10**12).check()  # was accepted: the budget that prevents an OOM kill did not
    with pytest.raises(UsageError, match=r"--depth-max 0.005: less than one --voxel \(0.01\)"):
        TSDFSettings(voxel=0.01, depth_max=0.005).check()  # fused nothing, after completing every frame
