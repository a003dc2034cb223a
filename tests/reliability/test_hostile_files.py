"""Hostile file contents, one reader at a time: special files inside dataset folders, .npy dtypes, ASCII PLY rows,
trajectory numbers and the training edge cache. Each case was accepted silently, or refused with a line that
named another problem (or a traceback), before.

Decided and documented, not changed: a JPEG's EXIF orientation is not applied (the pixels as stored, as the
sensor, COLMAP and OpenCV use them; one warning, `test_hostile_images.py`); an RGBA image's alpha is dropped, its
transparent pixels keep their stored colours; an animated GIF/PNG/WebP or a multi-page TIFF gives its first frame.
"""
from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames, write_sequence

from depthkit.cli.main import main

H, W = 36, 48


def evaluate(tmp_path: Path, dataset: Path):
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    return CliRunner().invoke(main, ["-q", "evaluate", str(tmp_path / "linear.yaml"), "--dataset", str(dataset),
                                     "--out", str(tmp_path / "out")])


def refused(tmp_path: Path, dataset: Path, *needles: str) -> str:
    """The one line of an `evaluate` refused with exit 1, leaving no --out."""
    line = one_line(evaluate(tmp_path, dataset), 1, *needles)
    assert not (tmp_path / "out").exists()
    return line


def special(path: Path, kind: str) -> None:
    """Make `path` a named pipe, a socket (left bound: a closed socket file stays a socket) or a link to a device."""
    if path.exists() or path.is_symlink():
        path.unlink()
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "socket":
        sock = socket.socket(socket.AF_UNIX)
        sock.bind(str(path))
        sock.close()
    else:
        path.symlink_to("/dev/zero")


KINDS = {"fifo": "is a named pipe (FIFO), not a regular file", "socket": "is a socket, not a regular file",
         "device": "is a device, not a regular file"}


# -- special files inside dataset folders --------------------------------------------------------------------
@pytest.mark.parametrize("kind", list(KINDS))
def test_a_special_file_among_the_frames_is_named_for_what_it_is(tmp_path, kind):
    """depth/0001.png a FIFO, socket or link to /dev/zero: refused up front (nothing opens it), but as 'is not a
    regular file', which did not say what it was."""
    data = write_gradient_frames(tmp_path / "data", 2)
    special(data / "depth" / "0001.png", kind)
    refused(tmp_path, data, f"{data / 'depth' / '0001.png'}: {KINDS[kind]}; expected a png/npy file")


@pytest.mark.parametrize("name, expected", [
    ("intrinsics.json", "the dataset's camera intrinsics as a JSON file"),
    ("frames.csv", "the frame folder's frame-to-scene list as a text file"),
])
def test_a_fifo_as_a_frame_folders_own_file_is_refused(tmp_path, name, expected):
    """A FIFO intrinsics.json was 'intrinsics.json not found'; a FIFO frames.csv was ignored (exit 0, no scenes)."""
    data = write_gradient_frames(tmp_path / "data", 2)
    special(data / name, "fifo")
    refused(tmp_path, data, f"{data / name}: is a named pipe (FIFO), not a regular file; expected {expected}")


def test_a_tum_sequences_fifo_lists_and_camera_file_are_refused(tmp_path):
    """rgb.txt a FIFO made the sequence a frame folder ('intrinsics.json: no depth_scale key'); intrinsics.json a
    FIFO was skipped (the published camera of a freiburg folder would have been used instead, silently); a listed
    depth PNG that is a FIFO was 'listed in depth.txt:1 but not found'."""
    seq, _ = write_sequence(tmp_path / "a")
    special(seq / "rgb.txt", "fifo")
    refused(tmp_path, seq, f"{seq / 'rgb.txt'}: is a named pipe (FIFO), not a regular file; expected the TUM "
                           "sequence's list of RGB images as a text file")
    seq, _ = write_sequence(tmp_path / "b")
    special(seq / "intrinsics.json", "fifo")
    refused(tmp_path, seq, f"{seq / 'intrinsics.json'}: is a named pipe (FIFO)")
    seq, _ = write_sequence(tmp_path / "c")
    special(seq / "depth" / "100.000000.png", "fifo")
    refused(tmp_path, seq, f"{seq / 'depth' / '100.000000.png'}: listed in {seq / 'depth.txt'}:1 but is a named pipe "
                           "(FIFO), not a regular file")


def test_hidden_and_desktop_files_among_the_frames_are_ignored(tmp_path):
    """AppleDouble `._0000.png`, .DS_Store, Thumbs.db and an editor's swap file beside the frames: not frames."""
    data = write_gradient_frames(tmp_path / "data", 2)
    for folder in (data, data / "rgb", data / "depth"):
        for name in ("._0000.png", ".DS_Store", "Thumbs.db", ".0001.png.swp"):
            (folder / name).write_bytes(b"\x00\x05\x16\x07 not an image")
    result = evaluate(tmp_path, data)
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "out" / "frames").iterdir()) == ["0000", "0001"]
