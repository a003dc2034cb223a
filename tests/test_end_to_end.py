"""The whole chain on the shipped sample and on a real NYU frame, through the CLI."""
from __future__ import annotations

import json

import numpy as np
import open3d as o3d
from click.testing import CliRunner

from depthkit.cli.main import main
from depthkit.io.images import read_depth

FULL_CHAIN = """
- {stage: segment, plugin: felzenszwalb}
- {stage: edge, plugin: canny}
- {stage: predict, plugin: linear}
- {stage: project, plugin: pinhole}
- {stage: triangulate, plugin: grid}
- {stage: deform, plugin: smd, params: {iterations: 3}}
- {stage: rasterize, plugin: raycast}
"""


def test_readme_main_job_on_samples(tmp_path, samples_dir) -> None:
    out = tmp_path / "room"
    result = CliRunner().invoke(main,
                                ["-q", "run", str(samples_dir / "room.yaml"), "--set", "deform.iterations=3", "--out",
                                 str(out)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    depth = read_depth(out / "depth.png")
    gt = read_depth(samples_dir / "room" / "depth.png")
    assert depth.shape == gt.shape and np.all(depth > 0)
    report = json.loads((out / "metrics.json").read_text())
    assert report["metrics"]["final"]["mae"] < 0.15  # a 3-5 m room completed from 300 samples
    plys = sorted((out / "objects").glob("object_*.ply"))
    assert len(plys) == report["objects"] >= 3
    scene = o3d.io.read_triangle_mesh(str(out / "scene.ply"))
    parts = [o3d.io.read_triangle_mesh(str(p)) for p in plys]
    assert len(scene.vertices) == sum(len(m.vertices) for m in parts) > 0
    assert all(m.has_vertex_colors() for m in parts)


def test_full_chain_on_a_real_nyu_frame(tmp_path, nyu_dir) -> None:
    pipe = tmp_path / "chain.yaml"
    pipe.write_text(FULL_CHAIN)
    out = tmp_path / "batch"
    result = CliRunner().invoke(main,
                                ["-q", "batch", str(pipe), "--dataset", str(nyu_dir), "--samples", "200", "--limit",
                                 "1", "--out", str(out)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    frame_dir = next(out.iterdir())
    depth = np.load(frame_dir / "depth.npy")
    assert depth.shape == (228, 304) and np.isfinite(depth).all() and (depth > 0).all()
    report = json.loads((frame_dir / "metrics.json").read_text())
    assert report["samples"] == 200
    final, pred = report["metrics"]["final"], report["metrics"]["prediction"]
    assert final["mae"] < 0.5
    # linear interpolation already passes through the samples: SMD must not make it worse
    assert final["mae"] <= pred["mae"] * 1.01
    meshes = list((frame_dir / "objects").glob("*.ply"))
    assert meshes
    for path in meshes[:5]:
        m = o3d.io.read_triangle_mesh(str(path))
        v = np.asarray(m.vertices)
        assert len(v) > 0 and np.isfinite(v).all() and (v[:, 2] > 0.1).all()  # nothing collapsed to the origin
