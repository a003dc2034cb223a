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


# -- ASCII PLY point maps -------------------------------------------------------------------------------------
XYZ = "property float x\nproperty float y\nproperty float z\n"


def test_an_ascii_ply_line_with_more_values_than_properties_is_refused(tmp_path):
    """'0 0 2 9 9' under three properties: Open3D reads the values as one stream, so the map came back as
    (0 0 2), (9 9 0.5), (0.1 2.5 -0.3): other points, silently."""
    from depthkit.pointmap import read_point_map

    bad = tmp_path / "m.ply"
    bad.write_text(f"ply\nformat ascii 1.0\nelement vertex 3\n{XYZ}end_header\n0 0 2 9 9\n0.5 0.1 2.5\n"
                   "-0.3 0.2 1.5\n")
    with pytest.raises(DataError, match=r"m\.ply: malformed ASCII PLY: line 8 \(vertex 0\) holds 5 value\(s\), but "
                                        r"the header declares 3 vertex properties \(x y z\)"):
        read_point_map(bad)
    good = tmp_path / "g.ply"  # CRLF, a blank line, faces after the vertices
    good.write_bytes((f"ply\nformat ascii 1.0\nelement vertex 3\n{XYZ}element face 1\n"
                      "property list uchar int vertex_indices\nend_header\n0 0 2\n\n0.5 0.1 2.5\n-0.3 0.2 1.5\n"
                      "3 0 1 2\n").replace("\n", "\r\n").encode())
    assert np.allclose(read_point_map(good), [[0, 0, 2], [0.5, 0.1, 2.5], [-0.3, 0.2, 1.5]])


def test_open3ds_own_ascii_ply_files_pass_the_row_check(tmp_path):
    import open3d as o3d

    from depthkit.io.geomfiles import check_header

    mesh = o3d.geometry.TriangleMesh.create_box()
    mesh.compute_vertex_normals()
    mesh.paint_uniform_color([1.0, 0.0, 0.0])
    assert o3d.io.write_triangle_mesh(str(tmp_path / "box.ply"), mesh, write_ascii=True)
    cloud = o3d.geometry.PointCloud(mesh.vertices)
    cloud.normals, cloud.colors = mesh.vertex_normals, mesh.vertex_colors
    assert o3d.io.write_point_cloud(str(tmp_path / "cloud.ply"), cloud, write_ascii=True)
    check_header(tmp_path / "box.ply")
    check_header(tmp_path / "cloud.ply")


# -- trajectories -----------------------------------------------------------------------------------------------
def test_a_trajectory_number_with_an_underscore_is_refused(tmp_path):
    """'1_00.5' was read as 100.5 (Python's float() takes digit separators), the CSV reader already refused it."""
    from depthkit.poses import read_trajectory

    (tmp_path / "t.txt").write_text("100.0 0 0 0 0 0 0 1\n1_00.5 0 0 0 0 0 0 1\n")
    with pytest.raises(DataError, match=r"t\.txt:2: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got "
                                        r"'1_00.5 0 0 0 0 0 0 1'"):
        read_trajectory(tmp_path / "t.txt")
    (tmp_path / "ok.txt").write_bytes(b"# t x\r\n100.0\t0,0 0 0 0 0 1\r\n")  # CRLF, tabs and commas: TUM's tools
    assert read_trajectory(tmp_path / "ok.txt").timestamps.tolist() == [100.0]


def test_a_mirrored_pose_is_called_a_reflection(tmp_path):
    """diag(-1, 1, 1) was 'the rotation is not orthonormal (max |RᵀR − I| = 0, det = -1)': orthonormal it is."""
    from depthkit.poses import read_trajectory

    (tmp_path / "t.log").write_text("0 0 1\n-1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(DataError, match=r"t\.log:2: not a rigid transform: the rotation block is orthonormal but a "
                                        r"reflection \(det = -1\)"):
        read_trajectory(tmp_path / "t.log")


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


# -- named pipes inside output folders ----------------------------------------------------------------------------
def _run_folder(folder: Path) -> Path:
    from depthkit.io.images import write_png
    from depthkit.io.manifest import write_manifest

    folder.mkdir(parents=True)
    np.save(folder / "depth.npy", np.full((6, 8), 2.0, np.float32))
    write_png(folder / "rgb.png", np.full((6, 8, 3), 90, np.uint8))
    (folder / "intrinsics.json").write_text('{"fx": 8.0, "fy": 8.0, "cx": 3.5, "cy": 2.5, "width": 8, "height": 6}')
    write_manifest(folder, "run")
    return folder


@pytest.mark.parametrize("rel", ["objects/object_1.ply", "points/object_1.ply"])
def test_view_refuses_a_fifo_mesh_instead_of_waiting_for_it(tmp_path, rel):
    """objects/object_1.ply a named pipe: `depthkit view` waited for a writer for ever (the header check opened
    it); now one line, nothing drawn."""
    out = _run_folder(tmp_path / "out")
    (out / rel).parent.mkdir()
    os.mkfifo(out / rel)
    result = CliRunner().invoke(main, ["view", "--no-window", str(out)])
    one_line(result, 1, f"{out / rel}: is a named pipe (FIFO), not a regular file")
    assert not (out / "preview.png").exists()


def test_a_fifo_manifest_is_no_manifest_and_is_not_waited_on(tmp_path):
    """OUT/manifest.json a named pipe: every command that looks at --out (here `run`) read it and waited for ever;
    now the folder is not one depthkit wrote, as for any foreign file, and the pipe is left as it was."""
    from depthkit.io.manifest import read_manifest

    out = tmp_path / "out"
    out.mkdir()
    os.mkfifo(out / "manifest.json")
    assert read_manifest(out) is None
    result = CliRunner().invoke(main, _run_args(tmp_path, out))
    one_line(result, 2, f"--out {out}: folder holds files depthkit did not write (manifest.json)")
    assert [p.name for p in out.iterdir()] == ["manifest.json"] and (out / "manifest.json").is_fifo()


def test_a_binary_ply_longer_than_its_header_says_is_refused(tmp_path):
    """Doubles under a header of floats: Open3D read the first 36 bytes as three float points, other points than
    the file holds, and ignored the rest, silently. A line end after the data is still accepted."""
    from depthkit.pointmap import read_point_map

    xyz = np.array([[0, 0, 2], [0.5, 0.1, 2.5], [-0.3, 0.2, 1.5]])
    head = f"ply\nformat binary_little_endian 1.0\nelement vertex 3\n{XYZ}end_header\n".encode()
    (tmp_path / "d.ply").write_bytes(head + xyz.astype("<f8").tobytes())
    with pytest.raises(DataError, match=r"d\.ply: malformed PLY: its header declares 3 vertices of exactly 36 bytes "
                                        r"of binary_little_endian data, but 72 bytes follow the header"):
        read_point_map(tmp_path / "d.ply")
    (tmp_path / "ok.ply").write_bytes(head + xyz.astype("<f4").tobytes() + b"\r\n")
    assert np.allclose(read_point_map(tmp_path / "ok.ply"), xyz)


PCD = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA ascii\n"


@pytest.mark.parametrize("rows, needle", [
    ("0 0\n0.5 0.1 2.5\n-0.3 0.2 1.5\n", "line 10 holds '0 0', expected 3 numbers (x y z)"),
    ("0 0 2\nfoo 1 1\n-0.3 0.2 1.5\n", "line 11 holds 'foo 1 1', expected 3 numbers (x y z)"),
    ("0 0 2\n0.5 0.1 2.5\n-0.3 0.2 1.5\n1 1 1\n", "its header declares 3 points, but 4 data line(s) follow"),
])
def test_an_ascii_pcd_row_that_is_not_its_fields_is_refused(tmp_path, rows, needle):
    """A short row was skipped and the last point came back as uninitialised memory ((2e-312, 7e-310, 1.5)); a word
    was read as 0. Silently, both."""
    from depthkit.pointmap import read_point_map

    (tmp_path / "m.pcd").write_text(PCD + rows)
    with pytest.raises(DataError, match=None) as err:
        read_point_map(tmp_path / "m.pcd")
    assert str(err.value) == f"{tmp_path / 'm.pcd'}: malformed PCD: {needle}"
    (tmp_path / "ok.pcd").write_text(PCD + "nan nan nan\r\n0.5 0.1 2.5\n\n-0.3 0.2 1.5\n")  # NaN: dropped, warned
    assert np.allclose(read_point_map(tmp_path / "ok.pcd"), [[0.5, 0.1, 2.5], [-0.3, 0.2, 1.5]])


def test_open3ds_own_ascii_pcd_passes_the_row_check(tmp_path):
    import open3d as o3d

    from depthkit.io.geomfiles import check_header

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).uniform(0, 1, (50, 3))))
    cloud.colors = cloud.points
    cloud.estimate_normals()
    assert o3d.io.write_point_cloud(str(tmp_path / "c.pcd"), cloud, write_ascii=True)
    check_header(tmp_path / "c.pcd")


# -- label-name files ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind, needle", [
    ("fifo", "names.json: label-name file is a named pipe (FIFO) that nothing writes to"),
    ("digits", "names.json is not a readable JSON file (holds an integer too long to read (more than 4300 digits))"),
    ("deep", "names.json is not a readable JSON file (nested too deeply)"),
    ("twice", "names.json is not a readable JSON file (duplicate key '1' (each key may appear once))"),
])
def test_a_hostile_label_name_file_is_one_line(tmp_path, kind, needle):
    """segment.labels names_file: a FIFO was waited on for ever; a 5000-digit id or JSON nested 100000 deep was an
    internal error (ValueError, RecursionError); a class listed twice kept the last name silently."""
    from depthkit.segmentation import parse_label_names

    path = tmp_path / "names.json"
    if kind == "fifo":
        os.mkfifo(path)
    else:
        path.write_text({"digits": '{"1": ' + "9" * 5000 + "}", "deep": "[" * 100_000 + "]" * 100_000,
                         "twice": '{"1": "bed", "1": "chair"}'}[kind])
    with pytest.raises(DataError, match=None) as err:
        parse_label_names(None, str(path), "segment.labels")
    assert str(err.value).startswith("segment.labels: ") and needle in str(err.value), str(err.value)
    path.unlink()
    path.write_text('\ufeff{"1": "bed", "2": "chair"}')  # a BOM (Windows editors) was 'not a readable JSON file'
    assert parse_label_names(None, str(path), "segment.labels") == {1: "bed", 2: "chair"}


def test_a_dataset_json_nested_too_deeply_is_one_line(tmp_path):
    """A frame folder's intrinsics.json (or labels.json) nested 100000 deep was an internal error (RecursionError)."""
    data = write_gradient_frames(tmp_path / "data", 1)
    (data / "intrinsics.json").write_text("[" * 100_000 + "]" * 100_000)
    refused(tmp_path, data, f"{data / 'intrinsics.json'}: JSON nested too deeply")


def test_a_hostile_sfm_state_file_is_no_state(tmp_path):
    """sfm's own depthkit-sfm.json, replaced by a 5000-digit number or JSON nested 100000 deep: ValueError /
    RecursionError out of `read_state` (an internal error); now it is a folder sfm did not write."""
    from depthkit.sfm import STATE_FILE, read_state

    for text in ('{"phase": ' + "9" * 5000 + "}", "[" * 100_000 + "]" * 100_000):
        (tmp_path / STATE_FILE).write_text(text)
        assert read_state(tmp_path) is None
    (tmp_path / STATE_FILE).write_text('{"phase": "done"}')
    assert read_state(tmp_path) == {"phase": "done"}


def test_an_npz_given_as_depth_or_labels_is_named_an_archive(tmp_path):
    """x.npz as --sparse / --gt / --labels went to the image decoder: 'not a readable sparse depth image (expected
    a 16-bit PNG or .npy)', whatever it held (one array, several, none)."""
    for arrays in ({"a": np.ones((H, W), np.float32)}, {"a": np.ones(2), "b": np.ones(2)}, {}):
        np.savez(tmp_path / "d.npz", **arrays)
        with pytest.raises(DataError, match=r"d\.npz: is a \.npz archive \(np\.savez\), not a \.npy array; save the "
                                            "depth with np.save"):
            read_depth(tmp_path / "d.npz")
        with pytest.raises(DataError, match=r"d\.npz: is a \.npz archive"):
            read_labels(tmp_path / "d.npz")


def _run_args(tmp_path: Path, out: Path) -> list[str]:
    from depthkit.io.images import write_png

    write_png(tmp_path / "rgb.png", np.full((H, W, 3), 90, np.uint8))
    (tmp_path / "s.csv").write_text("u,v,depth\n3,3,2\n20,20,2.5\n40,30,3\n")
    (tmp_path / "k.json").write_text('{"fx": 40, "fy": 40, "cx": 23.5, "cy": 17.5, "width": 48, "height": 36}')
    (tmp_path / "p.yaml").write_text("- {stage: predict, plugin: linear}\n")
    return ["-q", "run", str(tmp_path / "p.yaml"), "--rgb", str(tmp_path / "rgb.png"), "--sparse",
            str(tmp_path / "s.csv"), "--intrinsics", str(tmp_path / "k.json"), "--out", str(out)]


def test_a_fifo_named_like_a_lock_or_claim_file_beside_out_is_not_waited_on(tmp_path):
    """A named pipe `.depthkit-lock` in a folder above --out: every command writing below it opened it to read a
    pid and waited for ever. One named `.out.depthkit-claim` beside --out: 'depthkit: error: Invalid argument'."""
    os.mkfifo(tmp_path / ".depthkit-lock")
    out = tmp_path / "out"
    result = CliRunner().invoke(main, _run_args(tmp_path, out))
    assert result.exit_code == 0, result.output
    assert (out / "depth.npy").is_file() and (tmp_path / ".depthkit-lock").is_fifo()
    os.mkfifo(tmp_path / ".again.depthkit-claim")
    result = CliRunner().invoke(main, _run_args(tmp_path, tmp_path / "again"))
    one_line(result, 1, f"--out {tmp_path / 'again'}: cannot claim it: {tmp_path / '.again.depthkit-claim'} is a "
                        "named pipe (FIFO), not the claim file depthkit writes there; remove it")
    assert not (tmp_path / "again").exists()


def test_a_colmap_image_that_is_a_fifo_is_named_so(tmp_path):
    """images/f1.png a named pipe: the frame failed with 'listed in the COLMAP model ... but not found on disk'."""
    from colmap_frame import write_two_image_model

    from depthkit.datasets import open_dataset

    write_two_image_model(tmp_path / "m")
    special(tmp_path / "m" / "images" / "f1.png", "fifo")
    ds = open_dataset(tmp_path / "m")
    assert ds[0].rgb.shape == (H, W, 3)
    with pytest.raises(DataError, match=r"f1\.png: listed in the COLMAP model .* but is a named pipe \(FIFO\), not a "
                                        "regular file"):
        ds[1]


@pytest.mark.parametrize("shape, hint", [((H, W, 1), True), ((1, H, W), True), ((H, W, 3), False), ((), False)])
def test_an_npy_of_another_rank_says_its_shape(tmp_path, shape, hint):
    """H×W×1 (a network's output saved as it is) is refused as before, now with the squeeze that makes it H×W."""
    arr = np.full(shape, 2.0, np.float32)
    with pytest.raises(DataError, match=None) as err:
        read_depth(_npy(tmp_path / "d.npy", arr))
    assert str(err.value).startswith(f"{tmp_path / 'd.npy'}: depth .npy must be H×W, got shape {arr.shape}")
    assert ("np.save(path, array.squeeze())" in str(err.value)) == hint


def test_a_large_npy_of_another_size_is_refused_by_its_header_before_it_is_read(tmp_path):
    """A 2 GB float32 .npy (sparse on disk here) given as a 48x36 frame's samples was read whole, and copied, before
    'size 25000x20000 does not match': now its header's shape is checked first, in milliseconds."""
    import time

    path = tmp_path / "big.npy"
    with open(path, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f4", "fortran_order": False, "shape": (20_000, 25_000)})
        fh.truncate(fh.tell() + 20_000 * 25_000 * 4)
    t0 = time.perf_counter()

    def same_size(shape: tuple[int, int]) -> None:
        if shape != (H, W):
            raise DataError(f"{path}: sparse depth size {shape[1]}x{shape[0]} does not match the RGB image {W}x{H}")

    with pytest.raises(DataError, match=r"big\.npy: sparse depth size 25000x20000 does not match the RGB image 48x36"):
        read_depth(path, check_size=same_size)
    assert time.perf_counter() - t0 < 2


def test_a_tum_list_timestamp_or_a_kitti_calibration_number_with_an_underscore_is_refused(tmp_path):
    """rgb.txt's '1_00.000000' was read as timestamp 100 (Python's float() takes digit separators) and a KITTI
    calibration's '7_21.5' as 721.5; now the reader's own line names the file (and the line)."""
    from depthkit.datasets.kitti import read_calib_txt

    seq, _ = write_sequence(tmp_path / "a")
    rgb = seq / "rgb.txt"
    rgb.write_text(rgb.read_text().replace("100.000000 rgb", "1_00.000000 rgb", 1))
    refused(tmp_path, seq, f"{rgb}:1: expected 'timestamp filename', got '1_00.000000 rgb/100.000000.png'")
    (tmp_path / "calib.txt").write_text("7_21.5 0 609.6 0 721.5 172.9 0 0 1\n")
    with pytest.raises(DataError,
                       match=r"calib\.txt: calibration must be 9 \(K\) or 12 \(P_rect\) finite decimal "
                             r"numbers, got '7_21\.5'"):
        read_calib_txt(tmp_path / "calib.txt", 1242, 375)
    (tmp_path / "calib.txt").write_text("7.215377e+02 0 609.6 0 721.5 172.9 0 0 1\n")
    assert read_calib_txt(tmp_path / "calib.txt", 1242, 375).fx == pytest.approx(721.5377)
