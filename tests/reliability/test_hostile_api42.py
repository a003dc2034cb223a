"""Hostile segmentation/sampling parameters, resumed runs and the Python API (round 42): each case was a defect
before (the docstring of each test says how), through the command line in process (CliRunner) or the Python API;
a refusal is one line naming the parameter, option or argument, no --out left and the inputs unchanged.

- `segment.slic` `n_segments=10**9` (or more superpixels than the image has room for): exit 0 with one object per
  pixel, no mesh and `objects: 0`; refused, at validate above 1,000,000 and at run above one per 4 pixels of the
  image, naming the image size and the most it takes;
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cli_result import one_line
from click.testing import CliRunner

from depthkit.cli.main import main

ROOM = Path(__file__).resolve().parents[2] / "samples" / "room.yaml"


# -- (1) more superpixels than pixels ------------------------------------------------------------------------------
def test_slic_n_segments_beyond_any_image_is_refused_at_validate(tmp_path):
    """Was exit 0 (validate and run): 10**9 superpixels gave 76,800 one-pixel objects and no mesh."""
    line = one_line(CliRunner().invoke(main, ["-q", "validate", str(ROOM), "--set", "segment=slic", "--set",
                                              "segment.n_segments=1000000000"]), 2)
    assert "segment.slic: parameter 'n_segments' must be ≤ 1000000, got 1000000000" in line


def test_slic_n_segments_beyond_the_image_is_refused_before_any_work(tmp_path):
    """Was exit 0 with `log.segments` = 76800 (every pixel its own object) and `objects: 0`."""
    args = ["-q", "run", str(ROOM), "--set", "segment=slic", "--set", "segment.n_segments=100000",
            "--out", str(tmp_path / "out")]
    one_line(CliRunner().invoke(main, args), 1, "segment.slic: parameter 'n_segments' (100000) asks for superpixels "
             "of under 4 pixels in the 320x240 image; use at most 19200")
    assert not (tmp_path / "out").exists()


def test_slic_at_the_most_superpixels_runs():
    """One superpixel per 4 pixels is the limit, and is taken."""
    from api_frame import LIN, RGB, SP, K

    import depthkit

    stages = [{"stage": "segment", "plugin": "slic", "params": {"n_segments": 32 * 24 // 4}}, *LIN]
    result = depthkit.complete(RGB, SP, K, pipeline=stages)
    assert 1 < result.frame.log["segments"] <= 32 * 24 and np.all(np.isfinite(result.depth))
    from depthkit.errors import DataError

    with pytest.raises(DataError, match=r"'n_segments' \(193\) asks for superpixels of under 4 pixels in the 32x24"):
        depthkit.complete(RGB, SP, K, pipeline=[{**stages[0], "params": {"n_segments": 193}}, *LIN])
