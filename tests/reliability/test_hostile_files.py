"""Hostile file contents, one reader at a time: special files inside dataset folders, .npy dtypes, ASCII PLY rows,
trajectory numbers and the training edge cache. Each case was accepted silently, or refused with a line that
named another problem (or a traceback), before.

Decided and documented, not changed: a JPEG's EXIF orientation is not applied (the pixels as stored, as the
sensor, COLMAP and OpenCV use them; one warning, `test_hostile_images.py`); an RGBA image's alpha is dropped, its
transparent pixels keep their stored colours; an animated GIF/PNG/WebP or a multi-page TIFF gives its first frame.
"""
from __future__ import annotations

import io
import logging
import os
import socket
from pathlib import Path

import numpy as np
import pytest
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames, write_sequence

from depthkit.cli.main import main
from depthkit.errors import DataError
from depthkit.io.images import read_depth, read_labels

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


# -- .npy depth: dtypes ---------------------------------------------------------------------------------------
def _npy(path: Path, array: np.ndarray, **kw) -> Path:
    np.save(path, array, **kw)
    return path


def test_an_object_npy_is_refused_by_its_header_and_never_unpickled(tmp_path):
    """A pickled array was 'not a readable .npy array (ValueError)': now it says what the file holds and why."""
    for name, read in (("s.npy", lambda p: read_depth(p)), ("l.npy", read_labels)):
        bad = _npy(tmp_path / name, np.array([[1, {"a": 1}]], dtype=object), allow_pickle=True)
        with pytest.raises(DataError, match=rf"{name}: not a readable \.npy array: it holds Python objects "
                                            r"\(dtype object\), a pickle, which depthkit never loads"):
            read(bad)


@pytest.mark.parametrize("dtype", ["m8[ms]", "c8", "?", "M8[s]"])
def test_an_npy_of_no_real_numbers_is_refused(tmp_path, dtype):
    """timedelta64 millimetres were read as integer depths (numpy counts timedelta64 an integer type), exit 0."""
    arr = np.full((H, W), 1500).astype(dtype)
    with pytest.raises(DataError, match=r"d\.npy: depth \.npy must hold numbers \(integers or floats\), got dtype "):
        read_depth(_npy(tmp_path / "d.npy", arr), scale=1000)
    if dtype.startswith("m"):
        with pytest.raises(DataError, match=r"l\.npy: label \.npy must hold integer ids, got dtype timedelta64"):
            read_labels(_npy(tmp_path / "l.npy", arr))


def test_npy_byte_orders_layouts_and_widths_read_the_same_metres(tmp_path):
    ref = np.random.default_rng(0).uniform(0.5, 4.0, (H, W)).astype(np.float32)
    for name, arr in (("be.npy", ref.astype(">f4")), ("fortran.npy", np.asfortranarray(ref)),
                      ("f64.npy", ref.astype(np.float64)), ("long.npy", ref.astype(np.longdouble))):
        assert np.array_equal(read_depth(_npy(tmp_path / name, arr)), ref), name
    half = read_depth(_npy(tmp_path / "f16.npy", ref.astype(np.float16)))
    assert np.allclose(half, ref, rtol=1e-3)
    mm = np.round(ref * 1000).astype(">u2")
    assert np.allclose(read_depth(_npy(tmp_path / "mm.npy", mm), scale=1000), mm / 1000.0)


# -- the training edge cache ------------------------------------------------------------------------------------
def test_a_damaged_edge_cache_file_is_computed_again(tmp_path, caplog):
    """A cut, foreign, pickled or wrong-size file in the (shareable) edge cache ended training with a ValueError
    from np.load or reshape; now one warning, the edges computed again and the file replaced."""
    from depthkit.training.data import EdgeCache
    from depthkit.training.synthetic import SyntheticDataset

    sample = SyntheticDataset(1, width=40, height=30)[0]
    settings = {"segment": "felzenszwalb", "edge": "canny"}
    cache = EdgeCache(settings, tmp_path)
    want = cache.edges(sample)
    (path,) = cache.folder.iterdir()  # type: ignore[union-attr]
    good = path.read_bytes()
    pickled = io.BytesIO()
    np.save(pickled, np.array([None, 1], dtype=object), allow_pickle=True)
    small = io.BytesIO()
    np.save(small, np.zeros(3, np.uint8))
    for damaged in (good[:100], b"", b"hello", pickled.getvalue(), small.getvalue()):
        path.write_bytes(damaged)
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="depthkit"):
            assert np.array_equal(EdgeCache(settings, tmp_path).edges(sample), want)
        assert [r.getMessage().split(": edge-cache file ")[0] for r in caplog.records] == [str(path)]
        assert path.read_bytes() == good
