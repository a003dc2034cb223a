"""Hostile `fuse` options, trajectories and fusion settings (CliRunner and the Python API, in process).

Each case was accepted silently with a wrong result, or refused naming the wrong option, before: a `.log` whose
ids skip was matched to the frames in order, `voxel=` beside `settings=` was ignored, fusion settings of a
wrong kind were read as something else or crashed, and `--scale-from` was refused as `--scale`. A refusal is one
line, no --out is left and the inputs are unchanged.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_sequence

import depthkit
from depthkit.cli.main import main
from depthkit.errors import DataError, UsageError
from depthkit.fusion import FusionSettings
from depthkit.poses import Trajectory, read_log, write_log


@pytest.fixture(scope="module")
def seq(tmp_path_factory) -> Path:
    """A 3-frame TUM sequence (camera 5 cm apart along x) and linear.yaml beside it."""
    root = tmp_path_factory.mktemp("hostile-fuse-options")
    s, _ = write_sequence(root)
    (root / "linear.yaml").write_text("stages:\n  - {stage: predict, plugin: linear}\n")
    return s


def digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def fuse(seq: Path, out: Path, *extra):
    args = ["-q", "fuse", seq.parent / "linear.yaml", "--dataset", seq, *extra, "--out", out]
    return CliRunner().invoke(main, [str(a) for a in args])


def refused(seq: Path, out: Path, code: int, extra: list, *needles: str) -> str:
    before = digest(seq.parent)
    line = one_line(fuse(seq, out, *extra), code, *needles)
    assert not out.exists() and digest(seq.parent) == before
    return line


def _log(path: Path, ids: list[str], count: int = 3) -> Path:
    """A .log of `count` poses 5 cm apart along x, with metadata lines `ids` (one per pose)."""
    poses = np.tile(np.eye(4), (count, 1, 1))
    poses[:, 0, 3] = 0.05 * np.arange(count)
    write_log(path, Trajectory(poses))
    lines = path.read_text().splitlines()
    for k, meta in enumerate(ids):
        lines[5 * k] = meta
    path.write_text("\n".join(lines) + "\n")
    return path


# -- trajectories ------------------------------------------------------------------------------------
def test_a_log_whose_ids_skip_is_refused_at_the_line(seq, tmp_path):
    """ids 0, 2, 5 (the poses of frames 0, 2 and 5): matched in order to frames 0, 1, 2, exit 0 with every later
    pose on the wrong frame; now refused at the first id that skips."""
    skip = _log(tmp_path / "skip.log", ["0 0 3", "2 2 3", "5 5 3"])
    refused(seq, tmp_path / "out", 1, ["--poses", skip],
            f"{skip}:6: pose id 2 where id 1 was expected; the poses of a .log are matched to the frames in order, "
            "so their ids must run 0, 1, 2, ... (one pose per frame)")
    late = _log(tmp_path / "late.log", ["1 1 2", "2 2 3", "3 3 4"])  # frames 1.. of a sequence: shifted by one
    refused(seq, tmp_path / "out", 1, ["--poses", late], f"{late}:1: pose id 1 where id 0 was expected")


def test_a_registration_log_of_frame_pairs_is_refused_as_no_trajectory(seq, tmp_path):
    """`i j n` lines (odometry between frames i and j) were read as the camera poses of frames 0, 1, 2."""
    pairs = _log(tmp_path / "pairs.log", ["0 1 3", "1 2 3", "2 3 3"])
    refused(seq, tmp_path / "out", 1, ["--poses", pairs],
            f"{pairs}:1: metadata '0 1 3' relates two frames (0 and 1): a log of pairwise registrations, not a "
            "trajectory (expected 'i i n' per pose)")


def test_a_log_with_comment_lines_and_open3d_ids_is_read(tmp_path):
    """`#` lines, which Open3D's reader skips, were refused as a metadata line; Open3D writes `i i i+1`."""
    path = _log(tmp_path / "o3d.log", ["0 0 1", "1 1 2", "2 2 3"])
    path.write_text("# written by Open3D\n" + path.read_text().replace("1 1 2\n", "1 1 2\n# pose 1\n"))
    assert np.allclose(read_log(path).positions[:, 0], [0.0, 0.05, 0.1])
    with pytest.raises(DataError, match=r"o3d\.log:1: expected 3 integers 'id id frame', got 'written by Open3D'"):
        read_log(_log(tmp_path / "o3d.log", ["written by Open3D"]))  # without its '#' the line is no comment


def test_a_consecutive_log_still_fuses(seq, tmp_path):
    good = _log(tmp_path / "good.log", ["0 0 3", "1 1 3", "2 2 3"])
    r = fuse(seq, tmp_path / "out", "--poses", good)
    assert r.exit_code == 0, r.output
    assert r.stdout.startswith("fused 3 frames (0 skipped)")


# -- options refused as the option that was given ------------------------------------------------------------
@pytest.mark.parametrize(("extra", "flags", "takes"), [
    (["--scale-from", "gt"], "--scale-from", "a COLMAP model or a --sparse-map"),  # was "--scale: for ..."
    # was "--scale, ...", then "--min-track-length/--min-tri-angle/--max-reprojection-error: for a COLMAP model or a
    # --sparse-map only" (a --sparse-map refuses it: COLMAP only)
    (["--min-track-length", "3"], "--min-track-length", "a COLMAP model"),
    (["--scale", "2"], "--scale", "a COLMAP model or a --sparse-map"),
])
def test_sparse_model_options_on_a_sequence_name_the_option_given(seq, tmp_path, extra, flags, takes):
    line = refused(seq, tmp_path / "out", 2, extra, f"{flags}: for {takes} only; {seq} is not a COLMAP model")
    assert line.startswith(f"depthkit: error: {flags}:")


# -- the Python API ------------------------------------------------------------------------------------------
def test_voxel_or_depth_max_beside_settings_is_refused(seq, tmp_path):
    """fuse(voxel=0.05, settings=FusionSettings(...)) fused at the settings' 1 cm, exit 0: voxel= was ignored."""
    lin = seq.parent / "linear.yaml"
    with pytest.raises(UsageError, match=r"^voxel=: given with settings=, which has its own; set voxel in the "
                                         r"FusionSettings$"):
        depthkit.fuse(lin, seq, tmp_path / "out", voxel=0.05, settings=FusionSettings(min_views=1))
    with pytest.raises(UsageError, match=r"^voxel= and depth_max=: given with settings="):
        depthkit.fuse(lin, seq, voxel=0.05, depth_max=2.0, settings=FusionSettings())
    assert not (tmp_path / "out").exists()
    result = depthkit.fuse(lin, seq, voxel=0.05)  # alone they still set the fusion
    assert result.metrics["volume"]["tsdf"]["voxel_m"] == 0.05


@pytest.mark.parametrize(("kw", "match"), [
    ({"trunc_voxels": float("inf")}, r"^trunc_voxels: expected a finite number of voxels, at least 1 \(a truncation "
                                     r"band thinner than one voxel leaves holes\), got inf"),  # was an empty scene
    ({"trunc_voxels": 0.5}, r"^trunc_voxels: .*got 0\.5$"),  # blamed --depth-max and the view angle
    ({"trunc_voxels": "8"}, r"^trunc_voxels: .*got '8'$"),  # was TypeError '>' not supported
    ({"object_stride": 0}, r"^object_stride: expected an integer of at least 1, got 0$"),  # read as 1
    ({"object_stride": float("nan")}, r"^object_stride: .*got nan$"),  # int(nan) ValueError at the first label
    ({"min_object_triangles": -1}, r"^min_object_triangles: expected an integer of at least 0, got -1$"),
    ({"objects": "no"}, r"^objects: expected True or False, got 'no'$"),  # "no" is true: objects were fused
    ({"confidence_weight": 0}, r"^confidence_weight: expected True or False, got 0$"),
    ({"block_resolution": 8.0}, r"^block_resolution: expected 4, 8, 16 or 32, got 8\.0$"),
])
def test_fusion_settings_out_of_range_or_of_a_wrong_kind_are_refused(seq, kw, match):
    with pytest.raises(UsageError, match=match):
        FusionSettings(**kw).check()
    with pytest.raises(UsageError, match=match):  # before any frame is completed
        depthkit.fuse(seq.parent / "linear.yaml", seq, settings=FusionSettings(**kw))


def test_overwrite_of_a_wrong_kind_is_refused_and_the_folder_kept(seq, tmp_path):
    """fuse(out, overwrite="no"): "no" is true, so a folder of the user's files was replaced by the fusion."""
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    for value in ("no", 0, None):
        with pytest.raises(UsageError, match=f"^overwrite: expected True or False, got {value!r}$"):
            depthkit.fuse(seq.parent / "linear.yaml", seq, mine, overwrite=value)
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]


def test_every_past_the_sequence_fuses_one_frame_and_says_so(seq, tmp_path, caplog):
    """--every 5 on 3 frames fused frame 0 alone without a word (a scene from one view)."""
    r = CliRunner().invoke(main, [str(a) for a in ["fuse", seq.parent / "linear.yaml", "--dataset", seq,
                                                   "--every", "5", "--out", tmp_path / "out"]])
    assert r.exit_code == 0, r.output
    assert r.stdout.startswith("fused 1 frame")
    warned = [x.getMessage() for x in caplog.records if "--every 5 on 3 frames" in x.getMessage()]
    assert len(warned) == 1 and "--every 2 or less" in warned[0] and "\n" not in warned[0]
