"""RGB-D odometry (depthkit.fusion.odometry) on the synthetic orbit: exact depth, known poses."""
from __future__ import annotations

import numpy as np

from depthkit.fusion.odometry import OdometrySettings, RGBDOdometry, rotation_angle_deg
from depthkit.poses import ate, invert
from depthkit.samplegen import render_orbit


def test_orbit_is_tracked_to_a_centimetre():
    frames = render_orbit(n_frames=12, width=160, height=120, span_deg=50.0)
    odo = RGBDOdometry(frames[0]["intrinsics"], OdometrySettings(depth_max=6.0))
    poses = [odo.track(f"f{i}", f["rgb"], f["depth"])[0] for i, f in enumerate(frames)]
    assert all(p is not None for p in poses)
    truth = np.array([f["pose"] for f in frames])
    est = np.einsum("ij,njk->nik", truth[0], np.array(poses))  # the tracker's world is the first camera
    assert ate(est, truth)["rmse"] < 0.02
    assert max(rotation_angle_deg(invert(a) @ b) for a, b in zip(est, truth, strict=True)) < 1.0


def test_a_frame_that_cannot_be_tracked_is_reported_not_jumped():
    frames = render_orbit(n_frames=2, width=160, height=120, span_deg=10.0)
    odo = RGBDOdometry(frames[0]["intrinsics"], OdometrySettings(depth_max=6.0))
    assert odo.track("a", frames[0]["rgb"], frames[0]["depth"])[0] is not None
    blank = np.zeros_like(frames[1]["depth"])  # nothing to register against
    pose, info = odo.track("b", frames[1]["rgb"], blank)
    assert pose is None and info["status"] == "failed" and info["against"] == "a" and info["reason"]
    assert odo.last.name == "a"  # the next frame is tracked against the last good one
    pose, info = odo.track("c", frames[1]["rgb"], frames[1]["depth"])
    assert pose is not None and info["against"] == "a"


def test_sparse_samples_anchor_the_registration():
    from depthkit.sampling import sample_sparse

    frames = render_orbit(n_frames=12, width=160, height=120, span_deg=50.0)[:2]
    odo = RGBDOdometry(frames[0]["intrinsics"], OdometrySettings(depth_max=6.0))
    sparse = [sample_sparse(f["depth"], 200, seed=i) for i, f in enumerate(frames)]
    odo.track("a", frames[0]["rgb"], frames[0]["depth"], sparse[0])
    pose, info = odo.track("b", frames[1]["rgb"], frames[1]["depth"], sparse[1])
    assert pose is not None
    cur, prev = odo.frames[1], odo.frames[0]
    true = invert(frames[0]["pose"]) @ frames[1]["pose"]
    assert odo.anchor_error(cur, prev, true)[0] < 0.005
    wrong = true.copy()
    wrong[2, 3] += 0.3  # 30 cm too far forward
    assert odo.anchor_error(cur, prev, wrong)[0] > 0.05
    # samples that contradict the completed depth (a 30 % scale error) make the frame fail, with the reason
    odo2 = RGBDOdometry(frames[0]["intrinsics"], OdometrySettings(depth_max=6.0))
    odo2.track("a", frames[0]["rgb"], frames[0]["depth"], sparse[0])
    pose, info = odo2.track("b", frames[1]["rgb"], frames[1]["depth"], sparse[1] * 1.3)
    assert pose is None and "sparse samples lie a median" in info["reason"]
