"""The sensors options on the command line: --sampler/--beams, --protocol kitti, --save-images, output options,
and their bad input (one stderr line naming the file or option)."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner
from test_bad_input import assert_one_line_error, run_args  # tests/cli is on sys.path (pytest rootdir-relative import)

from depthkit.cli.main import main


def invoke(args: list[str]):
    return CliRunner().invoke(main, args, catch_exceptions=False)


def test_run_draws_lidar_samples_from_gt(tmp_path, plane_frame, linear_pipeline) -> None:
    out = tmp_path / "out"
    args = ["run", str(linear_pipeline), "--rgb", str(plane_frame["rgb"]), "--gt", str(plane_frame["gt"]),
            "--intrinsics", str(plane_frame["intrinsics"]), "--sampler", "lidar", "--beams", "16",
            "--elevation", "-20,10", "--out", str(out), "--no-preview"]
    result = invoke(args)
    assert result.exit_code == 0, result.output
    report = json.loads((out / "metrics.json").read_text())
    assert report["sampling"] == {"sampler": "lidar", "samples": None, "seed": 0, "beams": 16,
                                  "elevation": [-20.0, 10.0]}
    pts = np.loadtxt(out / "sparse.csv", delimiter=",", skiprows=1)
    assert pts.shape[0] == report["samples"] > 16
    assert len(np.unique(pts[pts[:, 0] == 31, 1])) <= 16  # the column next to the principal point: one row per beam
    assert not (out / "preview.png").exists()


@pytest.mark.parametrize("extra, code, needles", [
    (["--sampler", "lidar", "--beams", "0"], 2, ["--beams", "LiDAR beams in 1..4096, got 0"]),
    (["--sampler", "lidar", "--beams", "99999999"], 2, ["--beams", "LiDAR beams in 1..4096, got 99999999"]),
    (["--depth-png-scale", "0"], 2, ["--depth-png-scale", "positive number"]),
    (["--beams", "8"], 2, ["--beams: only applies to --sampler lidar"]),
    (["--sampler", "keypoints"], 2, ["--sparse", "and --sampler keypoints both set the sparse input"]),
    (["--elevation", "5,-5", "--sampler", "lidar"], 2, ["--elevation", "LOW < HIGH"]),
])
def test_run_bad_sampler_and_output_options(tmp_path, plane_frame, linear_pipeline, extra, code, needles) -> None:
    out = tmp_path / "out"
    assert_one_line_error(invoke(run_args(linear_pipeline, plane_frame, out) + extra), code, *needles)
    assert not out.exists()


def test_drawn_sampler_needs_ground_truth(tmp_path, plane_frame, linear_pipeline) -> None:
    out = tmp_path / "out"
    args = ["run", str(linear_pipeline), "--rgb", str(plane_frame["rgb"]),
            "--intrinsics", str(plane_frame["intrinsics"]), "--sampler", "keypoints", "--out", str(out)]
    assert_one_line_error(invoke(args), 2, "--sampler keypoints: needs --gt")
    assert not out.exists()


@pytest.mark.data
def test_evaluate_kitti_protocol_lidar_and_images(tmp_path, kitti_dir, linear_pipeline) -> None:
    out = tmp_path / "ev"
    result = invoke(["-q", "evaluate", str(linear_pipeline), "--dataset", str(kitti_dir), "--protocol", "kitti",
                     "--sampler", "lidar", "--beams", "32", "--save-images", "--limit", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sampling"] == {"samples": None, "seed": 0, "sampler": "lidar", "beams": 32}
    assert summary["dataset"]["protocol"] == "kitti"
    assert summary["kitti"]["mae_mm"] == pytest.approx(summary["mae"] * 1000) and summary["kitti"]["frames"] == 1
    assert "| KITTI devkit | mae_mm (mm)" in result.output and "KITTI devkit" in (out / "summary.md").read_text()
    frame = out / "frames" / "0000000005"
    for name in ("depth.png", "depth_color.png", "error.png", "overlay.png", "depth_colorbar.png"):
        assert (frame / name).is_file(), name
    manifest = json.loads((frame / "manifest.json").read_text())
    assert "overlay.png" in manifest["files"]
    images = json.loads((frame / "record.json").read_text())["images"]
    assert images["depth_png_scale"] == 256.0 and images["color_maps"]["depth_color.png"]["max_m"] == 80.0
    assert images["color_maps"]["error.png"]["max_m"] > 0  # the error map's scale is recorded


@pytest.mark.data
def test_sampler_dataset_without_sparse_input(tmp_path, kitti_dir, linear_pipeline) -> None:
    out = tmp_path / "ev"
    result = invoke(["evaluate", str(linear_pipeline), "--dataset", str(kitti_dir), "--sampler", "dataset",
                     "--limit", "1", "--on-error", "stop", "--out", str(out)])
    assert_one_line_error(result, 1, "--sampler dataset", "has no sparse input")


@pytest.mark.data
def test_broken_tum_folder_is_one_line(tmp_path, tum_dir, linear_pipeline) -> None:
    seq = tmp_path / "rgbd_dataset_freiburg1_rpy"
    (seq / "rgb").mkdir(parents=True)
    (seq / "depth").mkdir()
    for lst in ("depth.txt", "groundtruth.txt"):
        shutil.copy(tum_dir / lst, seq / lst)
    (seq / "rgb.txt").write_text("# color images\n1305031229.628753\n")  # no file name on line 2
    result = invoke(["evaluate", str(linear_pipeline), "--dataset", str(seq), "--out", str(tmp_path / "ev")])
    assert_one_line_error(result, 1, "rgb.txt:2")


def test_camera_intrinsic_json_of_the_wrong_shape(tmp_path, linear_pipeline) -> None:
    import cv2

    root = tmp_path / "o3d"
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    cv2.imwrite(str(root / "color" / "0.png"), np.zeros((4, 4, 3), np.uint8))
    cv2.imwrite(str(root / "depth" / "0.png"), np.full((4, 4), 900, np.uint16))
    (root / "camera_intrinsic.json").write_text(json.dumps({"width": 4, "height": 4, "intrinsic_matrix": [1, 0, 0, 1]}))
    result = invoke(["evaluate", str(linear_pipeline), "--dataset", str(root), "--out", str(tmp_path / "ev")])
    assert_one_line_error(result, 1, "camera_intrinsic.json", "intrinsic_matrix must be a flat list of 9 numbers")
