from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest

from depthkit.camera import Intrinsics
from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.io.atomic import write_atomic
from depthkit.io.outputs import write_outputs


def frame_with_meshes() -> Frame:
    rgb = np.full((12, 16, 3), 100, np.uint8)
    sparse = np.zeros((12, 16), np.float32)
    sparse[3, 4] = 2.0
    f = Frame(rgb=rgb, sparse=sparse, intrinsics=Intrinsics(20.0, 20.0, 7.5, 5.5, 16, 12),
              gt=np.full((12, 16), 2.0, np.float32))
    f.depth_pred = np.full((12, 16), 2.1, np.float32)
    f.depth = np.full((12, 16), 2.0, np.float32)
    box = o3d.geometry.TriangleMesh.create_box()
    box.paint_uniform_color([1.0, 0.0, 0.0])
    f.meshes = {1: box, 2: o3d.geometry.TriangleMesh.create_sphere(resolution=6)}
    f.meshes_deformed = {1: box, 2: o3d.geometry.TriangleMesh.create_sphere(resolution=6)}
    f.label_names = {1: "TV stand"}
    return f


def test_writes_everything(tmp_path) -> None:
    out = tmp_path / "out"
    written = write_outputs(frame_with_meshes(), out)
    names = {p.relative_to(out).as_posix() for p in written}
    assert {"depth.png", "depth.npy", "depth_color.png", "depth_pred.png", "error.png", "metrics.json", "scene.ply",
            "objects/object_1_tv-stand.ply", "objects/object_2.ply", "objects_original/object_1_tv-stand.ply"} <= names
    mesh = o3d.io.read_triangle_mesh(str(out / "objects/object_1_tv-stand.ply"))
    assert len(mesh.vertices) == 8 and np.allclose(np.asarray(mesh.vertex_colors), [1, 0, 0])
    report = json.loads((out / "metrics.json").read_text())
    assert report["metrics"]["final"]["mae"] == pytest.approx(0.0, abs=1e-6)
    assert report["metrics"]["prediction"]["mae"] == pytest.approx(0.1, abs=1e-5)
    head = (out / "scene.ply").read_bytes()[:200]
    assert head[:3] == b"ply" and b"binary_little_endian" in head
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["files"]) == names - {"timings.json"}


def test_timing_lives_only_in_timings_json(tmp_path) -> None:
    frame = frame_with_meshes()
    frame.log.update({"seconds": {"predict.linear": 0.5}, "seconds_total": 0.7,
                      "deform": {"arap_seconds": 0.2, "anchors": 3}})
    out = tmp_path / "out"
    write_outputs(frame, out)
    report = json.loads((out / "metrics.json").read_text())
    assert "seconds" not in json.dumps(report)
    assert report["log"]["deform"] == {"anchors": 3}
    timings = json.loads((out / "timings.json").read_text())
    assert timings["stages"] == {"predict.linear": 0.5} and timings["total_seconds"] == 0.7
    assert timings["other"] == {"deform.arap_seconds": 0.2}


def test_rewrite_replaces_the_folder_and_refuses_foreign_ones(tmp_path) -> None:
    from depthkit.errors import UsageError

    out = tmp_path / "out"
    write_outputs(frame_with_meshes(), out)
    write_outputs(frame_with_meshes(), out, meshes=False)
    assert not (out / "objects").exists() and not (out / "scene.ply").exists()  # no stale meshes
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("x")
    with pytest.raises(UsageError, match="notes.txt"):
        write_outputs(frame_with_meshes(), foreign)


def test_failure_leaves_no_partial_output(tmp_path, monkeypatch) -> None:
    import depthkit.io.outputs as outputs

    def failing(path, mesh, *_):
        raise DataError(f"{path}: Open3D could not write the mesh")

    monkeypatch.setattr(outputs, "write_mesh", failing)  # simulate the disk failing half-way
    out = tmp_path / "out"
    with pytest.raises(DataError):
        write_outputs(frame_with_meshes(), out)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_false_return(tmp_path) -> None:
    with pytest.raises(DataError, match="reported failure"):
        write_atomic(tmp_path / "x.bin", lambda p: False)
    assert list(tmp_path.iterdir()) == []


def test_atomic_files_get_normal_permissions(tmp_path) -> None:
    import os
    import stat

    from depthkit.io.atomic import write_text_atomic

    umask = os.umask(0o022)
    try:
        path = write_text_atomic(tmp_path / "a.txt", "x")
    finally:
        os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_object_names_travel(tmp_path) -> None:
    frame = frame_with_meshes()
    labels = np.zeros((12, 16), np.int32)
    labels[:, :8], labels[:, 8:] = 1, 2
    frame.set_labels(labels, {1: "floor", 2: "wall", 9: "absent"})
    out = tmp_path / "out"
    write_outputs(frame, out)
    assert json.loads((out / "labels.json").read_text()) == {"1": "floor", "2": "wall"}
    assert {p.name for p in (out / "objects").iterdir()} == {"object_1_floor.ply", "object_2_wall.ply"}
    objects = json.loads((out / "metrics.json").read_text())["object_list"]
    assert objects == [
        {"id": 1, "name": "floor", "pixels": 96, "samples": 1, "vertices": 8, "faces": 12},
        {"id": 2, "name": "wall", "pixels": 96, "samples": 0, "vertices": len(frame.meshes_deformed[2].vertices),
         "faces": len(frame.meshes_deformed[2].triangles)},
    ]
