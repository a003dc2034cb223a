"""Are the files depthkit writes valid for the tools that read them? Extreme but valid inputs, real runs (Open3D,
pymeshlab), each written PLY read back by both and checked: finite vertices, faces in range, no zero-area or
repeated faces, unit normals.

Before (`depthkit fuse`): the fused scene.ply held zero-area faces (1,104 of 53,072 on the 3-frame box sequence;
427 of 147,282 when the frames see nothing in common, --min-views 1), where marching cubes puts several vertices at
one voxel corner, and normals up to 0.2 % off unit length (Open3D interpolates the voxels' gradients without
normalising again). Now the vertices at one position are welded, the degenerate and repeated faces dropped, the
normals made unit.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from tiny_inputs import write_sequence

from depthkit.cli.main import main


def mesh_problems(path: Path) -> list[str]:
    """What is wrong with the triangle mesh PLY at `path`, read by Open3D and by pymeshlab."""
    import open3d as o3d
    import pymeshlab

    mesh = o3d.io.read_triangle_mesh(str(path))
    v, t = np.asarray(mesh.vertices), np.asarray(mesh.triangles, np.int64)
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    problems = []
    if (ms.current_mesh().vertex_number(), ms.current_mesh().face_number()) != (len(v), len(t)):
        problems.append("pymeshlab and Open3D read different counts")
    if not np.isfinite(v).all():
        problems.append("non-finite vertices")
    if len(t) and (t.min() < 0 or t.max() >= len(v)):
        return problems + ["face index out of range"]
    if len(t):
        area = np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1)
        if np.count_nonzero(~(area > 0)):
            problems.append(f"{np.count_nonzero(~(area > 0))} zero-area faces of {len(t)}")
        if len(np.unique(np.sort(t, axis=1), axis=0)) != len(t):
            problems.append("repeated faces")
    if mesh.has_vertex_normals():
        length = np.linalg.norm(np.asarray(mesh.vertex_normals), axis=1)
        if not (np.isfinite(length).all() and np.abs(length - 1).max() < 1e-6):
            problems.append(f"normals off unit length by up to {np.abs(length - 1).max():.2g}")
    return problems


def fuse(tmp_path: Path, *extra: str, apart: bool = False) -> Path:
    seq, _ = write_sequence(tmp_path)
    if apart:  # 100 m between the cameras: no surface is seen twice
        gt = seq / "groundtruth.txt"
        gt.write_text("".join(f"{line.split()[0]} {100.0 * i} 0 0 0 0 0 1\n"
                              for i, line in enumerate(gt.read_text().splitlines())))
    pipe = tmp_path / "p.yaml"
    pipe.write_text("stages:\n  - {stage: predict, plugin: linear}\n")
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["fuse", str(pipe), "--dataset", str(seq), "--out", str(out), "--samples", "100",
                                  *extra])
    assert r.exit_code == 0, r.output
    return out / "scene.ply"


def test_a_fused_scene_has_no_zero_area_faces_and_unit_normals(tmp_path) -> None:
    """Before: 1,104 zero-area faces of 53,072 (and at --min-views 1 normals 0.2 % off unit length)."""
    import open3d as o3d

    scene = fuse(tmp_path, "--min-views", "1")
    assert mesh_problems(scene) == []
    mesh = o3d.io.read_triangle_mesh(str(scene))
    assert len(mesh.triangles) > 10_000 and mesh.has_vertex_normals()


def test_frames_that_see_nothing_in_common_fuse_to_a_valid_mesh(tmp_path) -> None:
    """Before: 427 zero-area faces of 147,282 (--min-views 1; at the default 2 the run is refused as empty)."""
    assert mesh_problems(fuse(tmp_path, "--min-views", "1", apart=True)) == []


def test_depth_png_keeps_every_valid_pixel_of_samples_from_a_millimetre_to_ten_kilometres(tmp_path) -> None:
    """Samples spanning 1e-3 m to 1e4 m, --depth-png-scale 7 (a step of 0.14 m, so 10 km fits). Before: 43 pixels
    valid in depth.npy (1.3 mm and up) were 0 = "no depth" in depth.png. Now they hold 1, the nearest depth the PNG
    can hold; every other pixel is depth.npy rounded to a step. metrics.json is strict JSON and the manifest's
    hashes are those of the files written."""
    import cv2

    from depthkit.io.images import write_png
    from depthkit.io.manifest import file_entry

    h, w = 24, 32
    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:h, 0:w]
    write_png(tmp_path / "rgb.png", np.stack([u * 8, v * 10, np.full_like(u, 90)], -1).astype(np.uint8))
    pick = rng.choice(h * w, 60, replace=False)
    depths = np.exp(rng.uniform(np.log(1e-3), np.log(1e4), 60))
    (tmp_path / "sparse.csv").write_text("u,v,depth\n" + "".join(
        f"{i % w},{i // w},{d!r}\n" for i, d in zip(pick.tolist(), depths.tolist(), strict=True)))
    (tmp_path / "intrinsics.json").write_text(json.dumps({"fx": 30.0, "fy": 30.0, "cx": 15.5, "cy": 11.5,
                                                          "width": w, "height": h}))
    (tmp_path / "p.yaml").write_text("inputs: {rgb: rgb.png, sparse: sparse.csv, intrinsics: intrinsics.json}\n"
                                     "stages:\n  - {stage: predict, plugin: linear}\n")
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["run", str(tmp_path / "p.yaml"), "--out", str(out), "--max-depth", "20000",
                                  "--depth-png-scale", "7"])
    assert r.exit_code == 0, r.output
    depth = np.load(out / "depth.npy").astype(np.float64)
    png = cv2.imread(str(out / "depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float64)
    metrics = json.loads((out / "metrics.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    assert metrics["depth_png_scale"] == 7.0 and np.isfinite(depth).all()
    assert np.array_equal(png > 0, depth > 0) and (depth < 0.5 / 7).any()
    assert np.abs(png - np.maximum(np.round(depth * 7), 1)).max() == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert all(file_entry(out / name) == entry for name, entry in manifest["files"].items())
