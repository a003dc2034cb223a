"""Hostile `evaluate` and `batch` report files (round 44): per_frame.csv, summary.md, summary.json and failures.csv
checked against what the frames had, through the command line in process (CliRunner); each case was a defect before
(the docstring of each test says how).

- `--sampler keypoints --samples 50` on images with few FAST corners (4 with valid depth): summary.md (and cdf.png's
  title) said "2 frames, 50 samples", the number asked, while per_frame.csv said every frame had 4. They say
  "50 samples asked, 4 used" now (a range where frames differ), and summary.json of evaluate and batch holds
  `samples_used` (min, max, mean) beside the `samples` asked;
- per_frame.csv did not say how many pixels each frame was scored on: a frame whose ground truth has one valid pixel
  weighed as much in the per-image mean as one of 1728, with nothing in the report to tell. evaluate's and batch's
  per_frame.csv (and batch's metrics.json, evaluate's summary.json rows) have `gt_pixels` now; the metrics equal a
  recomputation from batch's depth.npy and gt.npy;
- a frame file whose name holds a newline and does not load: failures.csv's reason was cut at the newline
  ("/data/rgb/a"), without the cause; the reason is the whole message on one line now ("... a b.png: not a readable
  RGB image ...");
- `evaluate` on a frame folder whose depth PNGs are all 0: "has no ground-truth depth to score against (a COLMAP
  model: a depth/ folder beside images/, or --gt DIR)", a hint for another kind of dataset; it says how many frames
  were read and that none has a depth above 0 (a COLMAP model keeps its hint);
- a frame named with a carriage return (`a\\rb.png`): per_frame.csv and failures.csv wrote the name unquoted (csv's
  minimal quoting with "\\n" line ends leaves a \\r bare), and a CSV reader split the row in two at it; such a row
  is written quoted now and reads back as one row with the frame's name (evaluate and batch);
- `evaluate --on-error stop` whose first frame fails: summary.json said `"frames": 3` (with `"completed": 0`), where
  every other evaluate summary.json counts the frames scored under `frames` (a reader took 3 frames as scored); it
  says 0 now, the failed and not-run frames named as before.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from cli_frames import digest, invoke, refused
from tiny_inputs import write_gradient_frames

from depthkit.evaluation import run_words
from depthkit.io.images import write_depth_png, write_png
from depthkit.metrics import compute_metrics

W, H = 48, 36


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("task", ["evaluate", "batch"])
def test_fewer_keypoints_than_asked_are_reported_as_used(tmp_path: Path, task: str) -> None:
    ds = write_gradient_frames(tmp_path / "ds", 2, W, H)
    for f in (ds / "rgb").glob("*.png"):  # one bright rectangle: a few corners only
        img = np.zeros((H, W, 3), np.uint8)
        img[10:20, 12:30] = 255
        write_png(f, img)
    out = tmp_path / "out"
    result = invoke(tmp_path, task, tmp_path / "linear.yaml", "--dataset", ds, "--sampler", "keypoints",
                    "--samples", 50, "--out", out)
    assert result.exit_code == 0, result.output
    used = [int(r["samples"]) for r in rows(out / "per_frame.csv")]
    assert 0 < min(used) <= max(used) < 50
    summary = json.loads((out / "summary.json").read_text())
    assert summary["samples_used"] == {"min": min(used), "max": max(used), "mean": pytest.approx(np.mean(used))}
    if task == "evaluate":
        span = f"{min(used)}" if min(used) == max(used) else f"{min(used)}–{max(used)}"
        assert f"2 frames, 50 samples asked, {span} used, seed 0" in (out / "summary.md").read_text()
    assert run_words({"frames": 3, "samples": 200, "samples_used": {"min": 200, "max": 200}})[1] == "200 samples"
    assert run_words({"frames": 3, "samples": 200, "samples_used": {"min": 150, "max": 200}})[1] == \
        "200 samples asked, 150–200 used"


def test_per_frame_csv_counts_the_scored_pixels_and_its_metrics_are_the_frames(tmp_path: Path) -> None:
    ds = write_gradient_frames(tmp_path / "ds", 3, W, H)
    one = np.zeros((H, W), np.float32)
    one[10, 10] = 2.0  # frame 0001: one valid ground-truth pixel
    write_depth_png(ds / "depth" / "0001.png", one)
    ev, b = tmp_path / "ev", tmp_path / "b"
    for task, out in (("evaluate", ev), ("batch", b)):
        result = invoke(tmp_path, task, tmp_path / "linear.yaml", "--dataset", ds, "--samples", 1, "--out", out)
        assert result.exit_code == 0, result.output
    ev_rows, b_rows = rows(ev / "per_frame.csv"), rows(b / "per_frame.csv")
    assert [r["gt_pixels"] for r in ev_rows] == [r["gt_pixels"] for r in b_rows] == [str(W * H), "1", str(W * H)]
    summary = json.loads((ev / "summary.json").read_text())
    assert [r["gt_pixels"] for r in summary["per_frame"]] == [W * H, 1, W * H]
    for er, br in zip(ev_rows, b_rows, strict=True):  # the numbers are those of the frame's own depth and gt
        name = br["frame"]
        assert json.loads((b / name / "metrics.json").read_text())["gt_pixels"] == int(br["gt_pixels"])
        m = compute_metrics(np.load(b / name / "depth.npy"), np.load(b / name / "gt.npy"))
        for k in ("mae", "rmse", "delta1", "irmse"):
            assert float(br[k]) == pytest.approx(m[k], abs=1e-6) and float(er[k]) == pytest.approx(m[k], abs=1e-6)
    assert summary["mae"] == pytest.approx(np.mean([float(r["mae"]) for r in ev_rows]), abs=1e-6)


def test_a_failure_reason_keeps_the_cause_after_a_newline_in_the_file_name(tmp_path: Path) -> None:
    ds = write_gradient_frames(tmp_path / "ds", 2, W, H)
    for sub in ("rgb", "depth"):
        (ds / sub / "0001.png").rename(ds / sub / "a\nb.png")
    (ds / "rgb" / "a\nb.png").write_bytes(b"not a png")
    out = tmp_path / "out"
    result = invoke(tmp_path, "evaluate", tmp_path / "linear.yaml", "--dataset", ds, "--samples", 20, "--out", out)
    assert result.exit_code == 1
    (failure,) = rows(out / "failures.csv")
    assert failure["frame"] == "a\nb" and failure["stage"] == "load"
    assert "\n" not in failure["reason"] and "a b.png: not a readable RGB image" in failure["reason"], failure
    assert [r["frame"] for r in rows(out / "per_frame.csv")] == ["0000"]


def test_no_ground_truth_in_a_frame_folder_gets_no_colmap_hint(tmp_path: Path) -> None:
    ds = write_gradient_frames(tmp_path / "ds", 2, W, H)
    for f in (ds / "depth").glob("*.png"):
        write_depth_png(f, np.zeros((H, W), np.float32))
    before = digest(ds)
    line = refused(tmp_path, ds, 1, ["evaluate", tmp_path / "linear.yaml", "--dataset", ds, "--out",
                                     tmp_path / "out"],
                   "has no ground-truth depth to score against", "(2 of 2 frames read, none with a depth above 0)")
    assert "COLMAP" not in line and digest(ds) == before


def test_a_stopped_evaluate_that_scored_nothing_counts_no_frame(tmp_path: Path) -> None:
    ds = write_gradient_frames(tmp_path / "ds", 3, W, H)
    (ds / "rgb" / "0000.png").write_bytes(b"not a png")
    out = tmp_path / "out"
    result = invoke(tmp_path, "evaluate", tmp_path / "linear.yaml", "--dataset", ds, "--samples", 20, "--out", out,
                    "--on-error", "stop")
    assert result.exit_code == 1
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["frames"], summary["completed"], summary["metrics"]) == (0, 0, None)
    assert (summary["failed"], summary["not_run"]) == (["0000"], ["0001", "0002"])


@pytest.mark.parametrize("task", ["evaluate", "batch"])
def test_a_carriage_return_in_a_frame_name_keeps_its_csv_row_whole(tmp_path: Path, task: str) -> None:
    ds = write_gradient_frames(tmp_path / "ds", 3, W, H)
    for sub in ("rgb", "depth"):
        (ds / sub / "0001.png").rename(ds / sub / "a\rb.png")
        (ds / sub / "0002.png").rename(ds / sub / "c\rd.png")
    (ds / "rgb" / "c\rd.png").write_bytes(b"not a png")
    out = tmp_path / "out"
    result = invoke(tmp_path, task, tmp_path / "linear.yaml", "--dataset", ds, "--samples", 20, "--out", out)
    assert result.exit_code == 1
    done = rows(out / "per_frame.csv")
    assert [r["frame"] for r in done] == ["0000", "a\rb"] and float(done[1]["mae"]) >= 0
    assert [(r["frame"], r["stage"]) for r in rows(out / "failures.csv")] == [("c\rd", "load")]
