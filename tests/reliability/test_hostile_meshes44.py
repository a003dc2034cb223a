"""Hostile label maps and hostile geometry on the mesh path and its PLY exports (round 44), real Open3D: each case
was a defect before (the docstring of each test says how).

- `--point-clouds` (`save(point_clouds=True)`) of a frame whose label map holds an object that gets no mesh (one
  pixel, a one-pixel-wide line): its points went to `points/object_0.ply`, an object 0 the labels do not have,
  and the object got no point cloud, exit 0; the pixels of a checkerboard went to whichever mesh their ray hit
  (0 for a miss). The clouds follow the segment's labels now: one cloud per label, each with its own pixels;
- a triangulate or deform plugin (a third party's) whose mesh lies wholly behind the camera (an OpenGL-style
  geometry, z < 0): taken, every ray missed it, the depth was the fallback and the PLYs held the mesh behind the
  camera, exit 0 without a word. Refused in one line naming the plugin, the field and the object;
- such a plugin's vertex colours outside 0..1 (0..255 values not divided by 255, NaN): taken, and Open3D wrote
  the PLY with one "[Open3D WARNING] Write Ply clamped color value" line per file on stderr. Refused in one line
  naming the plugin, the field and the object;
- such a plugin's mesh holding one degenerate triangle (a repeated corner, zero area): Open3D's ARAP threw "Failed
  to build solver (factorize)" and the whole object was kept as predicted, 9 % off its samples, with a warning
  line. Degenerate triangles are left out of the solve (the mesh keeps them): the object meets its samples;
- every PLY depthkit wrote (objects/, objects_original/, points/, scene.ply, and fuse's) said nothing of its units
  or frame ("comment Created by Open3D" only): opened elsewhere, metres read as any unit, and a fused scene in
  model units (a sparse model without --scale) could not be told from one in metres. The header says it now
  ("comment depthkit: units metres; camera frame of the image (x right, y down, z forward, ...)"; fuse: "units
  metres" or "model units", "world frame of trajectory.txt"); a frame of a sparse model read without --scale
  says "units model units";
- `--labels mask.npy` (or `segment.labels` `path:`) holding a boolean mask: refused, "label .npy must hold integer
  ids, got dtype bool", where `complete(labels=bool_array)` and a plugin's boolean labels are taken. Read as the
  mask it is (True = object 1): the same objects as the 0/1 integer mask;
- `project` + `triangulate` (any plugin, any settings) before `deform.gmd`: GMD builds and deforms a whole-frame
  mesh of its own, so the triangulation was not deformed and its settings (`step`, `max_edge`) changed nothing it
  does, its meshes written as objects_original only, exit 0 without a word. One warning line per frame says so
  (the depth is as before).
"""
from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

import depthkit
from depthkit.camera import Intrinsics
from depthkit.errors import DataError
from depthkit.io.meshes import CAMERA_FRAME
from depthkit.plugin import Plugin
from depthkit.registry import REGISTRIES

H, W = 18, 24
K = Intrinsics(20.0, 20.0, W / 2 - 0.5, H / 2 - 0.5, W, H)
_V, _U = np.mgrid[0:H, 0:W]
GT = (2.0 + 0.01 * _U + 0.005 * _V).astype(np.float32)
RGB = np.dstack([_U * 9, _V * 12, np.full_like(_U, 90)]).astype(np.uint8)
SP = np.zeros((H, W), np.float32)
SP[1::4, 2::4] = GT[1::4, 2::4]
MESH = [{"stage": "segment", "plugin": "labels"}, {"stage": "predict", "plugin": "linear"},
        {"stage": "project", "plugin": "pinhole"}, {"stage": "triangulate", "plugin": "grid"},
        {"stage": "deform", "plugin": "smd"}, {"stage": "rasterize", "plugin": "raycast"}]


def _clouds(folder) -> dict[str, int]:
    return {p.name: len(o3d.io.read_point_cloud(str(p)).points) for p in sorted((folder / "points").glob("*.ply"))}


# -- (1) point clouds of objects that get no mesh ----------------------------------------------------------------
@pytest.mark.parametrize("kind", ["line_and_pixel", "checkerboard"])
def test_every_labelled_object_gets_its_own_point_cloud(tmp_path, kind) -> None:
    """Before: the line (id 4) and the one-pixel object (id 3) were in points/object_0.ply (36 + 1 points) and had
    no cloud; a checkerboard's two objects came out as object_0 (91 points) and object_1 (1637)."""
    if kind == "checkerboard":
        labels = (_U + _V) % 2 + 1
    else:
        labels = np.where(_U < W // 2, 1, 2)
        labels[:, 15] = 4  # a one-pixel-wide line, at a column the step-2 lattice skips
        labels[5, 5] = 3  # a one-pixel object
    r = depthkit.complete(RGB, SP, K, MESH, labels=labels)
    r.save(tmp_path / "out", point_clouds=True)
    ids, counts = np.unique(labels, return_counts=True)
    assert _clouds(tmp_path / "out") == {f"object_{i}.ply": int(n) for i, n in zip(ids, counts, strict=True)}
    if kind == "line_and_pixel":
        for ply in sorted((tmp_path / "out").rglob("*.ply")):  # objects/, objects_original/, points/, scene.ply
            assert ply.read_bytes().split(b"\n")[2] == b"comment " + CAMERA_FRAME.encode(), ply
        pts = np.asarray(o3d.io.read_point_cloud(str(tmp_path / "out" / "points" / "object_4.ply")).points)
        assert np.allclose(pts[:, 0] / pts[:, 2] * K.fx + K.cx, 15.0)  # the line's own pixels


# -- (2), (3) a plugin's mesh behind the camera or coloured outside 0..1 ------------------------------------------
def _grid_mesh(frame, flip: bool = False, colours: float | None = None, degenerate: bool = False,
               scale: float = 1.0):
    from depthkit.camera import backproject
    from depthkit.meshing import grid_triangles, object_map, to_open3d_mesh

    arr = grid_triangles(object_map(None, frame.depth_pred), frame.depth_pred)[0]
    pts = backproject(frame.depth_pred, frame.intrinsics).reshape(-1, 3)[arr.pixels] * scale
    tri = np.vstack([arr.triangles, [[0, 0, 1]]]) if degenerate else arr.triangles  # a repeated corner
    if flip:
        pts = pts * np.array([1.0, -1.0, -1.0])
    cols = RGB.reshape(-1, 3)[arr.pixels] / 255.0
    if colours is not None:
        cols[: len(cols) // 2] = colours
    return to_open3d_mesh(pts, tri, cols)


@pytest.fixture
def triangulator():
    """`triangulator(**how)`: a third-party triangulate plugin `hostile` whose mesh `_grid_mesh(frame, **how)` is."""
    registry = REGISTRIES["triangulate"]

    def make(**how) -> str:
        def run(self, frame) -> None:
            frame.meshes = {1: _grid_mesh(frame, **how)}

        registry.register(type("Hostile", (Plugin,), {"name": "hostile", "provides": ("meshes",), "run": run,
                                                      "requires": ("depth_pred",), "__module__": __name__}))
        return "hostile"

    yield make
    registry._plugins.pop("hostile", None)


@pytest.mark.parametrize(("how", "needle"), [
    ({"flip": True}, "meshes: object 1 lies wholly behind the camera (z ≤ 0 at all 432 vertices)"),
    ({"colours": 255.0}, "meshes: object 1 has colours outside 0..1 (or NaN) at 216 of its 432 vertices"),
    ({"colours": float("nan")}, "meshes: object 1 has colours outside 0..1 (or NaN) at 216 of its 432 vertices"),
    ({"colours": -0.5}, "meshes: object 1 has colours outside 0..1 (or NaN) at 216 of its 432 vertices"),
])
def test_a_plugins_mesh_behind_the_camera_or_miscoloured_is_refused(triangulator, tmp_path, how, needle) -> None:
    """Before: exit 0; behind the camera, every ray missed (the depth was the fallback) and the PLYs held the mesh
    at z < 0; miscoloured, Open3D clamped the colours with a warning line per PLY."""
    name = triangulator(**how)
    stages = [{"stage": "predict", "plugin": "linear"}, {"stage": "triangulate", "plugin": name},
              {"stage": "deform", "plugin": "smd"}, {"stage": "rasterize", "plugin": "raycast"}]
    with pytest.raises(DataError) as err:
        depthkit.complete(RGB, SP, K, stages)
    assert f"triangulate.{name} ({__name__}): {needle}" in str(err.value)
    assert "\n" not in str(err.value)


def test_a_plugins_mesh_in_front_with_colours_in_range_is_taken(triangulator, tmp_path) -> None:
    """The checks refuse nothing valid: colours exactly 0 and 1 and a mesh in front of the camera run."""
    name = triangulator(colours=1.0)
    stages = [{"stage": "predict", "plugin": "linear"}, {"stage": "triangulate", "plugin": name},
              {"stage": "deform", "plugin": "smd"}, {"stage": "rasterize", "plugin": "raycast"}]
    r = depthkit.complete(RGB, SP, K, stages)
    r.save(tmp_path / "out")
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "out" / "objects" / "object_1.ply"))
    assert len(mesh.vertices) == 432 and np.asarray(mesh.vertex_colors).max() <= 1.0
    assert np.all(np.isfinite(r.depth)) and float(np.abs(r.depth - GT).max()) < 0.05


def test_one_degenerate_triangle_in_a_plugins_mesh_does_not_stop_arap(triangulator, caplog) -> None:
    """Before: "deform.smd: 1 anchored mesh component(s) kept as predicted, not moved onto their samples (ARAP
    failed on a 432-vertex component: ... Failed to build solver (factorize))", the depth 9 % off every sample."""
    name = triangulator(degenerate=True, scale=1 / 1.1)  # the mesh 10 % nearer than the samples
    stages = [{"stage": "predict", "plugin": "linear"}, {"stage": "triangulate", "plugin": name},
              {"stage": "deform", "plugin": "smd", "params": {"coarse": 0.0}},
              {"stage": "rasterize", "plugin": "raycast", "params": {"detail": "mesh"}}]
    with caplog.at_level("WARNING", logger="depthkit"):
        r = depthkit.complete(RGB, SP, K, stages)
    assert not [rec for rec in caplog.records if "kept as predicted" in rec.getMessage()]
    assert r.frame.log["deform"]["components_failed"] == 0
    at = SP > 0
    assert float(np.max(np.abs(r.depth[at] - SP[at]) / SP[at])) < 1e-4


def test_the_ply_header_of_a_frame_in_model_units_says_so(tmp_path) -> None:
    """Before: no unit in the header; a frame of a sparse model read without --scale (`frame.aux["scale"]` mode
    model, as `batch` on a COLMAP model gives) would have said metres once the header named one."""
    r = depthkit.complete(RGB, SP, K, MESH, labels=np.where(_U < W // 2, 1, 2))
    r.frame.aux["scale"] = {"mode": "model", "factor": 1.0}
    r.save(tmp_path / "out", point_clouds=True)
    for ply in ("objects/object_1.ply", "objects_original/object_2.ply", "points/object_1.ply", "scene.ply"):
        comment = (tmp_path / "out" / ply).read_bytes().split(b"\n")[2].decode()
        assert comment.startswith("comment depthkit: units model units (a sparse model without --scale); camera"), ply


def test_a_boolean_label_npy_is_read_as_a_mask(tmp_path) -> None:
    """Before: exit 1, "mask.npy: label .npy must hold integer ids, got dtype bool"."""
    from cases import write_frame
    from click.testing import CliRunner

    from depthkit.cli.main import main

    write_frame(tmp_path / "in")
    (tmp_path / "mesh.yaml").write_text("".join(f"- {{stage: {s['stage']}, plugin: {s['plugin']}}}\n" for s in MESH))
    mask = np.mgrid[0:36, 0:48][1] < 20
    outs = {}
    for kind, array in (("bool", mask), ("int", mask.astype(np.uint8))):
        np.save(tmp_path / "in" / f"{kind}.npy", array)
        inp = tmp_path / "in"
        done = CliRunner().invoke(main, ["-q", "run", str(tmp_path / "mesh.yaml"), "--rgb", str(inp / "rgb.png"),
                                         "--sparse", str(inp / "sparse.csv"), "--intrinsics", str(inp / "k.json"),
                                         "--labels", str(inp / f"{kind}.npy"), "--out", str(tmp_path / kind)])
        assert done.exit_code == 0, done.output
        outs[kind] = (tmp_path / kind / "labels.png").read_bytes()
    assert outs["bool"] == outs["int"]
    assert sorted(p.name for p in (tmp_path / "bool" / "objects").glob("*.ply")) == ["object_0.ply", "object_1.ply"]


def test_a_triangulation_before_gmd_is_said_to_be_unused(caplog) -> None:
    """Before: no word; `triangulate.grid step: 3` and `step: 1` before deform.gmd gave the same deformed meshes."""
    labels = np.where(_U < W // 2, 1, 2)
    stages = [*MESH[:4], {"stage": "deform", "plugin": "gmd"}, MESH[5]]
    with caplog.at_level("WARNING", logger="depthkit"):
        r = depthkit.complete(RGB, SP, K, stages, labels=labels)
    said = [rec.getMessage() for rec in caplog.records if "deform.gmd deforms a whole-frame mesh" in rec.getMessage()]
    assert len(said) == 1 and "leave project and triangulate out before deform.gmd" in said[0]
    caplog.clear()
    with caplog.at_level("WARNING", logger="depthkit"):
        alone = depthkit.complete(RGB, SP, K, [MESH[0], MESH[1], *stages[4:]], labels=labels)
    assert not [rec for rec in caplog.records if "deform.gmd" in rec.getMessage()]
    assert float(np.abs(r.depth - alone.depth).max()) < 1e-5
