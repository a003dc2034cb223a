"""Poses and trajectory files (depthkit.poses): round trips, Open3D's own readers, association, rigidity, ATE."""
from __future__ import annotations

import numpy as np
import pytest

from depthkit import poses as P
from depthkit.camera import Intrinsics
from depthkit.errors import DataError


def _random_poses(n=6, seed=0):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    t = np.tile(np.eye(4), (n, 1, 1))
    t[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    t[:, :3, 3] = rng.normal(0, 2, size=(n, 3))
    return t


@pytest.mark.parametrize("suffix,tol", [(".txt", 2e-6), (".log", 1e-8), (".json", 1e-12)])
def test_trajectory_round_trip(tmp_path, suffix, tol):
    poses = _random_poses()
    traj = P.Trajectory(poses, 1305031229.5 + 0.1 * np.arange(len(poses)))
    path = P.write_trajectory(tmp_path / f"t{suffix}", traj, Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480))
    back = P.read_trajectory(path)
    assert back.poses.shape == poses.shape and np.abs(back.poses - poses).max() < tol
    if suffix == ".txt":
        assert np.allclose(back.timestamps, traj.timestamps, atol=1e-6)


@pytest.mark.parametrize("suffix", [".log", ".json"])
def test_open3d_reads_ours_and_we_read_open3d(tmp_path, suffix):
    import open3d as o3d

    poses = _random_poses(4, seed=3)
    k = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
    P.write_trajectory(tmp_path / f"ours{suffix}", P.Trajectory(poses), k)
    theirs = o3d.io.read_pinhole_camera_trajectory(str(tmp_path / f"ours{suffix}"))
    assert np.abs(np.array([np.linalg.inv(p.extrinsic) for p in theirs.parameters]) - poses).max() < 1e-8
    params = []
    for pose in poses:
        p = o3d.camera.PinholeCameraParameters()
        p.intrinsic, p.extrinsic = k.to_open3d(), np.linalg.inv(pose)
        params.append(p)
    traj = o3d.camera.PinholeCameraTrajectory()
    traj.parameters = params
    assert o3d.io.write_pinhole_camera_trajectory(str(tmp_path / f"o3d{suffix}"), traj)
    assert np.abs(P.read_trajectory(tmp_path / f"o3d{suffix}").poses - poses).max() < 1e-7


def test_tum_quaternion_convention_matches_scipy():
    from scipy.spatial.transform import Rotation

    poses = _random_poses(20, seed=5)
    for pose in poses:
        q = P.matrix_to_quaternion(pose[:3, :3])
        assert q[3] >= 0
        assert np.allclose(Rotation.from_quat(q).as_matrix(), pose[:3, :3], atol=1e-12)  # scipy: (x, y, z, w)
        assert np.allclose(P.quaternion_to_matrix(q), pose[:3, :3], atol=1e-12)


def test_associate_like_tum_associate_py():
    # greedy by smallest difference, each stamp once, strictly closer than 20 ms
    a = [0.000, 0.033, 0.066, 0.100, 0.500]
    b = [0.010, 0.030, 0.070, 0.1199, 0.52]
    assert P.associate(a, b) == [(0, 0), (1, 1), (2, 2), (3, 3)]
    assert P.associate([0.0, 0.011], [0.01]) == [(1, 0)]  # the closer one wins the shared stamp
    assert P.associate([0.0], [0.02]) == []
    assert P.associate([1.0], [0.5], offset=0.5) == [(0, 0)]


def test_non_rigid_matrix_is_one_line_naming_file_and_line(tmp_path):
    poses = _random_poses(2)
    P.write_log(tmp_path / "t.log", P.Trajectory(poses))
    lines = (tmp_path / "t.log").read_text().splitlines()
    lines[6] = " ".join(f"{1.05 * float(v):.10g}" for v in lines[6].split())  # scale the 2nd pose's first row
    (tmp_path / "t.log").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"t\.log:7: not a rigid transform") as err:
        P.read_trajectory(tmp_path / "t.log")
    assert "\n" not in str(err.value)
    bad = np.eye(4)
    bad[:3, :3] = np.diag([1.0, 1.0, -1.0])  # a reflection
    with pytest.raises(DataError, match="det = -1"):
        P.check_rigid(bad, "x")


def test_bad_tum_lines(tmp_path):
    f = tmp_path / "gt.txt"
    f.write_text("# header\n1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n")
    with pytest.raises(DataError, match=r"gt\.txt:3: expected 8 numbers"):
        P.read_tum(f)
    f.write_text("1.0 0 0 0 0 0 0 2\n")
    with pytest.raises(DataError, match=r"gt\.txt:1: not a rotation"):
        P.read_tum(f)
    f.write_text("1.0 0 0 x 0 0 0 1\n")
    with pytest.raises(DataError, match=r"gt\.txt:1: expected 8 numbers"):
        P.read_tum(f)
    with pytest.raises(DataError, match="unknown trajectory format"):
        P.read_trajectory(tmp_path / "poses.bin")
    with pytest.raises(DataError, match="not found"):
        P.read_trajectory(tmp_path / "missing.txt")


def test_poses_for_frames_by_time_and_by_order(tmp_path):
    poses = _random_poses(5)
    traj = P.Trajectory(poses, np.arange(5) * 0.01, "gt.txt")
    got = P.poses_for_frames(traj, ["a", "b"], [0.0105, 0.039])
    assert np.array_equal(got, poses[[1, 4]])
    with pytest.raises(DataError, match="gt.txt: no pose within 20 ms of frame b"):
        P.poses_for_frames(traj, ["a", "b"], [0.01, 0.5])
    short = P.Trajectory(poses[:2], None, "short.log")
    assert np.array_equal(P.poses_for_frames(short, ["a", "b"], None), poses[:2])
    with pytest.raises(DataError, match=r"short.log: 2 pose\(s\) for 3 frames \(frame c has none\)"):
        P.poses_for_frames(short, ["a", "b", "c"], None)


@pytest.mark.parametrize("power, unit", [(9, "nanoseconds"), (6, "microseconds"), (3, "milliseconds")])
def test_a_trajectory_in_another_time_unit_is_read_in_it_with_one_warning(power, unit, caplog):
    poses = _random_poses(5)
    seconds = 1403636579.7 + np.arange(5) * 0.05  # EuRoC-like stamps; ORB-SLAM3 writes them in nanoseconds
    traj = P.Trajectory(poses, seconds * 10.0 ** power, "orbslam.txt")
    with caplog.at_level("WARNING", logger="depthkit"):
        got = P.poses_for_frames(traj, ["a", "b"], [seconds[1] + 0.004, seconds[3]])
    assert np.array_equal(got, poses[[1, 3]])
    assert [r.getMessage() for r in caplog.records if unit in r.getMessage()] == [
        f"orbslam.txt: its time stamps are in {unit} ({traj.timestamps[0]:.6g} …), the frames' in seconds "
        f"({seconds[1] + 0.004:.6g} …); read as {unit}"]


def test_a_trajectory_matching_no_frame_in_any_unit_says_where_its_stamps_run(caplog):
    traj = P.Trajectory(_random_poses(3), np.array([5.0, 6.0, 7.0]), "gt.txt")
    with caplog.at_level("WARNING", logger="depthkit"), pytest.raises(
            DataError, match=r"^gt.txt: no pose within 20 ms of frame a \(t = 100.000000\); 2 of 2 frame\(s\) "
                             r"unmatched \(the trajectory's time stamps run 5.000000 … 7.000000\)$"):
        P.poses_for_frames(traj, ["a", "b"], [100.0, 101.0])
    assert not caplog.records  # no unit guessed
    huge = P.Trajectory(_random_poses(1), np.array([1e300]), "gt.txt")
    with pytest.raises(DataError, match=r"\(t = 1.5e\+300\).*run 1e\+300 … 1e\+300\)$"):
        P.poses_for_frames(huge, ["a"], [1e300 * 1.5])

def test_ate_is_invariant_to_a_rigid_change_of_world():
    poses = _random_poses(10, seed=2)
    world = _random_poses(1, seed=9)[0]
    moved = np.einsum("ij,njk->nik", world, poses)
    assert P.ate(moved, poses)["rmse"] < 1e-9
    noisy = moved.copy()
    noisy[:, :3, 3] += np.random.default_rng(0).normal(0, 0.01, size=(10, 3))
    assert 0.004 < P.ate(noisy, poses)["rmse"] < 0.02


def test_hostile_json_trajectories_are_one_line(tmp_path):
    f = tmp_path / "t.json"
    cases = {
        '{"parameters": [{"extrinsic": [1' + "0" * 400 + ', 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}]}':
            "too large for a pose",  # an integer beyond float: was an OverflowError traceback
        "[" * 100000 + "]" * 100000: "nested too deeply",  # was a RecursionError traceback
        '{"parameters": [{"extrinsic": ["1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0", "0", "0", "0", '
        '"1"]}]}':
            "expected 16 numbers",  # strings were parsed as numbers
        '{"parameters": [{"extrinsic": [true, false, false, false, false, true, false, false, false, false, true, '
        'false, false, false, false, true]}]}': "expected 16 numbers",  # booleans were the identity
    }
    for text, needle in cases.items():
        f.write_text(text)
        with pytest.raises(DataError, match=needle) as err:
            P.read_trajectory(f)
        assert "\n" not in str(err.value)


@pytest.mark.parametrize("suffix", [".txt", ".log", ".json"])
def test_a_byte_order_mark_is_fine(tmp_path, suffix):
    poses = _random_poses(3)
    path = P.write_trajectory(tmp_path / f"t{suffix}", P.Trajectory(poses, np.arange(3.0)))
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    assert np.abs(P.read_trajectory(path).poses - poses).max() < 1e-5


def test_duplicate_time_stamps(tmp_path):
    f = tmp_path / "gt.txt"
    f.write_text("1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n")  # an exact repeat: kept once
    traj = P.read_tum(f)
    assert traj.timestamps.tolist() == [1.0, 2.0] and traj.poses[1][0, 3] == 1.0
    f.write_text("1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n1.0 5 0 0 0 0 0 1\n")  # which is the camera's? refused
    with pytest.raises(DataError, match=r"gt\.txt:3: time stamp 1\.000000 also on line 1 with another pose"):
        P.read_tum(f)


def test_a_translation_beyond_any_earth_frame_is_refused(tmp_path):
    f = tmp_path / "gt.txt"
    f.write_text("1.0 1e30 0 0 0 0 0 1\n")
    with pytest.raises(DataError, match=r"gt\.txt:1: translation 1e\+30 m from the origin is beyond 1e\+07 m"):
        P.read_tum(f)
    far = np.eye(4)
    far[2, 3] = 5e6  # UTM northing: fine
    assert P.check_rigid(far)[2, 3] == 5e6
    far[2, 3] = 2e7
    with pytest.raises(DataError, match="x: translation 2e\\+07 m"):
        P.check_rigid(far, "x")
