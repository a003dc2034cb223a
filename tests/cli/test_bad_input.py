"""Every user mistake: one line on stderr naming the file or field, exit 2 (usage) or 1 (data), no output."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from depthkit.cli.main import main


def invoke(args: list[str]):
    return CliRunner().invoke(main, args, catch_exceptions=False)


def run_args(pipeline: Path, frame: dict[str, Path], out: Path, **override: str) -> list[str]:
    inputs = {"rgb": frame["rgb"], "sparse": frame["sparse"], "intrinsics": frame["intrinsics"]}
    inputs.update(override)
    args = ["run", str(pipeline)]
    for key, value in inputs.items():
        args += [f"--{key.replace('_', '-')}", str(value)]
    return args + ["--out", str(out)]


def assert_one_line_error(result, code: int, *needles: str) -> None:
    assert result.exit_code == code, (result.exit_code, result.output)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


def test_good_run_writes_outputs(tmp_path, plane_frame, linear_pipeline) -> None:
    out = tmp_path / "out"
    result = invoke(run_args(linear_pipeline, plane_frame, out, gt=plane_frame["gt"]))
    assert result.exit_code == 0, result.output
    for name in ("depth.png", "depth.npy", "depth_color.png", "error.png", "metrics.json"):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["metrics"]["final"]["mae"] < 0.01  # linear interpolation of a plane is exact inside the hull
    assert not list(tmp_path.glob(".out.*staging-*"))


@pytest.mark.parametrize("field", ["rgb", "sparse", "intrinsics"])
def test_missing_file(tmp_path, plane_frame, linear_pipeline, field) -> None:
    out = tmp_path / "out"
    missing = tmp_path / f"nope_{field}.png"
    result = invoke(run_args(linear_pipeline, plane_frame, out, **{field: missing}))
    assert_one_line_error(result, 1, str(missing), "not found")
    assert not out.exists()


def test_unreadable_rgb(tmp_path, plane_frame, linear_pipeline) -> None:
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png at all")
    out = tmp_path / "out"
    assert_one_line_error(invoke(run_args(linear_pipeline, plane_frame, out, rgb=bad)), 1, str(bad),
                          "not a readable RGB image")
    assert not out.exists()


def test_depth_png_wrong_dtype(tmp_path, plane_frame, linear_pipeline) -> None:
    bad = tmp_path / "sparse8.png"
    cv2.imwrite(str(bad), np.full((48, 64), 3, np.uint8))
    out = tmp_path / "out"
    assert_one_line_error(invoke(run_args(linear_pipeline, plane_frame, out, sparse=bad)), 1, str(bad), "uint16")
    assert not out.exists()


def test_size_mismatch(tmp_path, plane_frame, linear_pipeline) -> None:
    bad = tmp_path / "small.png"
    cv2.imwrite(str(bad), np.full((10, 12), 3000, np.uint16))
    out = tmp_path / "out"
    assert_one_line_error(invoke(run_args(linear_pipeline, plane_frame, out, sparse=bad)), 1, str(bad),
                          "does not match")
    gt_bad = invoke(run_args(linear_pipeline, plane_frame, out, gt=bad))
    assert_one_line_error(gt_bad, 1, str(bad), "does not match")
    assert not out.exists()


def test_label_size_mismatch(tmp_path, plane_frame, linear_pipeline) -> None:
    bad = tmp_path / "labels.png"
    cv2.imwrite(str(bad), np.ones((10, 12), np.uint8))
    out = tmp_path / "out"
    assert_one_line_error(invoke(run_args(linear_pipeline, plane_frame, out, labels=bad)), 1, str(bad), "label")
    assert not out.exists()


def test_intrinsics_outside_image(tmp_path, plane_frame, linear_pipeline) -> None:
    bad = tmp_path / "k.json"
    bad.write_text(json.dumps({"fx": 60, "fy": 60, "cx": 500, "cy": 20, "width": 64, "height": 48}))
    out = tmp_path / "out"
    assert_one_line_error(invoke(run_args(linear_pipeline, plane_frame, out, intrinsics=bad)), 1, str(bad), "outside")
    wrong_size = tmp_path / "k2.json"
    wrong_size.write_text(json.dumps({"fx": 60, "fy": 60, "cx": 30, "cy": 20, "width": 640, "height": 480}))
    assert_one_line_error(invoke(run_args(linear_pipeline, plane_frame, out, intrinsics=wrong_size)), 1,
                          str(wrong_size), "640x480")
    missing_field = tmp_path / "k3.json"
    missing_field.write_text(json.dumps({"fx": 60, "fy": 60, "width": 64, "height": 48}))
    assert_one_line_error(invoke(run_args(linear_pipeline, plane_frame, out, intrinsics=missing_field)), 1, "cx, cy")
    assert not out.exists()


@pytest.mark.parametrize("value,needle", [(np.nan, "NaN"), (np.inf, "NaN or infinite"), (-1.0, "negative")])
def test_bad_depth_values(tmp_path, plane_frame, linear_pipeline, value, needle) -> None:
    sparse = np.zeros((48, 64), np.float32)
    sparse[10, 10], sparse[20, 30], sparse[40, 5] = 2.0, 2.5, value
    bad = tmp_path / "sparse.npy"
    np.save(bad, sparse)
    out = tmp_path / "out"
    assert_one_line_error(invoke(run_args(linear_pipeline, plane_frame, out, sparse=bad)), 1, str(bad), needle)
    assert not out.exists()


def test_zero_sparse_samples(tmp_path, plane_frame, linear_pipeline) -> None:
    bad = tmp_path / "empty.png"
    cv2.imwrite(str(bad), np.zeros((48, 64), np.uint16))
    out = tmp_path / "out"
    assert_one_line_error(invoke(run_args(linear_pipeline, plane_frame, out, sparse=bad)), 1, str(bad),
                          "no sparse depth samples")
    csv = tmp_path / "empty.csv"
    csv.write_text("u,v,depth\n")
    assert_one_line_error(invoke(run_args(linear_pipeline, plane_frame, out, sparse=csv)), 1, str(csv),
                          "no sparse points")
    assert not out.exists()


def test_sparse_point_outside_image(tmp_path, plane_frame, linear_pipeline) -> None:
    csv = tmp_path / "pts.csv"
    csv.write_text("u,v,depth\n3,4,2.0\n100,4,2.0\n")
    out = tmp_path / "out"
    assert_one_line_error(invoke(run_args(linear_pipeline, plane_frame, out, sparse=csv)), 1, str(csv), "point 2",
                          "outside")


def test_unknown_plugin(tmp_path, plane_frame) -> None:
    pipe = tmp_path / "p.yaml"
    pipe.write_text("- {stage: predict, plugin: lineer}\n")
    out = tmp_path / "out"
    result = invoke(run_args(pipe, plane_frame, out))
    assert_one_line_error(result, 2, "unknown predict plugin 'lineer'", "installed:", "did you mean 'linear'")
    assert not out.exists()
    assert_one_line_error(invoke(["validate", str(pipe)]), 2, "lineer")


def test_unknown_stage(tmp_path, plane_frame) -> None:
    pipe = tmp_path / "p.yaml"
    pipe.write_text("- {stage: predikt, plugin: linear}\n")
    assert_one_line_error(invoke(["validate", str(pipe)]), 2, "unknown stage 'predikt'", "did you mean 'predict'")


def test_unknown_parameter(tmp_path, plane_frame, linear_pipeline) -> None:
    out = tmp_path / "out"
    result = invoke(run_args(linear_pipeline, plane_frame, out) + ["--set", "predict.itertions=3"])
    assert_one_line_error(result, 2, "predict.linear", "unknown parameter 'itertions'")
    assert not out.exists()


def test_wrong_parameter_type(tmp_path, plane_frame) -> None:
    pipe = tmp_path / "p.yaml"
    pipe.write_text("- {stage: segment, plugin: felzenszwalb, params: {scale: many}}\n"
                    "- {stage: predict, plugin: linear}\n")
    assert_one_line_error(invoke(["validate", str(pipe)]), 2, "segment.felzenszwalb", "'scale'", "many")


def test_stage_lacks_requirement(tmp_path, plane_frame) -> None:
    pipe = tmp_path / "p.yaml"
    pipe.write_text("- {stage: edge, plugin: canny}\n- {stage: predict, plugin: linear}\n")
    out = tmp_path / "out"
    result = invoke(run_args(pipe, plane_frame, out))
    assert_one_line_error(result, 2, "stage 1 (edge.canny) requires labels")
    assert not out.exists()


def test_malformed_pipeline_files(tmp_path) -> None:
    missing = tmp_path / "missing.yaml"
    assert_one_line_error(invoke(["validate", str(missing)]), 2, str(missing), "not found")
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("- {stage: predict, plugin: [\n")
    assert_one_line_error(invoke(["validate", str(bad_yaml)]), 2, str(bad_yaml), "not valid YAML")
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert_one_line_error(invoke(["validate", str(empty)]), 2, "non-empty list of stages")
    no_plugin = tmp_path / "np.yaml"
    no_plugin.write_text("- {stage: predict}\n")
    assert_one_line_error(invoke(["validate", str(no_plugin)]), 2, "stage 1", "missing 'plugin'")


def test_missing_inputs_is_usage_error(tmp_path, linear_pipeline) -> None:
    result = invoke(["run", str(linear_pipeline), "--out", str(tmp_path / "out")])
    assert_one_line_error(result, 2, "--rgb", "--sparse", "--intrinsics")
