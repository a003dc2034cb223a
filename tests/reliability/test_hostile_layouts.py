"""Hostile dataset layouts at the command line (CliRunner, in process): each case was accepted silently with a wrong
result, or refused with a line that blamed the wrong file, before.

Every dataset is built here, a few pixels large; a refusal is one line naming the file, exit 1, no --out left and
the inputs unchanged. A frame that is bad inside a good dataset is recorded in failures.csv, as `batch` does.
"""
from __future__ import annotations

import csv
import hashlib
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames, write_sequence

from depthkit.cli.main import main
from depthkit.datasets import open_dataset

DRIVE = "2011_09_26_drive_0002_sync"


def digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def evaluate(tmp_path: Path, dataset: Path, *extra: str):
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    args = ["-q", "evaluate", tmp_path / "linear.yaml", "--dataset", dataset, "--out", tmp_path / "out", *extra]
    return CliRunner().invoke(main, [str(a) for a in args])


def refused(tmp_path: Path, dataset: Path, *needles: str) -> str:
    """The one line of an `evaluate` that is refused with exit 1, which leaves no --out and the inputs as they were."""
    before = digest(dataset)
    line = one_line(evaluate(tmp_path, dataset), 1, *needles)
    assert not (tmp_path / "out").exists() and digest(dataset) == before
    return line


# -- TUM ---------------------------------------------------------------------------------------------
def test_a_depth_time_stamp_listed_with_two_files_is_refused(tmp_path):
    """depth.txt naming two files at one time stamp: frame 100.0 was scored against frame 100.2's depth (the first
    of the two), exit 0."""
    seq, _ = write_sequence(tmp_path / "data")
    lines = (seq / "depth.txt").read_text().splitlines()
    (seq / "depth.txt").write_text("\n".join(["100.000000 depth/100.200000.png", *lines]) + "\n")
    refused(tmp_path, seq, f"{seq / 'depth.txt'}: time stamp 100.000000 is listed twice, with 100.200000.png and "
                           "100.000000.png; which file is the frame at that time cannot be told")
    (seq / "depth.txt").write_text("\n".join([*lines, lines[0]]) + "\n")  # a line repeated as it is: harmless
    assert [f.name for f in (open_dataset(seq).files(i)[1] for i in range(3))] == [
        "100.000000.png", "100.100000.png", "100.200000.png"]


@pytest.mark.parametrize("kind", ["folder", "broken link"])
def test_a_groundtruth_txt_that_is_no_file_is_refused(tmp_path, kind):
    """A groundtruth.txt that is a folder or a broken link was skipped: the sequence ran without its poses, exit 0."""
    seq, _ = write_sequence(tmp_path / "data")
    (seq / "groundtruth.txt").unlink()
    if kind == "folder":
        (seq / "groundtruth.txt").mkdir()
        refused(tmp_path, seq, f"{seq / 'groundtruth.txt'}: trajectory path is a folder, not a file")
    else:
        (seq / "groundtruth.txt").symlink_to(tmp_path / "gone.txt")
        refused(tmp_path, seq, f"{seq / 'groundtruth.txt'}: trajectory file is a broken symbolic link (to "
                               f"{tmp_path / 'gone.txt'}, which does not exist)")


# -- Open3D layout -------------------------------------------------------------------------------------
def _open3d(root: Path, depth_stems: tuple[str, ...]) -> Path:
    from depthkit.io.images import write_depth_png, write_png

    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    for i in range(3):
        write_png(root / "color" / f"{i:06d}.png", np.full((12, 16, 3), 40 * i, np.uint8))
    for i, stem in enumerate(depth_stems):
        write_depth_png(root / "depth" / f"{stem}.png", np.full((12, 16), 1.0 + i, np.float32))
    (root / "camera_intrinsic.json").write_text(json.dumps(
        {"width": 16, "height": 12, "intrinsic_matrix": [20.0, 0, 0, 0, 20.0, 0, 7.5, 5.5, 1]}))
    return root


def test_open3d_pairs_in_order_only_when_no_name_is_shared(tmp_path):
    """color/ 0..2 beside depth/ 0, 2, 3 (frame 1's depth missing, an extra one): paired in sorted order, frame 1
    took frame 2's depth and frame 2 the extra one's, exit 0."""
    data = _open3d(tmp_path / "data", ("000000", "000002", "000003"))
    refused(tmp_path, data, f"{data / 'color' / '000001.png'}: has no matching depth file with the same name",
            "(2 unmatched file(s))")
    other = _open3d(tmp_path / "other", ("d0", "d1", "d2"))  # no name shared: Open3D's pairing in order, as before
    assert [float(s.gt[0, 0]) for s in open_dataset(other)] == [1.0, 2.0, 3.0]
