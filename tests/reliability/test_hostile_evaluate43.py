"""Hostile `depthkit evaluate` runs and metric inputs (round 43): what the reports say and what the metric functions
of `depthkit.metrics` take, through the command line in process (CliRunner) and the Python API; each case was a
defect before (the docstring of each test says how).

- `evaluate --sampler lidar` (or `--sampler dataset`) without `--samples` keeps every point: summary.md said
  "3 frames, None samples, seed 0" (Python's None in the report) and cdf.png's title "None samples"; both say
  "all samples" now. The CDF title of a one-frame run said "1 frames" (summary.md was fixed in an earlier round);
  both share one wording (`depthkit.evaluation.run_words`): "1 frame", "1 sample";
- `kitti_metrics(pred, gt)` with a 1-D or H×W×1 prediction that has a hole: "ValueError: not enough values to
  unpack" from the devkit's row-wise hole filling (the same arrays without a hole were measured); one DataError
  naming the shape and that an H×W map is needed;
- `ause` / `sparsification_curve` with a NaN in the prediction: the NaN error made every curve 0, so AUSE read 0.0
  and cut10 1.0 (a perfect uncertainty) without a word; a NaN/inf/≤ 0 prediction is an error against gt there as
  in `compute_metrics`. An uncertainty of another shape or `steps=0` was an IndexError, a NaN uncertainty sorted as
  the most trusted pixel: one DataError / ValueError naming the argument;
- `depthkit.evaluation.evaluate(pipe, ds, seed=-1)` (and `run_evaluation`, `batch`'s `run_batch`): every frame
  failed at load one by one, then "DataError: evaluate: no frame succeeded (3 failed; ... seed: expected an integer
  ≥ 0, got -1)"; one UsageError before any work, as `fuse(seed=-1)` (the same check, `depthkit.sampling.check_seed`).
  A numpy integer seed (`np.int64(3)`) was refused as "expected an integer"; it is taken;
- a frame whose ground truth covers one pixel (or none) in an evaluate run: failures.csv said "asked for 200 samples
  but the ground truth has only 1 valid pixels" ("only 0 valid pixels"); "only 1 valid pixel", "no valid pixel";
- `evaluate --protocol ma` on a folder whose 320x240 frame has ground truth only outside the crop and whose other
  frame (64x48, ground truth everywhere) does not load: "has no ground-truth depth to score against", the frame that
  did not load left out without a word; the line says "inside the protocol 'ma' crop" and names the first frame
  that did not load and why.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cli_frames import invoke
from tiny_inputs import write_gradient_frames

from depthkit.datasets import open_dataset
from depthkit.errors import DataError, UsageError
from depthkit.evaluation import evaluate, run_words
from depthkit.metrics import ause, compute_metrics, kitti_metrics, sparsification_curve
from depthkit.pipeline import Pipeline


def test_a_sampler_that_keeps_every_point_says_all_samples_not_none(tmp_path: Path) -> None:
    ds = write_gradient_frames(tmp_path / "ds", 1)
    result = invoke(tmp_path, "evaluate", tmp_path / "linear.yaml", "--dataset", ds, "--sampler", "lidar",
                    "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "1 frame, all samples, seed 0" in md and "None" not in md
    assert run_words({"frames": 1, "samples": None}) == ("1 frame", "all samples")  # the CDF title's words
    assert run_words({"frames": 3, "samples": 1}) == ("3 frames", "1 sample")
    assert run_words({"frames": 2, "samples": 200}) == ("2 frames", "200 samples")


@pytest.mark.parametrize("shape", [(4,), (4, 1, 1)])
def test_kitti_metrics_of_a_map_that_is_not_h_by_w_is_one_data_error(shape: tuple[int, ...]) -> None:
    pred = np.array([0.0, 2.0, 3.0, 4.0]).reshape(shape)  # a hole at the first pixel
    with pytest.raises(DataError, match=r"H×W map, got shape"):
        kitti_metrics(pred, np.full(shape, 2.0))
    m = kitti_metrics(np.array([[0.0, 2.0, 3.0, 4.0]]), np.full((1, 4), 2.0))  # the H×W map: the hole takes 2 m
    assert m["mae_mm"] == pytest.approx(750.0)


def test_a_nan_prediction_counts_as_an_error_in_the_sparsification_curve() -> None:
    gt = np.ones((1, 10))
    pred = np.ones((1, 10))
    pred[0, 0] = np.nan  # the most trusted pixel is a hole: every other pixel is exact
    unc = np.arange(10, dtype=np.float64)[None, :]
    out = ause(pred, gt, unc, steps=10)
    # was cut10 1.0 and AUSE 0.0 (a "perfect" uncertainty): removing the least trusted pixels keeps the bad one
    assert out["cut10"] == pytest.approx(-1 / 9) and out["oracle_cut10"] == pytest.approx(1.0)
    assert out["ause"] > 2.0
    hole_as_zero = pred.copy()
    hole_as_zero[0, 0] = 0.0
    assert sparsification_curve(pred, gt, unc, steps=10)[0].tolist() == \
        sparsification_curve(hole_as_zero, gt, unc, steps=10)[0].tolist()
    assert compute_metrics(pred, gt)["mae"] == compute_metrics(hole_as_zero, gt)["mae"]


def test_a_bad_uncertainty_or_steps_is_named() -> None:
    gt = np.ones((2, 3))
    with pytest.raises(DataError, match=r"uncertainty shape \(3, 2\) does not match ground truth \(2, 3\)"):
        ause(gt, gt, np.ones((3, 2)))
    with pytest.raises(DataError, match="uncertainty holds NaN"):
        ause(gt, gt, np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match="steps must be a whole number ≥ 1, got 0"):
        ause(gt, gt, np.ones((2, 3)), steps=0)


def test_evaluate_refuses_a_negative_seed_before_any_frame_runs(tmp_path: Path) -> None:
    ds = open_dataset(write_gradient_frames(tmp_path / "ds", 2))
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    pipe = Pipeline.from_file(tmp_path / "linear.yaml")
    with pytest.raises(UsageError, match=r"^seed: expected an integer ≥ 0, got -1$"):
        evaluate(pipe, ds, seed=-1, progress=False, out_dir=tmp_path / "out")
    assert not (tmp_path / "out").exists()
    by_numpy = evaluate(pipe, ds, seed=np.int64(3), samples=20, progress=False)
    assert by_numpy["seed"] == 3 and by_numpy["mae"] == evaluate(pipe, ds, seed=3, samples=20, progress=False)["mae"]


def test_a_frame_with_one_or_no_ground_truth_pixel_is_reported_in_words(tmp_path: Path) -> None:
    from depthkit.io.images import write_depth_png

    ds = write_gradient_frames(tmp_path / "ds", 3)
    one = np.zeros((36, 48), np.float32)
    one[5, 5] = 2.0
    write_depth_png(ds / "depth" / "0001.png", one)
    write_depth_png(ds / "depth" / "0002.png", np.zeros((36, 48), np.float32))
    result = invoke(tmp_path, "evaluate", tmp_path / "linear.yaml", "--dataset", ds, "--out", tmp_path / "out")
    assert result.exit_code == 1 and "2 of 3 frames failed (0001, 0002)" in result.stderr
    failures = (tmp_path / "out" / "failures.csv").read_text().splitlines()
    assert failures[1:] == ["0001,load,sampling: asked for 200 samples but the ground truth has only 1 valid pixel",
                            "0002,load,sampling: asked for 200 samples but the ground truth has no valid pixel"]
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "1 frame, 2 failed (see failures.csv), 200 samples, seed 0" in summary


def test_no_ground_truth_inside_the_crop_names_the_crop_and_the_frames_that_did_not_load(tmp_path: Path) -> None:
    from cli_frames import refused

    from depthkit.io.images import write_depth_png, write_png

    ds = write_gradient_frames(tmp_path / "ds", 2, 320, 240)
    top = np.zeros((240, 320), np.float32)
    top[:4] = 2.0  # cut away by the 304x228 centre crop
    write_depth_png(ds / "depth" / "0000.png", top)
    write_png(ds / "rgb" / "0001.png", np.zeros((48, 64, 3), np.uint8))
    write_depth_png(ds / "depth" / "0001.png", np.ones((48, 64), np.float32))
    refused(tmp_path, ds, 1, ["evaluate", tmp_path / "linear.yaml", "--dataset", ds, "--protocol", "ma", "--out",
                              tmp_path / "out"],
            "has no ground-truth depth inside the protocol 'ma' crop", "1 of 2 frames did not load, the first: ",
            "0001.png: RGB image is 64x48")
