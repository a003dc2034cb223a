"""`depthkit.complete`: arrays or files in, depth + labels + meshes out, `save` writes the run's output folder."""
from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest

import depthkit
from depthkit.camera import Intrinsics
from depthkit.errors import DataError, UsageError
from depthkit.io.images import write_depth_png, write_png

K = Intrinsics(40.0, 40.0, 15.5, 11.5, 32, 24)


def _scene(tmp_path):
    v, u = np.mgrid[0:24, 0:32]
    gt = (2.0 + 0.02 * u + 0.01 * v).astype(np.float32)
    rgb = np.dstack([u * 8, v * 10, np.full_like(u, 90)]).astype(np.uint8)
    pts = np.array([[x, y, gt[y, x]] for y in range(0, 24, 5) for x in range(0, 32, 6)], dtype=np.float64)
    write_png(tmp_path / "rgb.png", rgb)
    (tmp_path / "sparse.csv").write_text("u,v,depth\n" + "".join(f"{int(a)},{int(b)},{c:.7f}\n" for a, b, c in pts))
    (tmp_path / "k.json").write_text(json.dumps(K.to_dict()))
    write_depth_png(tmp_path / "gt.png", gt)
    return rgb, pts, gt


def test_arrays_and_files_give_the_same_result(tmp_path) -> None:
    rgb, pts, gt = _scene(tmp_path)
    from_files = depthkit.complete(tmp_path / "rgb.png", tmp_path / "sparse.csv", tmp_path / "k.json", pipeline="nyu",
                                   predict="linear", segment="slic")
    sparse_map = np.zeros((24, 32), np.float32)
    sparse_map[pts[:, 1].astype(int), pts[:, 0].astype(int)] = pts[:, 2]
    for sparse, intr in ((pts, K.to_open3d()), (sparse_map, K.matrix), (pts, (K.matrix, (32, 24))), (pts, K.to_dict())):
        r = depthkit.complete(rgb, sparse, intr, pipeline="nyu", predict="linear", segment="slic")
        assert np.array_equal(r.depth, from_files.depth)
    assert from_files.depth.dtype == np.float32 and from_files.depth.shape == (24, 32)
    assert np.abs(from_files.depth - gt).max() < 0.1 and from_files.labels is not None and from_files.meshes == {}


def test_meshes_save_and_point_cloud(tmp_path) -> None:
    rgb, pts, _ = _scene(tmp_path)
    stages = [{"stage": "segment", "plugin": "slic", "params": {"n_segments": 2}},
              {"stage": "predict", "plugin": "linear"}, {"type": "project.pinhole"},
              {"stage": "triangulate", "plugin": "grid"}, {"stage": "deform", "plugin": "smd"},
              {"stage": "rasterize", "plugin": "raycast"}]
    r = depthkit.complete(rgb.astype(np.float32) / 255.0, pts, K, pipeline=stages, deform={"iterations": 2},
                          gt=tmp_path / "gt.png")
    assert r.meshes and all(isinstance(m, o3d.geometry.TriangleMesh) for m in r.meshes.values())
    assert r.frame.aux["pipeline"][4]["params"]["iterations"] == 2
    assert len(r.point_cloud().points) == 32 * 24
    out = tmp_path / "out"
    written = r.save(out, point_clouds=True)
    names = {p.relative_to(out).as_posix() for p in written}
    assert {"depth.png", "intrinsics.json", "rgb.png", "sparse.csv", "metrics.json"} <= names
    assert (out / "manifest.json").is_file() and list((out / "objects").glob("*.ply")) and (out / "points").is_dir()
    assert json.loads((out / "metrics.json").read_text())["metrics"]["final"]["mae"] < 0.05


def test_bad_arguments_name_what_was_expected() -> None:
    rgb = np.zeros((24, 32, 3), np.uint8)
    with pytest.raises(UsageError, match="sparse: expected an H×W map of 32x24"):
        depthkit.complete(rgb, np.ones((5, 4)), K)
    with pytest.raises(UsageError, match="intrinsics: expected an Intrinsics"):
        depthkit.complete(rgb, np.array([[1, 1, 2.0]]), np.eye(4))
    with pytest.raises(UsageError, match="expected a plugin name"):
        depthkit.complete(rgb, np.array([[1, 1, 2.0]]), K, predict=3)
    with pytest.raises(UsageError, match="seed: expected an integer, got 'a'"):  # was int()'s ValueError
        depthkit.complete(rgb, np.array([[1, 1, 2.0]]), K, noise="relative:0.05", seed="a")
    with pytest.raises(DataError, match="rgb: holds 2304 NaN"):  # was numpy's All-NaN warning, then a dtype message
        depthkit.complete(np.full((24, 32, 3), np.nan), np.array([[1, 1, 2.0]]), K)
    with pytest.raises(DataError, match="^labels: size 3x3"):  # the argument's name, not the frame's field
        depthkit.complete(rgb, np.array([[1, 1, 2.0]]), K, labels=np.ones((3, 3), int))
    assert "complete" in dir(depthkit)


def test_hostile_arrays_are_one_error_before_any_work() -> None:
    rgb = np.zeros((24, 32, 3), np.uint8)
    sp = np.zeros((24, 32), np.float32)
    sp[::5, ::6] = 2.0
    lin = [{"stage": "predict", "plugin": "linear"}]
    huge = np.broadcast_to(np.uint8(5), (40000, 40000, 3))  # no memory; copying it was 4.8 GB and a hang
    with pytest.raises(DataError, match="above max_pixels=4000000"):
        depthkit.complete(huge, sp, K, lin)
    with pytest.raises(DataError, match="sparse: depth 2e\\+30 m is above max_depth=1000 m"):  # ran with overflows
        depthkit.complete(rgb, sp * 1e30, K, lin)
    with pytest.raises(DataError, match="gt: depth 1e\\+300 m is above max_depth"):  # was an inf after the cast
        depthkit.complete(rgb, sp, K, lin, gt=np.full((24, 32), 1e300))
    assert depthkit.complete(rgb, sp * 2000, K, lin, max_depth=None).depth.max() == pytest.approx(4000)
    with pytest.raises(UsageError, match="gt: expected an H×W depth map"):  # was float()'s TypeError
        depthkit.complete(rgb, sp, K, lin, gt={})
    with pytest.raises(UsageError, match="must be \\(width, height\\) in whole pixels"):  # was int('a')
        depthkit.complete(rgb, sp, (np.array([[40, 0, 15.5], [0, 40, 11.5], [0, 0, 1]]), "ab"), lin)
    labels = [{"stage": "segment", "plugin": "labels"}, {"stage": "predict", "plugin": "per-object"}]
    with pytest.raises(DataError, match="label 4294967297 is above 2147483647"):  # wrapped round to label 1
        depthkit.complete(rgb, sp, K, labels, labels=np.full((24, 32), 2**32 + 1, np.int64))
    with pytest.raises(UsageError, match="parameter values must be numbers"):  # was json's TypeError
        depthkit.complete(rgb, sp, K, lin, predict={"robust": object()})
    guided = [{"stage": "predict", "plugin": "guided"}]
    assert depthkit.complete(rgb, sp, K, guided, predict={"iterations": np.int64(1)}).depth.shape == (24, 32)


def test_a_script_that_completes_through_open3d_raycasting_exits_0():
    """The pixel-ray cache (`depthkit.geometry._RAYS`) held Open3D tensors until the interpreter tore down:
    Open3D then reported them as a leak ("Memory Statistics" on stderr) and the script exited 1 after a
    successful `depthkit.complete` with the EDNet + SMD pipeline."""
    import subprocess
    import sys

    code = ("import depthkit\nfrom depthkit.shipped import shipped_root\nR = shipped_root() / 'room'\n"
            "depthkit.complete(R / 'rgb.png', R / 'sparse.csv', R / 'intrinsics.json', pipeline='nyu-ednet')\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Memory Statistics" not in done.stderr
