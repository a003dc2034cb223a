"""fuse_stream (depthkit.fusion.sequence): estimated poses, skipped frames with reasons, loop closure."""
from __future__ import annotations

import numpy as np
import pytest

from depthkit.errors import DataError
from depthkit.fusion.odometry import OdometrySettings
from depthkit.fusion.scene import FusionSettings
from depthkit.fusion.sequence import FrameInput, fuse_stream
from depthkit.poses import ate
from depthkit.samplegen import render_orbit


@pytest.fixture(scope="module")
def orbit12():
    return render_orbit(n_frames=12, width=160, height=120, span_deg=50.0)


def _inputs(frames, blank=()):
    for i, f in enumerate(frames):
        depth = np.zeros_like(f["depth"]) if i in blank else f["depth"]
        yield FrameInput(f"f{i}", depth, f["rgb"], f["intrinsics"], f["labels"], {}, None, i)


@pytest.mark.parametrize("loop", [False, True])
def test_estimated_poses_skip_untrackable_frames_with_a_reason(orbit12, loop):
    settings = FusionSettings(voxel=0.04, depth_max=6.0)
    odo = OdometrySettings(depth_max=6.0, loop_closure=loop, keyframe_every=2)
    result = fuse_stream(_inputs(orbit12, blank={5}), None, settings, odo)
    assert [s["frame"] for s in result.skipped] == ["f5"]
    assert "odometry failed against frame f4" in result.skipped[0]["reason"]
    assert result.names == [f"f{i}" for i in range(12) if i != 5]
    truth = np.array([f["pose"] for i, f in enumerate(orbit12) if i != 5])
    est = np.einsum("ij,njk->nik", truth[0], result.poses)
    assert ate(est, truth)["rmse"] < 0.03
    assert result.metrics["frames"]["fused"] == 11 and result.metrics["odometry"]["failed"] == 1
    assert len(result.scene.triangles) > 1000 and result.objects


def test_given_poses_and_failed_completions(orbit12):
    items = list(_inputs(orbit12[:3]))
    items[1] = {"name": "f1", "reason": "completion failed in predict: boom"}
    poses = [f["pose"] for f in orbit12[:3]]
    poses[2] = None
    result = fuse_stream(items, poses, FusionSettings(voxel=0.05, depth_max=6.0, objects=False))
    assert result.names == ["f0"]
    assert [s["reason"] for s in result.skipped] == ["completion failed in predict: boom",
                                                      "no pose for this frame in the given poses"]
    with pytest.raises(DataError, match="no frame could be fused"):
        fuse_stream(items[1:], poses[1:], FusionSettings(voxel=0.05, objects=False))


def test_python_api_fuse_and_save(tmp_path, tum_dir):
    import depthkit
    from depthkit.datasets import open_dataset

    ds = open_dataset(tum_dir, limit=5)
    result = depthkit.fuse([{"stage": "predict", "plugin": "linear"}], ds, every=4, voxel=0.03)
    assert result.names == [ds.names[0], ds.names[4]] and np.allclose(result.poses[1], ds.poses[4])
    out = result.save(tmp_path / "fused")
    assert (out / "scene.ply").is_file() and (out / "preview.png").is_file() and (out / "manifest.json").is_file()


def _tum(root, n=6):
    """A TUM-layout folder of n tiny frames with time stamps and no images worth reading (given_poses reads none)."""
    import json

    from depthkit.io.images import write_depth_png, write_png

    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    lines = []
    for i in range(n):
        write_png(root / "rgb" / f"{i}.png", np.zeros((6, 8, 3), np.uint8))
        write_depth_png(root / "depth" / f"{i}.png", np.ones((6, 8), np.float32), scale=5000.0)
        lines.append(f"{100 + 0.1 * i:.6f}")
    (root / "rgb.txt").write_text("".join(f"{t} rgb/{i}.png\n" for i, t in enumerate(lines)))
    (root / "depth.txt").write_text("".join(f"{t} depth/{i}.png\n" for i, t in enumerate(lines)))
    (root / "intrinsics.json").write_text(json.dumps({"fx": 8.0, "fy": 8.0, "cx": 3.5, "cy": 2.5, "width": 8,
                                                      "height": 6}))
    from depthkit.datasets import open_dataset

    return open_dataset(root)


def test_given_poses_in_order_with_every(tmp_path):
    """A .log holds one pose per frame of the sequence: with --every 3 frames 0 and 3 take poses 0 and 3 (they took
    0 and 1); one per fused frame still works; a count between is ambiguous and refused."""
    from depthkit.errors import UsageError
    from depthkit.fusion.sequence import given_poses
    from depthkit.poses import Trajectory, write_log

    ds = _tum(tmp_path / "seq")
    poses = np.tile(np.eye(4), (6, 1, 1))
    poses[:, 0, 3] = np.arange(6)
    write_log(tmp_path / "all.log", Trajectory(poses))
    assert [p[0, 3] for p in given_poses(tmp_path / "all.log", ds, every=3)] == [0.0, 3.0]
    write_log(tmp_path / "fused.log", Trajectory(poses[[0, 3]]))
    assert [p[0, 3] for p in given_poses(tmp_path / "fused.log", ds, every=3)] == [0.0, 3.0]
    write_log(tmp_path / "four.log", Trajectory(poses[:4]))
    with pytest.raises(DataError, match=r"four.log: 4 pose\(s\), matched in order: expected one per frame of the "
                                        r"sequence \(6\) or one per fused frame \(2 with --every 3\)"):
        given_poses(tmp_path / "four.log", ds, every=3)
    with pytest.raises(UsageError, match="--poses .*: is a folder; give a trajectory file"):
        given_poses(tmp_path, ds)
    with pytest.raises(UsageError, match="--poses: empty path"):
        given_poses("", ds)
