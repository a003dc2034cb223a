"""Small hostile files whose headers declare huge counts: each is refused in one line naming the file, before any
reader allocates what the header promises (a 100-byte PLY declaring 1e9 vertices made `depthkit view` allocate
22 GB and the OOM killer end it)."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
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


def one_line(result, code: int, *needles: str) -> str:
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert result.exit_code == code and len(lines) == 1, (result.exit_code, result.output)
    assert lines[0].startswith("depthkit: error: ") and "internal error" not in lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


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
