"""Small hostile files whose headers declare huge counts: each is refused in one line naming the file, before any
reader allocates what the header promises (a 100-byte PLY declaring 1e9 vertices made `depthkit view` allocate
22 GB and the OOM killer end it)."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from cli_result import one_line
from click.testing import CliRunner

from depthkit.cli.main import main
from depthkit.errors import DataError
from depthkit.io.geomfiles import check_header
from depthkit.io.images import write_png
from depthkit.io.manifest import write_manifest

TERA = 10**12
XYZ = "property float x\nproperty float y\nproperty float z\n"
FACE = "property list uchar int vertex_indices\n"
HUGE_VERTICES = f"ply\nformat binary_little_endian 1.0\nelement vertex {TERA}\n{XYZ}end_header\n".encode() + b"\0" * 12
HUGE_FACES = (f"ply\nformat ascii 1.0\nelement vertex 3\n{XYZ}element face {TERA}\n{FACE}end_header\n"
              "0 0 1\n1 0 1\n0 1 1\n3 0 1 2\n").encode()




def out_folder(folder: Path) -> Path:
    """A depth-map output folder as `depthkit run` writes it (the geometry files are added by each test)."""
    folder.mkdir(parents=True)
    np.save(folder / "depth.npy", np.full((6, 8), 2.0, np.float32))
    write_png(folder / "rgb.png", np.full((6, 8, 3), 90, np.uint8))
    (folder / "intrinsics.json").write_text(json.dumps({"fx": 8.0, "fy": 8.0, "cx": 3.5, "cy": 2.5, "width": 8,
                                                        "height": 6}))
    return folder


@pytest.mark.parametrize("rel, data, needle", [
    ("objects/object_1.ply", HUGE_VERTICES, f"declares {TERA} vertices, at least {12 * TERA} bytes"),
    ("objects/object_1.ply", HUGE_FACES, f"declares {TERA} 'face' elements"),
    ("scene.ply", HUGE_FACES, f"declares {TERA} 'face' elements"),
    ("points/object_1.ply", HUGE_VERTICES, f"declares {TERA} vertices"),
])
def test_view_refuses_a_mesh_or_cloud_whose_header_promises_terabytes(tmp_path, rel, data, needle) -> None:
    """Was: 1e9 vertices -> 22 GB resident and the OOM killer (83 s); 1e12 -> 'Open3D read no triangles'."""
    out = out_folder(tmp_path / "out")
    (out / rel).parent.mkdir(exist_ok=True)
    (out / rel).write_bytes(data)
    assert len(data) < 200
    write_manifest(out, "run")
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    t0 = time.perf_counter()
    result = CliRunner().invoke(main, ["view", "--no-window", str(out)])
    assert time.perf_counter() - t0 < 5
    one_line(result, 1, f"{out / rel}: truncated or malformed PLY: its header", needle)
    assert not (out / "preview.png").exists()
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize("name, data, needle", [
    ("m.ply", HUGE_VERTICES, f"declares {TERA} vertices"),
    ("m.ply", HUGE_FACES, f"declares {TERA} 'face' elements"),
    ("c.pcd", f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {TERA}\nHEIGHT 1\n"
              f"POINTS {TERA}\nDATA binary\n".encode() + b"\0" * 12, f"declares {TERA} points"),
    ("c.pts", f"{TERA}\n0 0 2\n".encode(), f"declares {TERA} points"),
    ("m.off", f"OFF\n{TERA} 1 0\n0 0 1\n".encode(), f"declares {TERA} vertices and 1 faces"),
    ("m.off", f"OFF\n# a comment\n3 {TERA} 0\n0 0 1\n1 0 1\n0 1 1\n".encode(), f"3 vertices and {TERA} faces"),
    ("m.off", b"OFF\nthree 1 0\n", "malformed OFF header: expected the vertex and face counts"),
    ("m.stl", b"\0" * 80 + (TERA % 2**32).to_bytes(4, "little") + b"\0" * 16, "truncated or malformed STL: its header"),
    ("m.stl", b"\0" * 20, "truncated STL: 20 bytes"),
])
def test_the_shared_header_check_refuses_every_format_before_allocating(tmp_path, name, data, needle) -> None:
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(DataError) as err:
        check_header(path)
    assert str(err.value).startswith(f"{path}: ") and needle in str(err.value), str(err.value)


def test_the_shared_header_check_passes_files_that_hold_what_they_declare(tmp_path) -> None:
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_box()
    for suffix in (".ply", ".off", ".stl", ".obj"):
        path = tmp_path / f"box{suffix}"
        if suffix == ".stl":
            mesh.compute_triangle_normals()
        assert o3d.io.write_triangle_mesh(str(path), mesh)
        check_header(path)
    ascii_stl = tmp_path / "a.stl"
    ascii_stl.write_text("solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
                         "endloop\nendfacet\nendsolid x\n")
    check_header(ascii_stl)


# -- text point maps (.xyz, .xyzn, .xyzrgb, .pts): parsed by depthkit, a malformed row is refused ------------------
@pytest.mark.parametrize("name, text, needle", [
    ("m.xyz", "0 0 2\n1 1\n1 1 2\n", "line 2: expected 3 numbers (x y z), got '1 1'"),  # was skipped: 2 points
    ("m.xyz", "0 0 2\nabc\n", "line 2: expected 3 numbers (x y z), got 'abc'"),
    ("m.xyz", "1,2,3\n", "line 1: expected 3 numbers (x y z), got '1,2,3'"),  # was 'holds no points'
    ("m.xyzn", "0 0 2 0 0 1\n1 1 2\n", "line 2: expected 6 numbers (x y z nx ny nz), got '1 1 2'"),
    ("m.xyzrgb", "0 0 2 0 0 x\n", "line 1: expected 6 numbers (x y z r g b), got '0 0 2 0 0 x'"),
    ("m.pts", "2\n0 0 2\nfoo\n1 1 2\n", "line 3: expected 3 numbers"),  # was a NaN point, dropped as 'NaN'
    ("m.pts", "2\n0 0 2\n3\n1 1 2\n", "line 3: a point count (3) where the scan before it still lacks 1"),
    ("m.pts", "1\n0 0 2\n1 1 2\n", "malformed .pts point cloud: its first line declares 1 points, more row(s)"),
    ("m.pts", f"{TERA}\n0 0 2\n", f"truncated .pts point cloud: its first line declares {TERA} points, 1 row(s)"),
])
def test_a_malformed_row_of_a_text_point_map_names_the_file_and_line(tmp_path, name, text, needle) -> None:
    from depthkit.pointmap import read_point_map

    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(DataError) as err:
        read_point_map(path)
    assert str(err.value) == f"{path}: {needle}" or str(err.value).startswith(f"{path}: {needle}"), str(err.value)


def test_text_point_maps_read_what_open3d_reads_from_well_formed_files(tmp_path, caplog) -> None:
    import logging

    import open3d as o3d

    from depthkit.pointmap import read_point_map

    rng = np.random.default_rng(0)
    xyz = rng.uniform(-3, 3, (500, 3))
    for suffix, extra in ((".xyz", 0), (".xyzn", 3), (".xyzrgb", 3)):
        path = tmp_path / f"m{suffix}"
        np.savetxt(path, np.c_[xyz, rng.uniform(0, 1, (500, extra))], fmt="%.9g")
        got = read_point_map(path)
        assert np.array_equal(got, np.asarray(o3d.io.read_point_cloud(str(path)).points))
        assert np.allclose(got, xyz, atol=1e-8)
    (tmp_path / "c.xyz").write_text("//X Y Z\n# comment\n\n0 0 2 9\n1 1 2\nnan 0 1\n")
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        assert read_point_map(tmp_path / "c.xyz").tolist() == [[0, 0, 2], [1, 1, 2]]
    assert "1 of 3 point(s) with NaN or infinite coordinates dropped" in caplog.text
    (tmp_path / "two.pts").write_text("2\n0 0 2 5\n1 1 2 5\n1\n5 5 5 5\n")  # two scans, each with its count
    assert read_point_map(tmp_path / "two.pts").tolist() == [[0, 0, 2], [1, 1, 2], [5, 5, 5]]


# -- datasets: --max-pixels reads the first frame's RGB header before decoding it -------------------------------
def _kitti(root: Path, w: int, h: int, rgb: bytes | None = None) -> Path:
    """A KITTI depth-completion folder of one w x h frame whose intrinsics.json states no size (the image's header
    gives it); `rgb` replaces the image's bytes."""
    import cv2

    name = "2011_09_26_drive_0002_sync_{}_0000000005_image_02.png"
    images = {"image": np.full((h, w, 3), 80, np.uint8), "groundtruth_depth": np.full((h, w), 2560, np.uint16)}
    for d, img in images.items():
        (root / d).mkdir(parents=True)
        (root / d / name.format(d)).write_bytes(cv2.imencode(".png", img)[1].tobytes())
    if rgb is not None:
        (root / "image" / name.format("image")).write_bytes(rgb)
    (root / "intrinsics.json").write_text(json.dumps({"fx": 700.0, "fy": 700.0, "cx": w / 2, "cy": h - 100.0}))
    return root / "image" / name.format("image")


def _png_claiming(w: int, h: int) -> bytes:
    """A 4x4 RGB PNG whose IHDR (CRC fixed) states w x h: only a header check can report that size."""
    import struct
    import zlib

    import cv2

    data = bytearray(cv2.imencode(".png", np.zeros((4, 4, 3), np.uint8))[1].tobytes())
    struct.pack_into(">II", data, 16, w, h)
    struct.pack_into(">I", data, 29, zlib.crc32(bytes(data[12:29])))
    return bytes(data)


def test_max_pixels_refuses_a_dataset_frame_by_its_rgb_header_before_decoding(tmp_path) -> None:
    """Was: the first frame decoded first (a real 20000x15000 PNG of 2 MB: 23 s and 3.9 GB before the same
    refusal; this 100-byte one: 'not a readable RGB image', the size never said)."""
    from depthkit.datasets import open_dataset
    from depthkit.datasets.base import check_frame_size

    rgb = _kitti(tmp_path / "ds", 40, 30, _png_claiming(30_000, 30_000))
    t0 = time.perf_counter()
    with pytest.raises(DataError) as err:
        check_frame_size(open_dataset(tmp_path / "ds"), 4_000_000)
    assert time.perf_counter() - t0 < 1
    assert str(err.value).startswith(f"{rgb}: the frames are 30000x30000 = 900 megapixels, above --max-pixels "
                                     "4000000 (a mesh pipeline needs about"), str(err.value)
    assert str(err.value).endswith("pass --max-pixels 900000000 to run them as they are")
    (tmp_path / "lin.yaml").write_text("stages:\n  - {stage: predict, plugin: linear}\n")
    result = CliRunner().invoke(main, ["-q", "evaluate", str(tmp_path / "lin.yaml"), "--dataset", str(tmp_path / "ds"),
                                       "--out", str(tmp_path / "out")])
    one_line(result, 1, f"{rgb}: the frames are 30000x30000 = 900 megapixels, above --max-pixels")
    assert not (tmp_path / "out").exists()


def test_max_pixels_compares_the_kitti_crop_not_the_image_header(tmp_path) -> None:
    """A 2000x1000 frame is above --max-pixels 1000000, its 1216x352 KITTI crop is not."""
    from depthkit.datasets import open_dataset
    from depthkit.datasets.base import check_frame_size

    rgb = _kitti(tmp_path / "ds", 2000, 1000)
    with pytest.raises(DataError, match=r"the frames are 2000x1000 = 2 megapixels, above --max-pixels 1000000"):
        check_frame_size(open_dataset(tmp_path / "ds"), 1_000_000)
    ds = open_dataset(tmp_path / "ds", protocol="kitti")
    check_frame_size(ds, 1_000_000)
    with pytest.raises(DataError, match=rf"^{rgb}: the frames are 1216x352 = 0.428 megapixels, above --max-pixels "
                                        "428031 "):
        check_frame_size(open_dataset(tmp_path / "ds", protocol="kitti"), 428_031)


def test_an_h5_frame_declaring_a_huge_image_is_refused_before_reading(tmp_path) -> None:
    """A 2 KB .h5 whose chunked rgb/depth datasets declare 3x30000x30000 (never written: fill values) was read
    whole first: 27 s and 9.9 GB before 'image is 30000x30000, expected NYU 640x480'."""
    import h5py

    from depthkit.datasets import open_dataset

    path = tmp_path / "huge.h5"
    with h5py.File(path, "w") as f:
        f.create_dataset("rgb", shape=(3, 30_000, 30_000), dtype="u1", chunks=(1, 256, 256))
        f.create_dataset("depth", shape=(30_000, 30_000), dtype="f4", chunks=(256, 256))
    assert path.stat().st_size < 10_000
    t0 = time.perf_counter()
    with pytest.raises(DataError, match=rf"^{path}: image is 30000x30000 \(rgb 3x30000x30000\), expected NYU 640x480$"):
        open_dataset(path)[0]
    with h5py.File(path, "w") as f:
        f.create_dataset("rgb", shape=(3, 480, 640), dtype="u1")
        f.create_dataset("depth", shape=(30_000, 30_000), dtype="f4", chunks=(256, 256))
    with pytest.raises(DataError, match=r"huge\.h5: depth must be 640x480 matching rgb, got shape \(30000, 30000\)$"):
        open_dataset(path)[0]
    assert time.perf_counter() - t0 < 2
