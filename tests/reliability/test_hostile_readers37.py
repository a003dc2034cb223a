"""Hostile files for the dataset readers, round 37: each case was a defect before (the docstring of each test says
how), through the command line in process (CliRunner); a refusal is one line naming the file, no --out left and
the inputs unchanged.

- a PLY point map (`--sparse-map`) whose header holds a `comment` or `obj_info` line of 1024 bytes or more: Open3D's
  PLY reader (RPly) failed an assertion and aborted the whole process (SIGABRT, exit 134, not a word on stderr);
- a valid PLY point map whose vertex properties put `z` before `x` or `y` (`z x y`, or normals `nz ny nx`) was
  refused as "truncated or malformed PLY: ... RPly: Aborted by user" (Open3D moves to the next vertex at `z`);
- a TUM sequence whose groundtruth.txt holds its time stamps in nanoseconds (as `--poses FILE` already reads them)
  was refused: "no pose lies within 20 ms of any frame (... poses 100000000000.000..100200000000.000 s)";
- a frames.csv with an unclosed quote gave its frame the rest of the file as its scene (the later frames none),
  exit 0; a header `Frame,Scene` was read as no scene column at all, silently; a field over csv's limit was "cannot
  read frames.csv (Error)" and a Latin-1 or UTF-16 file "(UnicodeDecodeError)", naming neither line nor byte.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from cli_frames import digest, invoke, refused
from tiny_inputs import write_gradient_frames, write_sequence

XYZ = "property float x\nproperty float y\nproperty float z\n"


def map_batch(tmp_path: Path, seq: Path, ply: Path) -> list:
    return ["batch", tmp_path / "linear.yaml", "--dataset", seq, "--sampler", "dataset", "--no-meshes",
            "--sparse-map", ply, "--poses", seq / "groundtruth.txt", "--out", tmp_path / "out"]


def evaluate(tmp_path: Path, dataset: Path, *extra) -> list:
    return ["evaluate", tmp_path / "linear.yaml", "--dataset", dataset, "--out", tmp_path / "out", *extra]


# -- PLY point maps ----------------------------------------------------------------------------------------------
def _ascii_ply(path: Path, xyz: np.ndarray, header_extra: bytes = b"", eol: bytes = b"\n") -> Path:
    head = b"ply" + eol + b"format ascii 1.0" + eol + header_extra + f"element vertex {len(xyz)}".encode() + eol
    head += XYZ.replace("\n", eol.decode()).encode() + b"end_header" + eol
    path.write_bytes(head + "".join(f"{x:.6f} {y:.6f} {z:.6f}{eol.decode()}" for x, y, z in xyz).encode())
    return path


@pytest.mark.parametrize("keyword, eol, length", [("comment", b"\n", 1024), ("obj_info", b"\n", 5000),
                                                  ("comment", b"\r\n", 1023)])
def test_a_ply_header_comment_open3d_cannot_hold_is_one_line_not_an_abort(tmp_path, keyword, eol, length):
    """A comment of 1024 bytes (a CR counts) in map.ply's header: `batch --sparse-map` died of SIGABRT in Open3D's
    RPly (`assert(strlen(comment) < LINESIZE)`), no line, exit 134. One byte shorter is read as before."""
    seq, xyz = write_sequence(tmp_path / "data")
    line = f"{keyword} ".encode() + b"x" * length + eol
    ply = _ascii_ply(tmp_path / "data" / "map.ply", xyz, line, eol)
    size = f"{length + len(eol) - 1} bytes" if length < 4000 else "over 4 KB"
    refused(tmp_path, tmp_path / "data", 1, map_batch(tmp_path, seq, ply),
            f"{ply}: PLY header line 3: its {keyword} text is {size} long; Open3D's PLY reader takes at most 1023")
    short = f"{keyword} ".encode() + b"x" * (1023 - len(eol) + 1) + eol
    _ascii_ply(ply, xyz, short, eol)
    assert invoke(tmp_path, *map_batch(tmp_path, seq, ply)).exit_code == 0


@pytest.mark.parametrize("fmt", ["ascii", "binary_big_endian"])
@pytest.mark.parametrize("order", [("z", "x", "y"), ("x", "z", "y"), ("x", "y", "z", "nz", "ny", "nx")])
def test_a_ply_map_with_its_coordinates_in_another_order_is_read_as_written(tmp_path, fmt, order):
    """`z x y` (or normals `nz ny nx`): "truncated or malformed PLY: its header declares N vertices, RPly: Aborted
    by user", exit 1, for a file that is valid PLY; now its points are read by name, and the batch runs."""
    from depthkit.pointmap import read_point_map

    seq, xyz = write_sequence(tmp_path / "data")
    values = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "nx": 0 * xyz[:, 0], "ny": 0 * xyz[:, 0],
              "nz": 1 + 0 * xyz[:, 0]}
    head = (f"ply\nformat {fmt} 1.0\ncomment an element before the vertices\nelement camera 1\nproperty double f\n"
            f"element vertex {len(xyz)}\n" + "".join(f"property float {p}\n" for p in order)
            + "element face 0\nproperty list uchar int vertex_indices\nend_header\n").encode()
    if fmt == "ascii":
        body = ("40.0\n" + "".join(" ".join(f"{values[p][i]:.6f}" for p in order) + "\n"
                                   for i in range(len(xyz)))).encode()
    else:
        table = np.zeros(len(xyz), [(p, ">f4") for p in order])
        for p in order:
            table[p] = values[p]
        body = np.array([40.0], ">f8").tobytes() + table.tobytes()
    ply = tmp_path / "data" / "map.ply"
    ply.write_bytes(head + body)
    assert np.allclose(read_point_map(ply), xyz, atol=1e-5)
    before = digest(tmp_path / "data")
    assert invoke(tmp_path, *map_batch(tmp_path, seq, ply)).exit_code == 0
    assert digest(tmp_path / "data") == before


# -- frames.csv ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("body, needle", [
    (b'frame,scene\n0000,"kitchen\n0001,bath\n', "line 2: not a CSV row (a quote opened on it is never closed)"),
    (b'frame,scene\n0000,"kitchen"x\n0001,bath\n', "line 2: not a CSV row (',' expected after '\"')"),
    (b"frame,scene\n0000,bath\n0001," + b"k" * 200_000 + b"\n", "line 3: not a CSV row (field larger than field "
                                                               "limit (131072))"),
    (b"frame,scene\n0000,caf\xe9\n0001,bath\n", ":2: frame-to-scene list file is not UTF-8 text (byte 20: "
                                                 "b'\\xe9')"),
    ("frame,scene\n0000,a\n".encode("utf-16"), ":1: frame-to-scene list file is not UTF-8 text (byte 0: "
                                                "b'\\xff')"),
])
def test_a_frames_csv_that_is_no_csv_is_one_line_naming_the_line(tmp_path, body, needle):
    """An unclosed quote read the rest of the file as frame 0000's scene ('kitchen\\n0001,bath') and left 0001
    without one, exit 0 (a quote followed by text was joined to it); a 200 kB scene was "cannot read frames.csv
    (Error)", a Latin-1 or UTF-16 file "(UnicodeDecodeError)"."""
    data = write_gradient_frames(tmp_path / "data", 2)
    (data / "frames.csv").write_bytes(body)
    refused(tmp_path, data, 1, evaluate(tmp_path, data), f"{data / 'frames.csv'}", needle)


def test_frames_csv_column_names_in_any_case_and_quoted_multi_line_cells_are_read(tmp_path):
    """`Frame,Scene` (as a spreadsheet capitalises it) gave every frame no scene, silently; a quoted cell holding a
    comma, or closed on a later line, is CSV and is read as such."""
    from depthkit.datasets import open_dataset

    data = write_gradient_frames(tmp_path / "data", 2)
    (data / "frames.csv").write_bytes(b'\xef\xbb\xbf"Frame";"SCENE"\r\n0000;"kitchen, left"\r\n"0001";"bath\r\n'
                                      b'room"\r\n')
    assert [s.scene for s in open_dataset(data)] == ["kitchen, left", "bath\r\nroom"]
    assert invoke(tmp_path, *evaluate(tmp_path, data)).exit_code == 0


# -- TUM ground truth -----------------------------------------------------------------------------------------------
def test_a_tum_groundtruth_in_nanoseconds_is_read_as_poses_files_are(tmp_path, caplog):
    """groundtruth.txt in nanoseconds: exit 1, "no pose lies within 20 ms of any frame"; `--poses FILE` read the same
    file with one warning. Now the sequence does too; seconds that match no frame are still refused."""
    from depthkit.datasets import open_dataset

    seq, _ = write_sequence(tmp_path / "data")
    gt = seq / "groundtruth.txt"
    gt.write_text("".join(f"{100_000_000_000 + 100_000_000 * i} {0.05 * i} 0 0 0 0 0 1\n" for i in range(3)))
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        result = invoke(tmp_path, *evaluate(tmp_path, seq))
    assert result.exit_code == 0, result.output
    assert f"{gt}: its time stamps are in nanoseconds" in caplog.text
    assert [float(s.pose[0, 3]) for s in open_dataset(seq)] == [0.0, 0.05, 0.1]
    gt.write_text("".join(f"{500 + 0.1 * i} {0.05 * i} 0 0 0 0 0 1\n" for i in range(3)))
    (tmp_path / "again").mkdir()
    refused(tmp_path / "again", seq, 1, evaluate(tmp_path / "again", seq), f"{gt}: no pose lies within 20 ms of any "
                                                                          "frame")
