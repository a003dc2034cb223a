"""Hostile sampler pre-checks, COLMAP ground-truth options and all-failed runs (round 40): each case was a defect
before (the docstring of each test says how), through the command line in process (CliRunner); a refusal is one
line naming the option, no --out left and the inputs unchanged.

- `--sampler lidar --elevation 80,89` (a span the camera never sees): every frame of a batch/evaluate failed one
  by one and --out held only failures.csv and a summary; refused before any work, naming --elevation and the
  elevations the camera sees;
- `--gt-scale` without `--gt` on a COLMAP model with no depth/ folder: the line said "--sampler random: ... has no
  ground-truth depth to draw samples from"; it now says --gt-scale needs --gt;
- a batch whose every frame fails for one reason (keypoints on flat grey images): the last line was "3 of 3
  frames failed (...)"; --out keeps the failure report (failures.csv, summary.json, exit 1) and the line now says
  no frame succeeded and gives the shared reason; evaluate, which keeps nothing then, says "no frame succeeded".
"""
from __future__ import annotations

import csv

import numpy as np
import pytest
from cli_frames import digest, invoke, refused
from cli_result import one_line
from colmap_frame import write_two_image_model
from tiny_inputs import write_gradient_frames

from depthkit.io.images import write_png


# -- (1) a LiDAR elevation span the camera never sees ------------------------------------------------------------
@pytest.mark.parametrize("command", ["batch", "evaluate"])
@pytest.mark.parametrize("elevation", ["80,89", "-89,-80"])
def test_a_lidar_elevation_outside_the_image_is_refused_before_any_frame(tmp_path, command, elevation):
    """Was every frame failing alone ("the 64-beam LiDAR hits no valid ground-truth pixel"), exit 1, --out left
    holding failures.csv and a summary only."""
    ds = write_gradient_frames(tmp_path / "ds", 2)
    extra = ["--no-meshes"] if command == "batch" else []
    refused(tmp_path, ds, 2, [command, tmp_path / "linear.yaml", "--dataset", ds, *extra, "--out", tmp_path / "out",
                              "--sampler", "lidar", "--elevation", elevation],
            f"--elevation {elevation}: no LiDAR beam falls on the image", "the camera of frame 0000",
            "sees (-24.2..24.2 degrees", "the default is -24.9,2")


def test_lidar_beams_that_straddle_the_image_are_refused_and_a_seen_span_runs(tmp_path):
    """Two beams at -80 and +80 degrees both miss a 48-degree view: refused naming --beams; one beam (at 0) runs."""
    ds = write_gradient_frames(tmp_path / "ds", 2)
    args = ["batch", tmp_path / "linear.yaml", "--dataset", ds, "--no-meshes", "--out", tmp_path / "out",
            "--sampler", "lidar", "--elevation", "-80,80"]
    refused(tmp_path, ds, 2, [*args, "--beams", "2"], "none of its 2 beams falls inside them", "more --beams")
    result = invoke(tmp_path, *args, "--beams", "1")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "out" / "0001").is_dir()


# -- (2) --gt-scale without --gt on a COLMAP model ---------------------------------------------------------------
@pytest.mark.parametrize("command", ["batch", "evaluate"])
def test_gt_scale_without_gt_on_a_colmap_model_says_it_needs_gt(tmp_path, command):
    """Was "--sampler random: ... has no ground-truth depth to draw samples from; use --sampler dataset", naming
    neither --gt-scale nor --gt."""
    root = tmp_path / "colmap"
    root.mkdir()
    write_two_image_model(root)
    extra = ["--no-meshes"] if command == "batch" else []
    line = refused(tmp_path, root, 2, [command, tmp_path / "linear.yaml", "--dataset", root, *extra, "--gt-scale",
                                       "1000", "--out", tmp_path / "out"],
                   "depthkit: error: --gt-scale: sets the depth scale of the ground truth", "no --gt was given",
                   "add --gt DIR or drop --gt-scale")
    assert "--sampler" not in line


# -- (3) every frame fails for one reason -------------------------------------------------------------------------
def test_a_batch_where_no_frame_succeeds_keeps_the_report_and_says_so(tmp_path):
    """Was "3 of 3 frames failed (0000, 0001, 0002); see OUT/failures.csv", as for a batch that mostly ran."""
    ds = write_gradient_frames(tmp_path / "ds", 3)
    for image in (ds / "rgb").iterdir():
        write_png(image, np.full((36, 48, 3), 128, np.uint8))  # flat grey: no FAST corner
    before, out = digest(ds), tmp_path / "out"
    common = [tmp_path / "linear.yaml", "--dataset", ds, "--sampler", "keypoints", "--out", out]
    line = one_line(invoke(tmp_path, "batch", *common, "--no-meshes"), 1,
                    "depthkit: error: no frame succeeded: all 3 frames failed (0000, 0001, 0002), all at load: "
                    "--sampler keypoints: no FAST corner of the image has valid depth", f"see {out / 'failures.csv'}")
    assert line.endswith(f"see {out / 'failures.csv'}") and digest(ds) == before
    with open(out / "failures.csv") as fh:  # the failure report stays: it is the record of what went wrong
        assert [r["frame"] for r in csv.DictReader(fh)] == ["0000", "0001", "0002"]
    assert not any(p.is_dir() for p in out.iterdir())
    one_line(invoke(tmp_path, "evaluate", *common[:-1], tmp_path / "ev"), 1,
             "evaluate: no frame succeeded (3 failed; frame 0000 at load: --sampler keypoints: no FAST corner")
    assert not (tmp_path / "ev").exists()
