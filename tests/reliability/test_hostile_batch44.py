"""Hostile batch, evaluate and resume runs (round 44): each case was a defect before (the docstring of each test
says how); real runs of tiny frames, no mocks.

- `batch` (or `evaluate`) `--resume --overwrite`: exit 0, the run resumed in place and `--overwrite` did nothing:
  a file depthkit did not write (`0001/notes.txt`) stayed in a folder the manifest then called complete, and the
  next `--resume` refused the folder for it. Now both flags together are one line, exit 2, before anything is read
  or written (as `sfm` and `train` refuse them), and the folder is as it was;
- a frame's input file replaced while that frame ran (the dataset regenerated under a long batch): its manifest
  recorded the inputs as they were after the frame, i.e. the new file, so `--resume` skipped the frame and kept the
  result of the old file. The inputs are stat'ed when the frame starts now: `--resume` runs it again, and the
  folder equals a clean run's on the new inputs (batch and evaluate);
- two frames' same-size inputs swapped with `mv` while their mtimes were equal (files from a tar or zip, with
  whole-second or two-second mtimes; `cp -p`, `touch -r`): the manifest's size and mtime matched, `--resume`
  skipped both frames and kept each one's results for the other's file. The manifest records each input's ctime
  too now (which no tool sets back): both frames run again, with the swapped predictions;
- `batch -q --jobs 2` (any pool of workers) printed each worker's warnings ("sampling: only 1 FAST corners have
  valid depth ...") on stderr despite `-q` (only errors), without the "depthkit: " prefix, and `-v` showed none of
  the workers' INFO lines: the workers logged to their own stderr through Python's last-resort handler. Their
  records go through the driver's logging now, as with `--jobs 1`: `-q` leaves the one error line.
"""
from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from cli_frames import invoke
from cli_result import depthkit, one_line
from tiny_inputs import write_gradient_frames

from depthkit.datasets import open_dataset
from depthkit.evaluation import run_evaluation
from depthkit.pipeline import Pipeline
from depthkit.plugin import Plugin
from depthkit.registry import REGISTRIES
from depthkit.runner.batch import run_batch

W, H = 48, 36
SAMPLING = {"samples": 20, "seed": 0}


def tree(folder: Path) -> dict[str, str]:
    """sha256 of every file under `folder` but timings.json and summary.md (seconds)."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name not in ("timings.json", "summary.md")}


@pytest.fixture
def frames(tmp_path) -> Path:
    """Three gradient frames of W×H."""
    return write_gradient_frames(tmp_path / "frames", 3, W, H)


@pytest.mark.parametrize("task", ["batch", "evaluate"])
def test_resume_with_overwrite_is_one_line_and_changes_nothing(frames, tmp_path, task) -> None:
    out = tmp_path / "out"
    args = [task, tmp_path / "linear.yaml", "--dataset", frames, "--samples", 20, "--out", out]
    one_line(invoke(tmp_path, *args, "--resume", "--overwrite"), 2, "--resume and --overwrite", "not both")
    assert not out.exists()
    assert invoke(tmp_path, *args).exit_code == 0
    note = out / ("0001" if task == "batch" else "frames/0001") / "notes.txt"
    note.write_text("mine\n")
    before = tree(out)
    one_line(invoke(tmp_path, *args, "--resume", "--overwrite"), 2, "--resume and --overwrite")
    assert tree(out) == before


class Swapper(Plugin):
    """predict: a constant 2 m, and while frame `name` runs, `SWAP[name]` = (src, dst) copied over its input."""

    name = "swapper44"
    requires = ("sparse",)
    provides = ("depth_pred",)
    SWAP: dict[str, tuple[Path, Path]] = {}

    def run(self, frame) -> None:
        frame.set_depth_pred(np.full(frame.shape, 2.0, np.float32))
        if frame.name in self.SWAP:
            shutil.copy(*self.SWAP.pop(frame.name))


@pytest.fixture
def swapper():
    REGISTRIES["predict"].register(Swapper)
    yield [{"stage": "predict", "plugin": Swapper.name}, {"stage": "segment", "plugin": "felzenszwalb"}]
    REGISTRIES["predict"]._plugins.pop(Swapper.name, None)
    Swapper.SWAP.clear()


def run(task: str, stages: list, frames: Path, out: Path, **kw):
    go = run_batch if task == "batch" else run_evaluation
    return go(Pipeline.from_data(stages), open_dataset(frames), SAMPLING, out, progress=False, **kw)[1]


@pytest.mark.parametrize("task", ["batch", "evaluate"])
def test_an_input_replaced_while_its_frame_runs_is_run_again_on_resume(frames, tmp_path, swapper, task) -> None:
    newer = tmp_path / "newer.png"
    shutil.copy(frames / "rgb" / "0002.png", newer)
    Swapper.SWAP["0001"] = (newer, frames / "rgb" / "0001.png")
    out, clean = tmp_path / "out", tmp_path / "clean"
    run(task, swapper, frames, out)
    report = run(task, swapper, frames, out, resume=True)
    assert report.execution["ran"] == 1 and [o.name for o in report.outcomes if o.status == "done"] == ["0001"]
    run(task, swapper, frames, clean)
    assert tree(out) == tree(clean)


def test_same_size_inputs_swapped_with_equal_mtimes_are_run_again(frames, tmp_path) -> None:
    preds = tmp_path / "preds"
    preds.mkdir()
    for i in range(3):
        np.save(preds / f"{i:04d}.npy", np.full((H, W), 1.0 + i, np.float32))
        os.utime(preds / f"{i:04d}.npy", ns=(1_700_000_000_000_000_000,) * 2)  # as a tar gives them: one second
    stages = [{"stage": "predict", "plugin": "file", "params": {"path": str(preds / "{name}.npy")}}]
    out, clean = tmp_path / "out", tmp_path / "clean"
    run("batch", stages, frames, out)
    os.replace(preds / "0000.npy", preds / "t.npy")
    os.replace(preds / "0002.npy", preds / "0000.npy")
    os.replace(preds / "t.npy", preds / "0002.npy")
    report = run("batch", stages, frames, out, resume=True)
    assert report.execution["ran"] == 2 and report.execution["skipped"] == 1
    assert float(np.load(out / "0000" / "depth.npy").mean()) == pytest.approx(3.0)
    run("batch", stages, frames, clean)
    assert tree(out) == tree(clean)


def test_a_pool_workers_warnings_go_through_the_drivers_logging(frames, tmp_path) -> None:
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    done = depthkit("-q", "batch", tmp_path / "linear.yaml", "--dataset", frames, "--sampler", "keypoints",
                    "--samples", 30, "--jobs", 2, "--no-meshes", "--out", tmp_path / "out")
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert done.returncode == 1 and lines == [f"depthkit: error: 1 of 3 frames failed (0000); see "
                                              f"{tmp_path / 'out' / 'failures.csv'}"], done.stderr
