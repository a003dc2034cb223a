"""Hostile sequences, trajectories and `fuse` selections (round 44), through the CLI (CliRunner, in process) and the
Python API, no mocks. Each case was a defect before (the docstring of each test says how):

- `fuse --scene S --poses T.log` (or a trajectory without time stamps for a frame folder), T holding one pose per
  frame of the folder: the scene's frames took the first poses of T in order (frames 0000 and 0002 of scene a took
  the poses of 0000 and 0001), so the scene was fused at other frames' places without a word; `ds[2:]` and
  `ds.subset(...)` of the Python API the same. A subset keeps each frame's position in the dataset as opened
  (`Dataset.positions`, `Dataset.opened`), and each frame takes its own pose; a count between the scene's frames
  and the folder's is refused as ambiguous (as --every's was);
- a trajectory matched in order holding more poses than the frames (8 poses for 4 frames): the first 4 were taken
  without a word; one warning line says so now (`fuse --limit N` opens the sequence whole and keeps its first N
  frames, so a trajectory of the sequence is no "more poses" there, and any count from N up fits those frames);
- `trajectory.txt` of a fuse of frames without time stamps: its "frame index" column was the frame's position
  among the fused frames (0, 1 for frames 0000 and 0002 with --every 2 or --scene); it is the frame's index in the
  dataset (0, 2), as the module docstring says;
- a frame folder named without zero padding (f_1, f_2, f_10) fused with --poses estimate or a trajectory matched in
  order: fused in name order as text (f_10 before f_2), so f_10 took f_2's pose (or was tracked from f_1), without
  a word; one warning line now names the two frames (as `sfm`'s sequential matching warns; one helper,
  `depthkit.io.namefold.number_order_break`);
- `fuse --poses T.txt` where T (with time stamps) has poses for some frames only (ORB-SLAM's
  KeyFrameTrajectory.txt, a tracker that lost the camera): refused whole, "no pose within 20 ms of frame ...; 2 of
  4 frame(s) unmatched", where `--poses dataset` skips a frame its ground truth misses; the frames without a pose
  are skipped now (metrics.json says why), with one warning line; a trajectory matching no frame is still refused;
- `fuse --poses estimate` of a frame folder whose frames have their own cameras (intrinsics.json `frames`: one
  frame at half the size): exit 0, every frame tracked through the first frame's camera (the odometry holds one);
  refused before any work, exit 2, naming both frames and cameras (`depthkit.datasets.base.distinct_cameras`, the
  LiDAR view check's loop, serves both); a `frames` entry equal to the folder's camera is one camera;
- `fuse --poses MODEL/sparse/0/images.txt` (a COLMAP model's poses file): "images.txt:4: expected 8 numbers
  'timestamp tx ty tz qx qy qz qw', got 10", read as a TUM file; refused as the model folder is (exit 2, model
  units, what to give instead);
- `fuse --dataset SEQ --intrinsics K.json` with K of another size than the frames (or the published freiburg1
  camera, 640x480, for a resized sequence): "RGB image is 48x36 but the intrinsics are for 64x48", naming neither
  K.json nor the published calibration; the line names where the intrinsics came from;
- `fuse --dataset MODEL --sampler dataset` of a COLMAP model without --scale: trajectory.txt's header said
  "(camera-to-world, metres)" of positions in model units; it says model units now (metres with --scale);
- a TUM-layout sequence whose rgb.txt / depth.txt (or associations.txt) hold nanosecond time stamps (as ROS tools
  write them, 1.3e18): refused, "no depth time stamp lies within 20 ms of an RGB time stamp", of stamps 3 ms
  apart; stamps too large for seconds since the epoch (from 1e11 s, the year 5138) are read in the unit their
  size gives (ns, µs, ms), one warning per list, and a groundtruth.txt in nanoseconds still matches.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from cli_frames import invoke, refused
from tiny_inputs import write_gradient_frames

from depthkit.datasets import open_dataset
from depthkit.errors import DataError
from depthkit.fusion.sequence import given_poses, warn_name_order
from depthkit.poses import Trajectory, read_tum, write_log


def _scenes(tmp_path: Path) -> Path:
    """Four gradient frames, scenes a, b, a, b (frames.csv)."""
    ds = write_gradient_frames(tmp_path / "ds", 4)
    (ds / "frames.csv").write_text("frame,scene\n0000,a\n0001,b\n0002,a\n0003,b\n")
    return ds


def _log(path: Path, xs: list[float]) -> Path:
    poses = np.tile(np.eye(4), (len(xs), 1, 1))
    poses[:, 0, 3] = xs
    return write_log(path, Trajectory(poses))


# -- (1) a subset's frames take their own poses of a trajectory matched in order ----------------------------------
def test_a_scene_takes_its_own_frames_poses(tmp_path):
    """Was: scene a (frames 0000, 0002) took poses 0 and 1 of the folder's .log; its own are 0 and 2."""
    ds = open_dataset(_scenes(tmp_path))
    traj = _log(tmp_path / "all.log", [0.0, 1.0, 2.0, 3.0])
    assert [p[0, 3] for p in given_poses(traj, ds.by_scene(["a"]))] == [0.0, 2.0]
    assert [p[0, 3] for p in given_poses(traj, ds.by_scene(["b"]))] == [1.0, 3.0]
    assert [p[0, 3] for p in given_poses(traj, ds[2:])] == [2.0, 3.0]
    assert [p[0, 3] for p in given_poses(traj, ds.by_scene(["b"]), every=2)] == [1.0]
    # one pose per fused frame still works; a count between is ambiguous
    assert [p[0, 3] for p in given_poses(_log(tmp_path / "two.log", [5.0, 6.0]), ds.by_scene(["a"]))] == [5.0, 6.0]
    with pytest.raises(DataError, match=r"three.log: 3 pose\(s\), matched in order: expected one per frame of the "
                                        r"sequence \(4\) or one per fused frame \(2 selected\)"):
        given_poses(_log(tmp_path / "three.log", [0.0, 1.0, 2.0]), ds.by_scene(["a"]))


def test_fuse_scene_writes_its_frames_poses_and_indices(tmp_path):
    """Was: `fuse --scene a --poses all.log` fused frames 0000 and 0002 at x = 0 and 1 (poses 0 and 1), and
    trajectory.txt gave them the indices 0 and 1; now x = 0 and 2, indices 0 and 2."""
    ds = _scenes(tmp_path)
    traj = _log(tmp_path / "all.log", [0.0, 0.01, 0.02, 0.03])
    res = invoke(tmp_path, "fuse", tmp_path / "linear.yaml", "--dataset", ds, "--scene", "a", "--poses", traj,
                 "--min-views", "1", "--no-objects", "--voxel", "0.05", "--out", tmp_path / "out")
    assert res.exit_code == 0, res.output
    written = read_tum(tmp_path / "out" / "trajectory.txt")
    assert written.timestamps.tolist() == [0.0, 2.0]
    assert written.poses[:, 0, 3].tolist() == pytest.approx([0.0, 0.02])


def test_more_poses_than_frames_in_order_is_one_warning(tmp_path, caplog):
    """Was: 8 poses for 4 frames, the first 4 taken without a word."""
    ds = open_dataset(write_gradient_frames(tmp_path / "ds", 4))
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        got = given_poses(_log(tmp_path / "eight.log", [float(i) for i in range(8)]), ds)
    assert [p[0, 3] for p in got] == [0.0, 1.0, 2.0, 3.0]
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 1 and said[0].endswith("eight.log: 8 poses for the 4 frames of the sequence, matched in "
                                               "order (frame i takes pose i; the last 4 are not used): are they of "
                                               "this sequence?")


# -- (2) frames out of number order ----------------------------------------------------------------------------
@pytest.mark.parametrize("poses, said", [("estimate", "tracks each frame against the ones before it"),
                                         ("t.log", "is matched to them in that order"), ("dataset", None)])
def test_unpadded_frame_numbers_are_one_warning(tmp_path, caplog, poses, said):
    """Was: f_10 fused between f_1 and f_2 (its pose f_2's), without a word."""
    ds = write_gradient_frames(tmp_path / "ds", 3)
    for sub in ("rgb", "depth"):
        for p in sorted((ds / sub).iterdir()):
            p.rename(p.with_name(f"f_{[1, 2, 10][int(p.stem)]}.png"))
    opened = open_dataset(ds)
    assert opened.names == ["f_1", "f_10", "f_2"]
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        warn_name_order(opened, poses)
        warn_name_order(open_dataset(write_gradient_frames(tmp_path / "padded", 3)), poses)
    lines = [r.getMessage() for r in caplog.records]
    if said is None:
        assert lines == []
    else:
        assert len(lines) == 1 and "(f_10 before f_2)" in lines[0] and said in lines[0], lines


# -- (3) a trajectory of some frames only ------------------------------------------------------------------------
def test_a_key_frame_trajectory_fuses_the_frames_it_has(tmp_path, caplog):
    """Was: DataError "no pose within 20 ms of frame 100.100000 ...; 2 of 4 frame(s) unmatched"."""
    from tiny_inputs import write_sequence

    seq, _ = write_sequence(tmp_path, frames=4)
    lines = (seq / "groundtruth.txt").read_text().splitlines()
    (tmp_path / "keys.txt").write_text(f"{lines[0]}\n{lines[2]}\n")
    ds = open_dataset(seq)
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        got = given_poses(tmp_path / "keys.txt", ds)
    assert [None if p is None else p[0, 3] for p in got] == [0.0, None, pytest.approx(0.1), None]
    said = [r.getMessage() for r in caplog.records]
    assert said == [f"{tmp_path / 'keys.txt'}: 2 of 4 frames have no pose within 20 ms (the first: 100.100000) and "
                    f"are skipped"]
    (tmp_path / "none.txt").write_text("5 0 0 0 0 0 0 1\n")
    with pytest.raises(DataError, match=r"none.txt: no pose within 20 ms of frame 100.000000 .*4 of 4 frame\(s\)"):
        given_poses(tmp_path / "none.txt", ds)


# -- (4) odometry over frames of several cameras ------------------------------------------------------------------
def _two_cameras(tmp_path: Path, same: bool) -> Path:
    """Three gradient frames; frame 0001's own camera is the folder's (`same`) or one of twice the focal length."""
    import json

    ds = write_gradient_frames(tmp_path / "ds", 3)
    meta = json.loads((ds / "intrinsics.json").read_text())
    own = {k: meta[k] for k in ("fx", "fy", "cx", "cy", "width", "height")}
    meta["frames"] = {"0001": own if same else {**own, "fx": 80.0, "fy": 80.0}}
    (ds / "intrinsics.json").write_text(json.dumps(meta))
    return ds


def test_estimate_over_two_cameras_is_refused(tmp_path):
    """Was: exit 0, frame 0001 (fx 80) tracked and fused through frame 0000's camera (fx 40)."""
    from depthkit.fusion.sequence import check_one_camera

    ds = _two_cameras(tmp_path, same=False)
    refused(tmp_path, ds, 2, ["fuse", tmp_path / "linear.yaml", "--dataset", ds, "--poses", "estimate",
                              "--out", tmp_path / "out"],
            "--poses estimate: frames 0000 and 0001 have different cameras (48x36, fx 40; 48x36, fx 80)",
            "--poses FILE")
    check_one_camera(open_dataset(_two_cameras(tmp_path / "same", same=True)))  # one camera, stated twice


# -- (5) a COLMAP model's images.txt as --poses ------------------------------------------------------------------
def test_a_colmap_images_txt_as_poses_says_it_is_the_models(tmp_path):
    """Was: exit 1, "images.txt:4: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got 10"."""
    from colmap_frame import write_two_image_model
    from tiny_inputs import write_sequence

    seq, _ = write_sequence(tmp_path)
    write_two_image_model(tmp_path / "m")
    model = tmp_path / "m" / "sparse" / "0"
    refused(tmp_path, seq, 2, ["fuse", tmp_path / "linear.yaml", "--dataset", seq, "--poses", model / "images.txt",
                               "--out", tmp_path / "out"],
            f"--poses {model / 'images.txt'}: is a file of the COLMAP model {model}, in model units",
            "give a trajectory file")


# -- (6) intrinsics of another size: where they came from ------------------------------------------------------
def test_intrinsics_of_another_size_name_their_source(tmp_path):
    """Was: "RGB image is 48x36 but the intrinsics are for 64x48" (which intrinsics?)."""
    import json

    from tiny_inputs import write_sequence

    seq, _ = write_sequence(tmp_path)
    k = tmp_path / "k.json"
    k.write_text(json.dumps({"fx": 80.0, "fy": 80.0, "cx": 31.5, "cy": 23.5, "width": 64, "height": 48}))
    refused(tmp_path, seq, 1, ["fuse", tmp_path / "linear.yaml", "--dataset", seq, "--intrinsics", k,
                               "--out", tmp_path / "out"],
            f"RGB image is 48x36 but the intrinsics of {k} are for 64x48")
    (seq / "intrinsics.json").unlink()
    (seq / "rgb.txt").write_text("# freiburg1 (a 48x36 copy)\n" + (seq / "rgb.txt").read_text())
    with pytest.raises(DataError, match="RGB image is 48x36 but the intrinsics of TUM's published freiburg1 "
                                        "calibration are for 640x480"):
        open_dataset(seq)[0]


# -- (7) trajectory.txt's unit --------------------------------------------------------------------------------
def test_trajectory_of_a_model_without_scale_says_model_units(tmp_path):
    """Was: "# timestamp tx ty tz qx qy qz qw (camera-to-world, metres)" above positions in model units."""
    from colmap_frame import write_two_image_model

    write_two_image_model(tmp_path / "m")
    for extra, unit in (((), "model units, not metres"), (("--scale", "2"), "metres)")):
        out = tmp_path / ("out" + "".join(extra))
        res = invoke(tmp_path, "fuse", tmp_path / "linear.yaml", "--dataset", tmp_path / "m", "--sampler", "dataset",
                     "--min-views", "1", "--depth-max", "10", "--voxel", "0.05", "--no-objects", "--out", out, *extra)
        assert res.exit_code == 0, res.output
        header = (out / "trajectory.txt").read_text().splitlines()[1]
        assert header.startswith("# timestamp tx ty tz qx qy qz qw (camera-to-world, ") and unit in header, header


def test_limit_keeps_the_first_frames_poses(tmp_path, caplog):
    """--limit 2 of 4 frames: a trajectory of 2, 3 or 4 poses gives frames 0 and 1 poses 0 and 1, no warning."""
    ds = open_dataset(write_gradient_frames(tmp_path / "ds", 4))
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        for n in (2, 3, 4):
            got = given_poses(_log(tmp_path / f"p{n}.log", [float(i) for i in range(n)]), ds[:2])
            assert [p[0, 3] for p in got] == [0.0, 1.0]
    assert not caplog.records


# -- (8) a TUM sequence in nanoseconds ---------------------------------------------------------------------------
def test_a_sequence_in_nanoseconds_is_read_in_them(tmp_path, caplog):
    """Was: DataError "no depth time stamp lies within 20 ms of an RGB time stamp" (3 ms apart, in ns)."""
    from tiny_inputs import write_sequence

    seq, _ = write_sequence(tmp_path, frames=3)
    for name, offset in (("rgb.txt", 0.0), ("depth.txt", 3e-3), ("groundtruth.txt", 5e-3)):
        rows = [line.split(" ", 1) for line in (seq / name).read_text().splitlines()]
        (seq / name).write_text("".join(f"{round((float(t) + 1305031000 + offset) * 1e9)} {rest}\n"
                                        for t, rest in rows))
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        ds = open_dataset(seq)
    assert ds.names == ["1305031100000000000", "1305031100100000000", "1305031100200000000"]  # as written
    assert ds.timestamps == pytest.approx([1305031100.0, 1305031100.1, 1305031100.2])
    assert [p[0, 3] for p in ds.poses] == pytest.approx([0.0, 0.05, 0.1])
    said = [r.getMessage() for r in caplog.records]
    assert f"{seq / 'rgb.txt'}: its time stamps (1.30503e+18 ...) are too large for seconds; read as nanoseconds" \
        in said, said
