"""The commands a user types: plugins, validate, the chained form, evaluate, batch."""
from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from depthkit.cli.main import main


def invoke(args: list[str]):
    return CliRunner().invoke(main, args, catch_exceptions=False)


def test_version_and_help() -> None:
    import depthkit

    assert depthkit.__version__ in invoke(["--version"]).output
    result = invoke(["--help"])
    assert result.exit_code == 0 and "evaluate" in result.output and "plugins" in result.output


def test_every_help_page_states_only_real_ranges() -> None:
    """An unbounded number option has no range in --help (click's own range text printed 'x<=None' there)."""
    for name in main.commands:
        shown = invoke([name, "--help"])
        assert shown.exit_code == 0, name
        assert "None" not in shown.output, name
    assert "[x>=1]" in invoke(["sfm", "--help"]).output  # a bounded one keeps its range


def test_plugins_list_pattern_and_show() -> None:
    result = invoke(["plugins", "list", "predict.*"])
    assert result.exit_code == 0
    lines = result.output.strip().splitlines()
    assert lines and all(line.startswith("predict.") for line in lines)
    shown = invoke(["plugins", "show", "segment.felzenszwalb"])
    assert shown.exit_code == 0
    assert "requires: rgb" in shown.output and "provides: labels" in shown.output and "scale (" in shown.output
    none = invoke(["plugins", "list", "nothing-like-this*"])
    assert none.exit_code == 1 and "no plugin matches" in none.stderr


def test_validate_prints_resolved_parameters(tmp_path) -> None:
    pipe = tmp_path / "p.yaml"
    pipe.write_text("- {stage: segment, plugin: felzenszwalb}\n- {type: edge.canny}\n"
                    "- {stage: predict, plugin: linear}\n")
    result = invoke(["validate", str(pipe), "--set", "segment.scale=123"])
    assert result.exit_code == 0, result.output
    assert "1. segment.felzenszwalb(" in result.stdout and "scale=123" in result.stdout
    assert "valid (3 stages)" in result.stderr


def test_chained_subcommands_match_pipeline_run(tmp_path, plane_frame, linear_pipeline) -> None:
    common = ["--rgb", str(plane_frame["rgb"]), "--sparse", str(plane_frame["sparse"]), "--intrinsics",
              str(plane_frame["intrinsics"])]
    chained = invoke(["load", *common, "segment", "--plugin", "felzenszwalb", "-p", "scale=50",
                      "predict", "--plugin", "linear", "export", "--out", str(tmp_path / "a"), "--no-meshes"])
    assert chained.exit_code == 0, chained.output
    pipe = tmp_path / "p.yaml"
    pipe.write_text("- {stage: segment, plugin: felzenszwalb, params: {scale: 50}}\n"
                    "- {stage: predict, plugin: linear}\n")
    run = invoke(["run", str(pipe), *common, "--out", str(tmp_path / "b"), "--no-meshes"])
    assert run.exit_code == 0, run.output
    assert np.array_equal(np.load(tmp_path / "a" / "depth.npy"), np.load(tmp_path / "b" / "depth.npy"))
    assert (tmp_path / "a" / "labels.png").is_file()


def test_chain_errors(tmp_path, plane_frame) -> None:
    common = ["--rgb", str(plane_frame["rgb"]), "--sparse", str(plane_frame["sparse"]), "--intrinsics",
              str(plane_frame["intrinsics"])]
    no_export = invoke(["load", *common, "predict", "--plugin", "linear"])
    assert no_export.exit_code == 2 and "export --out" in no_export.stderr
    bad = invoke(["load", *common, "edge", "--plugin", "canny", "export", "--out", str(tmp_path / "o")])
    assert bad.exit_code == 2 and "requires labels" in bad.stderr
    assert not (tmp_path / "o").exists()


def test_evaluate_on_real_nyu_frames(tmp_path, nyu_dir) -> None:
    pipe = tmp_path / "p.yaml"
    pipe.write_text("- {stage: predict, plugin: linear}\n")
    out = tmp_path / "eval"
    result = invoke(["-q", "evaluate", str(pipe), "--dataset", str(nyu_dir), "--samples", "200", "--seed", "0",
                     "--limit", "3", "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    for key in ("frames", "samples", "seed", "failed", "mae", "rmse", "rel", "delta1", "delta2", "delta3", "pooled"):
        assert key in summary, key
    assert "seconds_per_frame" in json.loads((out / "timings.json").read_text())  # timing lives in timings.json only
    assert summary["frames"] == 3 and summary["samples"] == 200 and summary["seed"] == 0
    # linear interpolation of 200 NYU samples: errors of about a decimetre, nowhere near 0 or metres
    assert 0.02 < summary["mae"] < 0.3 and summary["rmse"] >= summary["mae"]
    assert set(summary["pooled"]) >= {"mae", "rmse", "rel", "delta1"}
    rows = (out / "per_frame.csv").read_text().splitlines()
    assert rows[0].startswith("frame,rmse,mae") and len(rows) == 4
    assert (out / "cdf.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "per-image mean" in (out / "summary.md").read_text()
    again = invoke(["-q", "evaluate", str(pipe), "--dataset", str(nyu_dir), "--limit", "3", "--out",
                    str(tmp_path / "e2")])
    assert again.exit_code == 0, again.stderr
    assert json.loads((tmp_path / "e2" / "summary.json").read_text())["mae"] == summary["mae"]


def test_evaluate_bad_dataset(tmp_path) -> None:
    pipe = tmp_path / "p.yaml"
    pipe.write_text("- {stage: predict, plugin: linear}\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    result = invoke(["evaluate", str(pipe), "--dataset", str(empty), "--out", str(tmp_path / "o")])
    assert result.exit_code == 1 and str(empty) in result.stderr
    assert len([line for line in result.stderr.splitlines() if line.strip()]) == 1
    assert not (tmp_path / "o").exists()


def test_batch_writes_per_frame_folders(tmp_path, nyu_dir) -> None:
    pipe = tmp_path / "p.yaml"
    pipe.write_text("- {stage: predict, plugin: linear}\n")
    out = tmp_path / "batch"
    result = invoke(["-q", "batch", str(pipe), "--dataset", str(nyu_dir), "--samples", "100", "--limit", "2", "--out",
                     str(out), "--no-meshes"])
    assert result.exit_code == 0, result.output
    folders = sorted(p.name for p in out.iterdir() if p.is_dir())
    assert len(folders) == 2 and all((out / f / "depth.png").is_file() for f in folders)
    assert {"summary.json", "per_frame.csv", "failures.csv", "pipeline.yaml", "timings.json",
            "manifest.json"} <= {p.name for p in out.iterdir()}


def test_run_simplifies_exported_meshes(tmp_path, samples_dir) -> None:
    import open3d as o3d

    out = tmp_path / "room"
    result = invoke(["run", str(samples_dir / "room.yaml"), "--set", "deform.iterations=2", "--simplify", "0.1",
                     "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads((out / "metrics.json").read_text())["log"]["mesh_simplification"]
    assert report["faces_after"] <= 0.12 * report["faces_before"]
    assert 0 < report["hausdorff_max"] < 0.05  # a decimated room stays within a few centimetres
    for rep in report["objects"].values():
        assert rep["faces_after"] < rep["faces_before"]
    ply = next((out / "objects").glob("object_1_*.ply"))
    mesh = o3d.io.read_triangle_mesh(str(ply))
    assert len(mesh.triangles) == report["objects"]["1"]["faces_after"] and mesh.has_vertex_colors()
    both = invoke(["run", str(samples_dir / "room.yaml"), "--simplify", "0.5", "--target-faces", "100", "--out",
                   str(tmp_path / "x")])
    assert both.exit_code == 2 and "not both" in both.stderr and not (tmp_path / "x").exists()
