"""Valid but extreme inputs that ran out of time instead of refusing or warning in one line.

A segmentation of thousands of tiny segments (one PLY file per object and kind, and a per-object pass over the
whole image for the point clouds), and a checkerboard of 0.5 m / 50 m samples whose far half was dropped without
a word. Every test runs in process on small frames (the whole file takes a few CPU-seconds).
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pytest
from api_frame import RGB, SP, H, K, W
from cli_result import one_line
from click.testing import CliRunner

import depthkit
from depthkit.cli.main import main
from depthkit.errors import DataError
from depthkit.io import outputs
from depthkit.io.exports import point_clouds
from depthkit.io.images import write_depth_png, write_labels, write_png

MESH = [{"stage": "segment", "plugin": "labels"}, {"stage": "predict", "plugin": "linear"},
        {"stage": "project", "plugin": "pinhole"}, {"stage": "triangulate", "plugin": "grid"}]


def blocks(h: int, w: int, side: int) -> np.ndarray:
    """H×W int32 labels: square segments of `side` pixels, ids from 1."""
    v, u = np.mgrid[0:h, 0:w]
    return ((v // side) * -(-w // side) + u // side + 1).astype(np.int32)


def tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_more_objects_than_a_frame_writes_files_for_is_refused_before_any_file(tmp_path, monkeypatch):
    """4×4-pixel segments gave one PLY per object in objects/ and objects_original/ (22,500 at 600×600: 45,000 files,
    193 MB, 40 of the run's 56 s; 250,000 at 4 MP); above MAX_OBJECT_FILES the frame is refused in one line."""
    labels = blocks(H, W, 4)  # 48 objects
    result = depthkit.complete(RGB, SP, K, MESH, labels=labels)
    assert len(result.meshes) == 48
    monkeypatch.setattr(outputs, "MAX_OBJECT_FILES", 40)
    with pytest.raises(DataError, match="48 objects have meshes, above the 40 a frame writes one PLY file each for; "
                                        "merge the small segments .* or pass --no-meshes"):
        result.save(tmp_path / "out")
    assert not (tmp_path / "out").exists()
    result.save(tmp_path / "depth", meshes=False)  # the depth alone is written
    assert not (tmp_path / "depth" / "objects").exists() and (tmp_path / "depth" / "depth.npy").is_file()


def test_the_cli_refuses_too_many_objects_in_one_line_and_writes_nothing(tmp_path, monkeypatch):
    inp = tmp_path / "in"
    inp.mkdir()
    write_png(inp / "rgb.png", RGB)
    write_depth_png(inp / "sparse.png", SP, scale=1000.0)
    write_labels(inp, "labels", blocks(H, W, 4))
    (inp / "k.json").write_text(f'{{"fx": 40, "fy": 40, "cx": 15.5, "cy": 11.5, "width": {W}, "height": {H}}}')
    (inp / "p.yaml").write_text("stages:\n" + "".join(f"  - {{stage: {s['stage']}, plugin: {s['plugin']}}}\n"
                                                      for s in MESH))
    before = tree(tmp_path)
    monkeypatch.setattr(outputs, "MAX_OBJECT_FILES", 40)
    args = ["-q", "run", str(inp / "p.yaml"), "--rgb", str(inp / "rgb.png"), "--sparse", str(inp / "sparse.png"),
            "--intrinsics", str(inp / "k.json"), "--labels", str(inp / "labels.png"), "--out", str(tmp_path / "out")]
    one_line(CliRunner().invoke(main, args), 1, "error: in: 48 objects have meshes, above the 40", "--no-meshes")
    one_line(CliRunner().invoke(main, [*args, "--no-meshes", "--point-clouds"]), 1,
             "48 objects have point clouds", "leave out --point-clouds")
    assert tree(tmp_path) == before
    done = CliRunner().invoke(main, [*args, "--no-meshes"])
    assert done.exit_code == 0, done.output
    assert (tmp_path / "out" / "depth.npy").is_file() and not (tmp_path / "out" / "objects").exists()


def test_point_clouds_of_many_objects_take_one_pass_and_hold_the_same_points():
    """A boolean mask per object over the whole image: 22,500 segments of 300×300 took ~15 s for the point clouds
    alone (quadratic in the objects); one stable sort gives each object its pixels in the same row-major order."""
    h = w = 300
    labels = blocks(h, w, 2)
    labels[:10] = 0  # unlabelled rows keep their own cloud
    rgb = np.dstack([np.mgrid[0:h, 0:w][1] % 256] * 3).astype(np.uint8)
    sparse = np.zeros((h, w), np.float32)
    sparse[::7, ::7] = 2.0
    frame = depthkit.complete(rgb, sparse, {"fx": 300.0, "fy": 300.0, "cx": 150.0, "cy": 150.0},
                              MESH[:2], labels=labels).frame
    depth = frame.result_depth()
    depth[50, 50] = 0.0  # an invalid pixel is in no cloud
    t0 = time.perf_counter()
    clouds = point_clouds(frame, depth)
    assert time.perf_counter() - t0 < 8.0
    assert sorted(clouds) == np.unique(labels).tolist() and len(clouds) == 21_751
    from depthkit.camera import backproject

    pts = backproject(depth, frame.intrinsics)
    for oid in (0, 751, 752, 3776, 22_500):
        m = (labels == oid) & (depth > 0)
        assert np.array_equal(np.asarray(clouds[oid].points), pts[m]), oid
        assert np.array_equal(np.asarray(clouds[oid].colors), rgb[m] / 255.0), oid
    assert len(clouds[3776].points) == 3  # the block holding the invalid pixel (50, 50)
    assert point_clouds(frame, np.zeros_like(depth)) == {}  # no valid pixel: no cloud


def test_a_checkerboard_of_near_and_far_samples_warns_that_half_were_dropped(caplog):
    """0.5 m / 50 m on alternate pixels, every pixel a sample: the 864 far ones are hidden behind the near ones and
    rejected, exactly half, which the `more than half` rule let through silently; the depth is the near plane."""
    h, w = 36, 48
    v, u = np.mgrid[0:h, 0:w]
    sparse = np.where((u + v) % 2 == 0, 0.5, 50.0).astype(np.float32)
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        result = depthkit.complete(np.full((h, w, 3), 128, np.uint8), sparse,
                                   {"fx": 48.0, "fy": 48.0, "cx": 24.0, "cy": 18.0}, "nyu")
    assert result.frame.log["samples"]["rejected"] == 864
    lines = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert lines == [f"{result.frame.name}: 864 of 1728 sparse samples disagree with the others and are not trusted; "
                     "completing from the 864 left (check the sensor or its depth scale)"], lines
    assert np.allclose(result.depth, 0.5, atol=1e-3)


def test_a_depth_max_past_float32_fuses_as_no_limit_without_numpy_warnings(tmp_path):
    """depth_max=1e300 (valid: finite, positive) was compared with the float32 depth as given: two multi-line numpy
    'overflow encountered in cast' RuntimeWarnings per frame on stderr; the scene is the one of 1e6 m."""
    import warnings

    from tiny_inputs import write_sequence

    seq, _ = write_sequence(tmp_path)
    linear = [{"stage": "predict", "plugin": "linear"}]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        far = depthkit.fuse(linear, seq, depth_max=1e300)
    near = depthkit.fuse(linear, seq, depth_max=1e6)
    assert len(far.scene.triangles) == len(near.scene.triangles) > 1000
    assert np.array_equal(np.asarray(far.scene.vertices), np.asarray(near.scene.vertices))


def test_a_voxel_finer_than_the_frames_pixels_fuses_their_whole_surface(tmp_path):
    """48×36 frames at f = 45 px (4.4 cm a pixel at 2 m) fused at --voxel 0.005: Open3D allocates voxel blocks
    around every 4th pixel only (17.6 cm apart), and 4 cm blocks with a 4 cm band left islands that no two frames
    shared: "the fused scene is empty: no surface was seen in 2 of the 3 fused frames". Where the stride leaves such
    gaps, the blocks of every valid pixel are added; the wall and the box come out whole."""
    from scipy.spatial import cKDTree
    from tiny_inputs import write_sequence

    seq, points = write_sequence(tmp_path)
    scene = depthkit.fuse([{"stage": "predict", "plugin": "linear"}], seq, voxel=0.005).scene
    vertices = np.asarray(scene.vertices)
    assert len(scene.triangles) > 100_000
    on_surface = np.minimum(np.abs(vertices[:, 2] - 2.0), np.abs(vertices[:, 2] - 1.5)) < 0.01
    assert on_surface.mean() > 0.95, on_surface.mean()
    # the wall above and below the box, seen by all 3 frames (the box's completed edges are blurred, so left out)
    inner = points[(np.abs(points[:, 0] - 0.05) < 0.75) & (np.abs(points[:, 1]) < 0.5) & (np.abs(points[:, 1]) > 0.3)]
    gap, _ = cKDTree(vertices).query(inner)
    assert np.mean(gap < 0.02) > 0.9, np.mean(gap < 0.02)  # the seen surface is covered, not islands of it
