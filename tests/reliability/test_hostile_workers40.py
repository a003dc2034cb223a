"""Hostile worker, backend and resume lifecycles (round 40): each case was a defect before (the docstring of each
test says how); real runs, no mocks.
"""
from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pytest
from cli_result import depthkit, refused
from tiny_inputs import write_gradient_frames

LIN = "stages:\n  - {stage: predict, plugin: linear}\n"


def files(folder: Path) -> dict[str, str]:
    """{relpath: sha256} of every file under `folder` but timings.json (seconds)."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "timings.json"}


@pytest.fixture(scope="module")
def frames(tmp_path_factory) -> Path:
    """Three gradient frames and linear.yaml beside them."""
    root = tmp_path_factory.mktemp("workers40")
    (root / "linear.yaml").write_text(LIN)
    return write_gradient_frames(root / "frames", 3)


@pytest.mark.parametrize("task, frame", [("batch", "0001"), ("evaluate", "frames/0001")])
def test_resume_rewrites_an_emptied_frame_folder(frames, tmp_path, task, frame):
    """A run's frame folder emptied (its files deleted, the folder kept), then `--resume`: refused, exit 2, as
    "folder holds files depthkit did not write (0001/, an empty folder); pass --overwrite", while a frame folder
    deleted whole is run again. An empty folder that the run's manifest lists files in is the run's own: the frame
    is run again and the folder equals a clean run's; an empty folder the manifest does not name is still refused."""
    pipe = frames.parent / "linear.yaml"
    clean, out = tmp_path / "clean", tmp_path / "out"
    for folder in (clean, out):
        assert depthkit(task, pipe, "--dataset", frames, "--out", folder).returncode == 0
    for p in (out / frame).iterdir():
        p.unlink()
    done = depthkit(task, pipe, "--dataset", frames, "--out", out, "--resume")
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    assert files(out) == files(clean)
    stray = out / frame.replace("0001", "0009")
    stray.mkdir()
    before = files(out)
    done = depthkit(task, pipe, "--dataset", frames, "--out", out, "--resume")
    refused(done, 2, "0009/, an empty folder", "--overwrite")
    assert files(out) == before and stray.is_dir()
    shutil.rmtree(stray)
