"""Hostile pipeline and training config files through the command line (in process): one line, no output.

Each was a hang (an alias bomb printed in an error message, a FIFO with no writer, 100000 DataLoader
workers), an internal error (a parameter named 1, inputs of the wrong type) or a progress line and then the
error (a bad checkpoint or label file found only when its stage ran).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from depthkit.cli.main import main

sys.path.insert(0, str(Path(__file__).parent))
from cases import TRAIN_CONFIG, write_frame  # noqa: E402

BOMB = "description:\n  - &a [x,x,x,x,x,x,x,x,x]\n" + "".join(
    f"  - &{c} [" + ",".join([f"*{p}"] * 9) + "]\n" for p, c in zip("abcdefgh", "bcdefghi", strict=True))


@pytest.fixture(scope="module")
def frame(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("hostile") / "in"
    write_frame(folder)
    return folder


def one_line(result, code: int, needle: str) -> None:
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == code and len(lines) == 1, (result.exit_code, result.stderr)
    assert lines[0].startswith("depthkit: error:") and needle in lines[0], lines[0]


@pytest.mark.parametrize("text,code,needle", [
    (BOMB + "stages: [{stage: predict, plugin: guided, spacing: *i}]\n", 2, "holds more than 1000000 values"),
    ("- {stage: predict, plugin: linear, params: {1: 2}}\n", 2, "parameter names are text"),
    ("inputs: {gt: true}\nstages: [{type: predict.linear}]\n", 2, "input 'gt' must be a file path"),
    ("- {stage: segment, plugin: felzenszwalb}\n- {stage: predict, plugin: ednet, checkpoint: BAD, device: cpu}\n",
     1, "unreadable or corrupt"),
    ("- {stage: segment, plugin: labels, path: BAD}\n- {stage: predict, plugin: per-object}\n", 1,
     "not a readable label image"),
])
def test_run_refuses_in_one_line_without_output(frame, tmp_path, text, code, needle) -> None:
    bad = tmp_path / "bad.bin"
    bad.write_bytes(b"garbage" * 10)
    pipe = tmp_path / "p.yaml"
    pipe.write_text(text.replace("BAD", str(bad)))
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["run", str(pipe), "--rgb", str(frame / "rgb.png"), "--sparse",
                                       str(frame / "sparse.csv"), "--intrinsics", str(frame / "k.json"),
                                       "--out", str(out)])
    one_line(result, code, needle)
    assert not out.exists()


def test_validate_a_fifo_nothing_writes_to(tmp_path) -> None:
    fifo = tmp_path / "p.yaml"
    os.mkfifo(fifo)
    one_line(CliRunner().invoke(main, ["validate", str(fifo)]), 2, "named pipe (FIFO) that nothing writes to")


def test_train_refuses_100000_workers_before_reading_data(frame, tmp_path) -> None:
    config = tmp_path / "t.yaml"
    config.write_text(TRAIN_CONFIG.replace("data: data", f"data: {frame / 'data'}") + "workers: 100000\n")
    out = tmp_path / "run"
    one_line(CliRunner().invoke(main, ["train", str(config), "--out", str(out)]), 2, "workers must be an integer")
    assert not out.exists()


def test_evaluate_reads_a_bad_checkpoint_once_before_any_frame(frame, tmp_path) -> None:
    """Was a progress line and a failure for every frame, then 'no frame ran'."""
    bad = tmp_path / "g.pt"
    bad.write_bytes(b"garbage" * 10)
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"- {{stage: predict, plugin: ednet, checkpoint: {bad}, device: cpu}}\n")
    out = tmp_path / "ev"
    result = CliRunner().invoke(main, ["evaluate", str(pipe), "--dataset", str(frame / "data"), "--out", str(out)])
    one_line(result, 1, "unreadable or corrupt, not a depthkit checkpoint")
    assert not out.exists()
