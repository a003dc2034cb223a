"""Hostile cases of what `run`, `evaluate` and `batch` compute and write (metrics, summaries, images, manifests): each
case was accepted with a wrong or misleading output and exit 0 before (the docstring of each test says how).

Every dataset or frame is built here, a few pixels large; every JSON file is read with a strict parser.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames

from depthkit.cli.main import main
from depthkit.io.images import write_png


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def strict_json(path: Path):
    """`path` parsed as RFC 8259 JSON (NaN / Infinity refused), with no value that was written as null for it."""
    def refuse(constant: str):
        raise ValueError(f"{path}: {constant}")

    data = json.loads(path.read_text(), parse_constant=refuse)
    assert not (isinstance(data, dict) and "not_finite" in data), (path, data.get("not_finite"))
    return data


def every_json(folder: Path) -> None:
    for path in folder.rglob("*.json"):
        strict_json(path)


def colours(path: Path) -> int:
    """How many distinct colours the PNG at `path` holds."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return len(np.unique(img.reshape(-1, 3), axis=0))


def one_frame(folder: Path, gt: np.ndarray, pred: np.ndarray | None = None) -> list[str]:
    """A frame of `gt`'s size (rgb, sparse = every 2nd gt pixel, intrinsics, gt; `pred` as a predict.file
    prediction) in `folder`; returns the `run` arguments before --out."""
    h, w = gt.shape
    folder.mkdir(parents=True, exist_ok=True)
    v, u = np.mgrid[0:h, 0:w]
    write_png(folder / "rgb.png", np.stack([(u * 5) % 256, (v * 7) % 256, np.full_like(u, 90)], -1).astype(np.uint8))
    np.save(folder / "gt.npy", gt.astype(np.float32))
    sparse = np.zeros_like(gt, dtype=np.float32)
    sparse[::2, ::2] = gt[::2, ::2]
    np.save(folder / "sparse.npy", sparse)
    (folder / "intrinsics.json").write_text(json.dumps({"fx": 40.0, "fy": 40.0, "cx": w / 2 - 0.5, "cy": h / 2 - 0.5,
                                                        "width": w, "height": h}))
    if pred is None:
        (folder / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    else:
        np.save(folder / "pred.npy", pred.astype(np.float32))
        (folder / "p.yaml").write_text(f"- {{stage: predict, plugin: file, params: {{path: '{folder}/pred.npy'}}}}\n")
    return ["-q", "run", folder / "p.yaml", "--rgb", folder / "rgb.png", "--sparse", folder / "sparse.npy",
            "--intrinsics", folder / "intrinsics.json", "--gt", folder / "gt.npy", "--no-meshes", "--no-preview"]


def tilted(h: int = 12, w: int = 16) -> np.ndarray:
    v, u = np.mgrid[0:h, 0:w]
    return (1.5 + 0.02 * u + 0.01 * v).astype(np.float32)


# -- colour maps --------------------------------------------------------------------------------------
def test_a_tiny_color_max_is_recorded_as_given_not_rounded_to_zero(tmp_path):
    """--color-max 0.00001: metrics.json said the depth colour map ran 0..0 m (the range rounded to 4 decimals), and
    so did the legend; an exact prediction's error map was recorded as 0..0 m too (its 1 µm floor rounded away)."""
    gt = tilted()
    out = tmp_path / "out"
    result = cli(*one_frame(tmp_path / "in", gt, pred=gt), "--color-max", "0.00001", "--out", out)
    assert result.exit_code == 0, result.output
    maps = strict_json(out / "metrics.json")["color_maps"]
    assert maps["depth_color.png"]["max_m"] == 1e-05 and maps["depth_color.png"]["range"] == "--color-max"
    assert maps["error.png"]["max_m"] == 1e-06 and maps["confidence.png"]["max_m"] == 1e-06
    every_json(out)


def test_one_extreme_pixel_of_a_small_frame_does_not_make_its_colour_maps_one_colour(tmp_path):
    """A 5x5 prediction with one pixel at 900 m: the 99th percentile, interpolated between the two largest of 25
    values, put the depth colour range at 684 m (every other pixel the same blue) and the error map's at 684 m (every
    other pixel black); now the range is one of the values (the second largest here)."""
    v, u = np.mgrid[0:5, 0:5]
    gt = (2.0 + 0.05 * u + 0.01 * v).astype(np.float32)
    pred = gt + 0.01 * (u - 2)
    pred[2, 2] = 900.0
    out = tmp_path / "out"
    result = cli(*one_frame(tmp_path / "in", gt, pred), "--depth-png-scale", "50", "--out", out)
    assert result.exit_code == 0, result.output
    maps = strict_json(out / "metrics.json")["color_maps"]
    assert maps["depth_color.png"]["max_m"] == round(float(np.sort(pred.ravel())[-2]), 4)
    assert maps["error.png"]["max_m"] == round(float(np.sort(np.abs(pred - gt).ravel())[-2]), 4)
    assert colours(out / "depth_color.png") >= 20 and colours(out / "error.png") >= 4


# -- resume -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["evaluate", "batch"])
def test_resume_runs_again_a_frame_whose_prediction_file_changed(tmp_path, command):
    """predict.file with `path: preds/{name}.npy`: after one prediction file was replaced, --resume kept the frame's
    old results (MAE 0 against a prediction now 3 m off), exit 0: a frame's manifest recorded only the dataset's
    files. Now it records every file a stage's parameter names too."""
    ds = write_gradient_frames(tmp_path / "ds", 2)
    (tmp_path / "preds").mkdir()
    v, u = np.mgrid[0:36, 0:48]
    for i in range(2):
        np.save(tmp_path / "preds" / f"{i:04d}.npy", (1.5 + 0.2 * i + 0.01 * u + 0.005 * v).astype(np.float32))
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"- {{stage: predict, plugin: file, params: {{path: '{tmp_path}/preds/{{name}}.npy'}}}}\n")
    out = tmp_path / "out"
    args = ["-q", command, pipe, "--dataset", ds, "--out", out, *(["--no-meshes"] if command == "batch" else [])]

    def maes() -> list[float]:
        summary = strict_json(out / "summary.json")
        return [round(row["mae"], 3) for row in summary["per_frame"]]

    assert cli(*args).exit_code == 0 and maes() == [0.0, 0.0]
    np.save(tmp_path / "preds" / "0001.npy", np.full((36, 48), 5.0, np.float32))
    result = cli(*args, "--resume")
    assert result.exit_code == 0, result.output
    assert maes()[0] == 0.0 and maes()[1] == pytest.approx(2.98, abs=0.01)
    assert strict_json(out / "timings.json")["skipped"] == 1
    every_json(out)


# -- summaries ----------------------------------------------------------------------------------------
def with_own_sparse(ds: Path, count: int) -> Path:
    """`ds` (`write_gradient_frames`) given a sparse/ folder of its own (every 4th pixel of its depth, .npy metres)."""
    (ds / "sparse").mkdir()
    v, u = np.mgrid[0:36, 0:48]
    for i in range(count):
        d = (1.5 + 0.2 * i + 0.01 * u + 0.005 * v).astype(np.float32)
        s = np.zeros_like(d)
        s[::4, ::4] = d[::4, ::4]
        np.save(ds / "sparse" / f"{i:04d}.npy", s)
    return ds


def test_batch_says_which_frames_its_mean_metrics_leave_out(tmp_path):
    """A frame whose ground truth is 0 everywhere (its own sparse input given): summary.json's `metrics` were the mean
    over the other two frames, with `frames: 3, completed: 3, failed: []` and nothing saying one was left out."""
    from depthkit.io.images import write_depth_png

    ds = with_own_sparse(write_gradient_frames(tmp_path / "ds", 3), 3)
    write_depth_png(ds / "depth" / "0001.png", np.zeros((36, 48), np.float32))
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    out = tmp_path / "out"
    result = cli("-q", "batch", tmp_path / "p.yaml", "--dataset", ds, "--out", out, "--no-meshes")
    assert result.exit_code == 0, result.output
    summary = strict_json(out / "summary.json")
    assert (summary["completed"], summary["measured"], summary["not_measured"]) == (3, 2, ["0001"])
    rows = {r["frame"]: r for r in summary["per_frame"]}
    assert summary["metrics"]["mae"] == pytest.approx((rows["0000"]["mae"] + rows["0002"]["mae"]) / 2)
    assert "mae" not in rows["0001"] and strict_json(out / "0001" / "metrics.json")["metrics"] == {}
    every_json(out)


@pytest.mark.parametrize("command", ["evaluate", "batch"])
def test_a_stopped_runs_summary_names_the_frames_it_did_not_reach(tmp_path, command):
    """--on-error stop at frame 0001 of 3: evaluate's summary.json said `frames: 1, failed: [0001]` and nothing of
    frame 0002, whose absence from the means went unsaid; now `not_run` lists it (and summary.md says so)."""
    ds = with_own_sparse(write_gradient_frames(tmp_path / "ds", 3), 3)
    (ds / "sparse" / "0001.npy").write_bytes(b"not an array")
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    out = tmp_path / "out"
    extra = ["--no-meshes"] if command == "batch" else ["--sampler", "dataset"]
    result = cli("-q", command, tmp_path / "p.yaml", "--dataset", ds, "--out", out, "--on-error", "stop", *extra)
    assert result.exit_code == 1 and "stopped: --on-error stop" in result.stderr
    summary = strict_json(out / "summary.json")
    assert summary["failed"] == ["0001"] and summary["not_run"] == ["0002"]
    assert [r["frame"] for r in summary["per_frame"]] == ["0000"]
    if command == "evaluate":
        assert "1 frame, 1 failed (see failures.csv), 1 not run (the run stopped)" in (out / "summary.md").read_text()
    every_json(out)


# -- metrics ------------------------------------------------------------------------------------------
def test_metrics_of_a_nan_prediction_or_an_infinite_gt_are_numbers():
    """compute_metrics: a NaN prediction at a gt pixel made RMSE, MAE, REL, iRMSE and iMAE NaN (written as null), and
    an infinite gt pixel counted as valid (NaN REL); now a non-finite prediction is a hole (an error, as ≤ 0 is) and
    an infinite gt is no measurement, as in kitti_metrics."""
    from depthkit.metrics import compute_metrics

    gt = np.array([[1.0, 2.0], [np.inf, 2.0]])
    pred = np.array([[np.nan, 2.0], [1.0, 2.0]])
    m = compute_metrics(pred, gt)
    assert all(np.isfinite(v) for v in m.values())
    assert m == compute_metrics(np.array([[0.0, 2.0], [1.0, 2.0]]), np.array([[1.0, 2.0], [0.0, 2.0]]))
    assert (m["mae"], m["delta1"]) == (pytest.approx(1 / 3), pytest.approx(2 / 3))
