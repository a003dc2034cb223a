"""`depthkit fuse` on the real TUM sequence (2 fused frames, 2 cm voxels) and its bad inputs: one line each."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from depthkit.cli.main import main
from depthkit.datasets import open_dataset
from depthkit.poses import Trajectory, read_tum, write_log

FAST = ["--limit", "5", "--every", "4", "--voxel", "0.02"]


def invoke(args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def one_line(result, code, *needles):
    assert result.exit_code == code, (result.exit_code, result.output)
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, result.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


@pytest.fixture
def linear(tmp_path):
    p = tmp_path / "linear.yaml"
    p.write_text("stages:\n  - {stage: predict, plugin: linear}\n")
    return p


@pytest.mark.slow
def test_fuse_writes_scene_trajectory_and_metrics(tmp_path, tum_dir, linear):
    out = tmp_path / "fused"
    result = invoke(["-q", "fuse", linear, "--dataset", tum_dir, *FAST, "--out", out])
    assert result.exit_code == 0, result.output
    assert "fused 2 frames (0 skipped)" in result.output
    for name in ("scene.ply", "trajectory.txt", "metrics.json", "timings.json", "pipeline.yaml", "labels.json",
                 "manifest.json"):
        assert (out / name).is_file(), name
    assert json.loads((out / "manifest.json").read_text())["kind"] == "fuse"
    ds = open_dataset(tum_dir)
    traj = read_tum(out / "trajectory.txt")
    assert np.allclose(traj.timestamps, [ds.timestamps[0], ds.timestamps[4]], atol=1e-6)
    assert np.abs(traj.poses - np.array([ds.poses[0], ds.poses[4]])).max() < 1e-5
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"]["fused"] == 2 and metrics["scene"]["triangles"] > 1000
    assert "seconds" not in json.dumps(metrics) and json.loads((out / "timings.json").read_text())["frames_per_s"] > 0
    # depthkit view draws the fused scene (no objects: predict.linear segments nothing)
    shown = invoke(["-q", "view", out, "--no-window", "--save", tmp_path / "view.png"])
    assert shown.exit_code == 0, shown.output
    assert (tmp_path / "view.png").stat().st_size > 1000
    # the written trajectory is a valid --poses FILE for the same frames
    out2 = tmp_path / "again"
    result = invoke(["-q", "fuse", linear, "--dataset", tum_dir, *FAST, "--poses", out / "trajectory.txt", "--out",
                     out2])
    assert result.exit_code == 0, result.output
    again = json.loads((out2 / "metrics.json").read_text())["scene"]["triangles"]
    assert abs(again - metrics["scene"]["triangles"]) < 0.01 * again


def test_bad_inputs_are_one_line(tmp_path, tum_dir, nyu_train_dir, linear):
    out = tmp_path / "out"
    one_line(invoke(["-q", "fuse", linear, "--dataset", tum_dir, "--every", "0", "--out", out]), 2, "--every", "got 0")
    short = tmp_path / "short.log"
    write_log(short, Trajectory(np.eye(4)[None]))
    one_line(invoke(["-q", "fuse", linear, "--dataset", tum_dir, *FAST, "--poses", short, "--out", out]), 1,
             str(short), "1 pose(s) for 2 frames")
    one_line(invoke(["-q", "fuse", linear, "--dataset", tum_dir, *FAST, "--max-blocks", "20", "--out", out]), 1,
             "frame 1305031229.528748", "over the budget of 20")
    one_line(invoke(["-q", "fuse", linear, "--dataset", nyu_train_dir, "--limit", "2", "--out", out]), 2,
             "--poses dataset", "no camera poses")
    bent = tmp_path / "bent.log"
    m = np.eye(4)
    m[0, 1] = 0.2  # a shear: not a rotation
    write_log(bent, Trajectory(np.stack([np.eye(4), np.eye(4)])))
    lines = bent.read_text().splitlines()
    lines[6] = " ".join(f"{v:g}" for v in m[0])
    bent.write_text("\n".join(lines) + "\n")
    one_line(invoke(["-q", "fuse", linear, "--dataset", tum_dir, *FAST, "--poses", bent, "--out", out]), 1,
             f"{bent}:7: not a rigid transform")
    far = tmp_path / "far.txt"
    far.write_text("1.0 0 0 0 0 0 0 1\n")
    one_line(invoke(["-q", "fuse", linear, "--dataset", tum_dir, *FAST, "--poses", far, "--out", out]), 1,
             str(far), "no pose within 20 ms of frame 1305031229.528748")
    assert not out.exists()
