"""Hostile lifecycles of runs (round 39): `fuse` in a process whose current folder was removed, `batch --resume`
into a folder holding entries depthkit did not write, and repeated runs. Each case was a defect before (the
docstring of each test says how); real runs, no mocks. A refusal is one line (or one `depthkit.errors` exception)
naming the argument, file or folder, nothing is left at --out and the inputs are unchanged.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from cases import CWD_GONE_TAIL, in_a_removed_folder, tree_hash, up_to_cwd_gone
from tiny_inputs import write_sequence

LIN = "stages:\n  - {stage: predict, plugin: linear}\n"


@pytest.fixture(scope="module")
def seq(tmp_path_factory) -> Path:
    """A 3-frame TUM sequence (camera 5 cm apart along x) and linear.yaml beside it."""
    root = tmp_path_factory.mktemp("lifecycle39")
    s, _ = write_sequence(root)
    (root / "linear.yaml").write_text(LIN)
    return s


# -- depthkit.fuse with the current folder removed ------------------------------------------------------------------
FUSE_IN_A_REMOVED_FOLDER = """
import os, sys
gone, seq, out = sys.argv[1:4]
import depthkit
ds = depthkit.open_dataset(seq)  # opened before the folder goes: Open3D and torch are not loaded yet
assert "open3d" not in sys.modules
os.mkdir(gone); os.chdir(gone); os.rmdir(gone)
LIN = [{"stage": "predict", "plugin": "linear"}]
calls = {
    "dataset": lambda: depthkit.fuse(LIN, "seq", out + "-a"),
    "out_dir": lambda: depthkit.fuse(LIN, ds, "out"),
    "poses": lambda: depthkit.fuse(LIN, ds, out + "-b", poses="traj.txt"),
}
for name, call in calls.items():
    try:
        call()
        print(name, "no error")
    except depthkit.DepthkitError as err:
        print(name, type(err).__name__, err)
result = depthkit.fuse(LIN, ds, out, jobs=2)  # absolute paths, worker processes: as with a current folder
try:
    result.save("again")
except depthkit.DepthkitError as err:
    print("save", type(err).__name__, err)
print("fused", sorted(os.listdir(out)))
"""


def test_fuse_in_a_removed_current_folder(seq, tmp_path):
    """With the current folder removed, `depthkit.fuse(PIPE, DATASET, ABSOLUTE_OUT)` ended the whole process in
    Open3D's MKL ("Intel oneMKL FATAL ERROR: Cannot load …/libOpen3D.so", exit 2) when the dataset was opened
    before; with `jobs=2` it was a FileNotFoundError traceback from multiprocessing (spawn reads os.getcwd()); a
    relative out_dir was a FileNotFoundError from os.path.abspath, and `FuseResult.save("rel")` too. A relative
    dataset, out_dir or poses path is now one DataError naming the argument and the removed folder; absolute paths
    work (worker processes start in /)."""
    before = tree_hash(seq.parent)
    lines, stderr = in_a_removed_folder(FUSE_IN_A_REMOVED_FOLDER, tmp_path / "gone", seq, tmp_path / "out",
                                        timeout=240)
    tail = CWD_GONE_TAIL
    assert up_to_cwd_gone(lines[:-1]) == [
        f"dataset DataError seq: dataset {tail}", f"out_dir DataError out: out_dir {tail}",
        f"poses DataError traj.txt: poses {tail}", f"save DataError again: out_dir {tail}"], lines
    assert "scene.ply" in lines[-1] and "manifest.json" in lines[-1], lines[-1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and tree_hash(seq.parent) == before
    assert "Traceback" not in stderr and "FATAL" not in stderr, stderr


# -- batch --resume into a folder holding an empty folder or a symbolic link depthkit did not write ----------------
@pytest.fixture(scope="module")
def batch_out(seq, tmp_path_factory) -> Path:
    """A finished batch folder of the 3 frames (linear pipeline)."""
    out = tmp_path_factory.mktemp("lifecycle39-batch") / "out"
    done = depthkit_cli("-q", "batch", seq.parent / "linear.yaml", "--dataset", seq, "--out", out)
    assert done.returncode == 0, done.stderr
    return out


def depthkit_cli(*args: object) -> subprocess.CompletedProcess:
    from click.testing import CliRunner

    from depthkit.cli.main import main

    result = CliRunner().invoke(main, [str(a) for a in args])
    return subprocess.CompletedProcess(args, result.exit_code, result.stdout, result.stderr)


@pytest.mark.parametrize("kind", ["link to a folder", "empty folder"])
def test_resume_refuses_an_entry_depthkit_did_not_write(seq, batch_out, tmp_path, kind):
    """`batch --resume --out OUT` with `OUT/0004 -> /tmp/…` (a link to a folder) or an empty `OUT/mine/` exited 0,
    left it there and wrote a manifest calling the folder complete (a stray regular file was refused): os.walk
    passes over both. Now each is refused in the same one line, exit 2, naming it (and the link's target, which is
    never entered), and nothing under OUT or the target changes; --overwrite still replaces the folder."""
    from cli_result import refused

    target = tmp_path / "target"
    target.mkdir()
    (target / "keep.txt").write_text("mine\n")
    entry = batch_out / ("0004" if kind.startswith("link") else "mine")
    if kind.startswith("link"):
        entry.symlink_to(target)
    else:
        entry.mkdir()
    try:
        before, kept = tree_hash(batch_out), tree_hash(target)
        done = depthkit_cli("-q", "batch", seq.parent / "linear.yaml", "--dataset", seq, "--out", batch_out,
                            "--resume")
        shown = f"0004, a symbolic link to {target}, not followed" if kind.startswith("link") else \
            "mine/, an empty folder"
        refused(done, 2, f"--out {batch_out}: folder holds files depthkit did not write ({shown})", "--overwrite")
        assert tree_hash(batch_out) == before and tree_hash(target) == kept
    finally:
        entry.unlink() if entry.is_symlink() else entry.rmdir()


# -- the same fusion twice --------------------------------------------------------------------------------------------
def test_fuse_twice_and_with_two_jobs_is_byte_identical(seq, tmp_path):
    """`depthkit fuse` run twice (or with --jobs 2) wrote a different scene.ply (and preview.png, manifest.json):
    marching cubes puts several vertices at one position where the surface passes through a voxel corner, and
    sorted by position alone their order followed Open3D's varying block order. Only timings.json differs now."""
    from cli_result import depthkit

    outs = [tmp_path / name for name in ("a", "b", "jobs2")]
    for out, jobs in zip(outs, ("1", "1", "2"), strict=True):
        done = depthkit("-q", "fuse", seq.parent / "linear.yaml", "--dataset", seq, "--out", out, "--jobs", jobs)
        assert done.returncode == 0, done.stderr
    first = {k: h for k, h in tree_hash(outs[0]).items() if k != "timings.json"}
    assert "scene.ply" in first
    for out in outs[1:]:
        assert {k: h for k, h in tree_hash(out).items() if k != "timings.json"} == first, out
