"""`depthkit view OUT`: without a display it draws preview.png (software), recorded in the folder's manifest."""
from __future__ import annotations

import json

import cv2
from click.testing import CliRunner

from depthkit.cli.main import main
from depthkit.io.manifest import changed_files
from depthkit.viewer import folder_geometries


def test_view_without_display_draws_the_preview(tmp_path, plane_frame, monkeypatch) -> None:
    pipeline = tmp_path / "mesh.yaml"
    pipeline.write_text("- {stage: segment, plugin: labels}\n- {stage: predict, plugin: linear}\n"
                        "- {type: project.pinhole}\n"
                        "- {stage: triangulate, plugin: grid}\n- {stage: deform, plugin: none}\n"
                        "- {stage: rasterize, plugin: raycast}\n")
    out = tmp_path / "out"
    args = ["-q", "run", str(pipeline), "--rgb", str(plane_frame["rgb"]), "--sparse", str(plane_frame["sparse"]),
            "--intrinsics", str(plane_frame["intrinsics"]), "--labels", str(plane_frame["labels"]), "--out", str(out),
            "--no-preview"]
    assert CliRunner().invoke(main, args).exit_code == 0
    names = [n for n, _ in folder_geometries(out)]
    assert names == ["object_1", "object_2"]
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    result = CliRunner().invoke(main, ["view", str(out), "--size", "120x90"])
    assert result.exit_code == 0, result.output
    img = cv2.imread(str(out / "preview.png"))
    assert img.shape == (90, 120, 3) and (img != 255).any()
    assert changed_files(out) == []  # the manifest lists preview.png: the folder is still depthkit's
    assert CliRunner().invoke(main, ["-q", "view", str(out), "--save", str(tmp_path / "p.png")]).exit_code == 0
    assert (tmp_path / "p.png").is_file()
    # an output folder without meshes: the depth map as a grid mesh
    flat = tmp_path / "flat"
    args = ["-q", "run", str(tmp_path / "lin.yaml"), "--rgb", str(plane_frame["rgb"]), "--sparse",
            str(plane_frame["sparse"]), "--intrinsics", str(plane_frame["intrinsics"]), "--out", str(flat)]
    (tmp_path / "lin.yaml").write_text("- {stage: predict, plugin: linear}\n")
    assert CliRunner().invoke(main, args).exit_code == 0
    assert (flat / "preview.png").is_file() and [n for n, _ in folder_geometries(flat)] == ["depth"]
    assert json.loads((flat / "manifest.json").read_text())["files"]["preview.png"]["bytes"] > 0


def test_view_bad_folder_is_one_line(tmp_path) -> None:
    result = CliRunner().invoke(main, ["view", str(tmp_path / "nope")])
    assert result.exit_code == 2 and result.stderr.strip().count("\n") == 0
    assert "not found (expected a depthkit output folder or a PLY file)" in result.stderr
    (tmp_path / "empty").mkdir()
    result = CliRunner().invoke(main, ["view", str(tmp_path / "empty")])
    assert result.exit_code == 2 and "not a depthkit output folder" in result.stderr
    (tmp_path / "fused").mkdir()  # a folder depthkit wrote with nothing to draw (a fusion with no surface)
    from depthkit.io.manifest import write_manifest

    write_manifest(tmp_path / "fused", "fuse")
    result = CliRunner().invoke(main, ["view", str(tmp_path / "fused")])
    assert result.exit_code == 0 and "no mesh, point cloud or depth map to show" in result.stderr
    assert not (tmp_path / "fused" / "preview.png").exists()
    result = CliRunner().invoke(main, ["view", str(tmp_path / "empty"), "--size", "big"])
    assert result.exit_code == 2 and "--size" in result.stderr


def test_save_never_replaces_a_run_output_a_device_or_a_fifo(tmp_path, plane_frame) -> None:
    """--save writes beside the target and renames over it: a run's own output, a device node (as root,
    /dev/full became a PNG file) or a FIFO would be replaced. Each is one line and nothing changes."""
    import os

    out = tmp_path / "out"
    (tmp_path / "lin.yaml").write_text("- {stage: predict, plugin: linear}\n")
    args = ["-q", "run", str(tmp_path / "lin.yaml"), "--rgb", str(plane_frame["rgb"]), "--sparse",
            str(plane_frame["sparse"]), "--intrinsics", str(plane_frame["intrinsics"]), "--out", str(out)]
    assert CliRunner().invoke(main, args).exit_code == 0
    os.mkfifo(tmp_path / "pipe.png")
    for target, needle in ((out / "depth.png", "is an output of the depthkit run"),
                           (out / "depth.npy", "ending in .png"), (tmp_path / "p.jpg", "ending in .png"),
                           (tmp_path / "pipe.png", "not a regular file")):
        before = target.read_bytes() if target.is_file() else None
        result = CliRunner().invoke(main, ["-q", "view", str(out), "--no-window", "--save", str(target)])
        assert result.exit_code == 2 and needle in result.stderr and result.stderr.count("\n") == 1, result.stderr
        assert (target.read_bytes() if target.is_file() else None) == before
    assert CliRunner().invoke(main,
                              ["-q", "view", str(out), "--no-window", "--save",
                               str(out / "preview.png")]).exit_code == 0
    assert changed_files(out) == []  # saved over its own preview.png: still listed in the manifest
