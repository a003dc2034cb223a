"""Leftovers of the reliability rounds, third part: `sfm` on a frame folder without frames.csv, `view` of a named
pipe, hidden files in a COLMAP model's images/, undecodable path bytes on the progress and summary lines, a
`--min-views` that can never be met, and a TUM side file that is a named pipe a writer holds open."""
from __future__ import annotations

import logging
import os
from pathlib import Path

import pytest
from cli_result import depthkit, one_line, refused
from click.testing import CliRunner
from colmap_frame import write_two_image_model
from tiny_inputs import write_gradient_frames, write_sequence

from depthkit.cli.main import main
from depthkit.errors import DataError

LATIN = os.fsdecode(b"caf\xe9")  # a name that is not UTF-8 (legal on Linux)


def cli(*args: str | Path):
    return CliRunner().invoke(main, [str(a) for a in args])


# -- 6. a TUM side file that is a named pipe a writer holds open -----------------------------------------------
@pytest.fixture
def held_fifo():
    """`make(path)`: a named pipe at `path` that this process holds open for writing (a reader would wait)."""
    fds: list[int] = []

    def make(path: Path) -> Path:
        path.unlink(missing_ok=True)
        os.mkfifo(path)
        fds.append(os.open(path, os.O_RDWR | os.O_NONBLOCK))
        return path

    yield make
    for fd in fds:
        os.close(fd)


@pytest.mark.parametrize("command", ["batch", "fuse", "sfm"])
def test_a_held_groundtruth_fifo_is_refused_before_it_is_opened(tmp_path, held_fifo, command):
    """`batch`/`fuse` waited for the writer of a FIFO groundtruth.txt to finish (for ever, if it never did)."""
    seq, _ = write_sequence(tmp_path)
    gt = held_fifo(seq / "groundtruth.txt")
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    args = {"batch": ["batch", tmp_path / "p.yaml", "--dataset", seq, "--samples", "20", "--no-meshes"],
            "fuse": ["fuse", tmp_path / "p.yaml", "--dataset", seq], "sfm": ["sfm", seq]}[command]
    done = depthkit(*args, "--out", tmp_path / "out", timeout=60)
    refused(done, 1, f"{gt}: is a named pipe (FIFO), not a regular file; expected the TUM sequence's ground-truth "
                     "trajectory as a text file")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", ["rgb.txt", "depth.txt", "associations.txt", "groundtruth.txt"])
def test_every_tum_side_file_that_is_a_pipe_is_refused_by_the_reader_itself(tmp_path, name):
    """`open_tum` and `sfm`'s `list_source` check before they open (not only `detect_layout`): a FIFO rgb.txt
    left sfm reading the sequence as a plain image folder ("found 0")."""
    from depthkit.datasets.tum import open_tum
    from depthkit.sfm import list_source

    seq, _ = write_sequence(tmp_path)
    (seq / name).unlink(missing_ok=True)
    os.mkfifo(seq / name)
    for reader in (open_tum, list_source):
        with pytest.raises(DataError, match=f"{name}: is a named pipe \\(FIFO\\), not a regular file; expected the "
                                            "TUM sequence's"):
            reader(seq)


def test_a_side_file_that_is_a_folder_keeps_its_own_message(tmp_path):
    """The check names only pipes, sockets and devices: a folder groundtruth.txt is read_text's line, as before."""
    seq, _ = write_sequence(tmp_path)
    (seq / "groundtruth.txt").unlink()
    (seq / "groundtruth.txt").mkdir()
    from depthkit.datasets.tum import open_tum

    with pytest.raises(DataError, match="trajectory path is a folder, not a file"):
        open_tum(seq)
