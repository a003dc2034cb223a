"""Outputs other tools can consume: depth PNG scales that never clip, Open3D intrinsics, rgb/sparse/pipeline files,
fixed colour maps with legends, point clouds, the software preview."""
from __future__ import annotations

import json

import cv2
import numpy as np
import open3d as o3d
import pytest
from click.testing import CliRunner

from depthkit.camera import Intrinsics
from depthkit.cli.main import main
from depthkit.datasets import open_dataset
from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.io.outputs import write_outputs


def test_kitti_depth_above_65m_round_trips_at_scale_256(kitti_dir, tmp_path):
    sample = open_dataset(kitti_dir)[0]
    assert sample.name == "0000000005" and sample.gt.max() > 65.535  # 64,405 pixels would clip in mm
    frame = sample.to_frame(500, seed=0)
    frame.set_depth_pred(sample.gt)  # a "completion" that reaches 84.9 m
    out = tmp_path / "out"
    write_outputs(frame, out, meshes=False)
    png = cv2.imread(str(out / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.max() > 65.535 * 256
    assert np.abs(png / 256.0 - sample.gt).max() <= 0.5 / 256 + 1e-6
    report = json.loads((out / "metrics.json").read_text())
    assert report["depth_png_scale"] == 256.0
    assert report["color_maps"]["depth_color.png"]["max_m"] == 80.0  # the KITTI default range
    with pytest.raises(DataError,
                       match=r"^frame 0000000005: depth.png: .* do not fit a uint16 PNG at scale 1000 .* "
                             r"--depth-png-scale 256"):
        write_outputs(frame, tmp_path / "mm", meshes=False, depth_png_scale=1000)
    assert not (tmp_path / "mm").exists()


def _plane_frame() -> Frame:
    k = Intrinsics(40.0, 40.0, 15.5, 11.5, 32, 24)
    v, u = np.mgrid[0:24, 0:32]
    gt = (2.0 + 0.02 * u).astype(np.float32)
    sparse = np.zeros_like(gt)
    sparse[::5, ::7] = gt[::5, ::7]
    rgb = np.dstack([u * 8, v * 10, np.full_like(u, 90)]).astype(np.uint8)
    f = Frame(rgb=rgb, sparse=sparse, intrinsics=k, gt=gt, name="plane")
    f.set_depth_pred(gt + 0.01)
    f.labels = np.where(u < 16, 1, 2).astype(np.int32)
    f.label_names = {1: "wall", 2: "box"}
    return f


def test_consumable_files_and_colour_maps(tmp_path):
    f = _plane_frame()
    f.aux["dataset"] = "nyu"
    out = tmp_path / "out"
    write_outputs(f, out, point_clouds=True, preview=True)
    k = o3d.io.read_pinhole_camera_intrinsic(str(out / "intrinsics.json"))
    assert (k.width, k.height) == (32, 24) and np.allclose(k.intrinsic_matrix, f.intrinsics.matrix)
    assert np.array_equal(cv2.imread(str(out / "rgb.png"))[:, :, ::-1], f.rgb)
    pts = np.loadtxt(out / "sparse.csv", delimiter=",", skiprows=1)
    assert pts.shape[0] == np.count_nonzero(f.sparse)
    assert np.allclose(f.sparse[pts[:, 1].astype(int), pts[:, 0].astype(int)], pts[:, 2])
    report = json.loads((out / "metrics.json").read_text())
    maps = report["color_maps"]
    assert maps["depth_color.png"] == {"colormap": "turbo", "min_m": 0.0, "max_m": 10.0, "range": "nyu default",
                                       "legend": "depth_colorbar.png"}
    assert maps["error.png"]["max_m"] == pytest.approx(0.01, abs=1e-4) and (out / "error_colorbar.png").is_file()
    # fixed range: 2.0..2.62 m over 0..10 m gives turbo's cold end, the same as the colour bar's bottom quarter
    bar = cv2.imread(str(out / "depth_colorbar.png"))
    assert bar.shape[0] > 200 and (out / "preview.png").is_file()
    clouds = {p.name: o3d.io.read_point_cloud(str(p)) for p in sorted((out / "points").iterdir())}
    assert set(clouds) == {"object_1_wall.ply", "object_2_box.ply"}
    assert sum(len(c.points) for c in clouds.values()) == 32 * 24 and clouds["object_1_wall.ply"].has_colors()
    assert report["depth_png_scale"] == 1000.0


def test_color_max_and_png_scale_options(tmp_path):
    f = _plane_frame()
    write_outputs(f, tmp_path / "a", meshes=False, color_max=4.0, depth_png_scale=5000)
    report = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert report["color_maps"]["depth_color.png"]["max_m"] == 4.0 and report["depth_png_scale"] == 5000.0
    png = cv2.imread(str(tmp_path / "a" / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert np.abs(png / 5000.0 - f.depth_pred).max() <= 1e-4
    write_outputs(f, tmp_path / "b", meshes=False)  # no dataset kind: the 99th percentile
    maps = json.loads((tmp_path / "b" / "metrics.json").read_text())["color_maps"]
    assert maps["depth_color.png"]["range"] == "99th percentile of the depth"


def test_output_folder_alone_rebuilds_the_meshes(samples_dir, tmp_path):
    """Open3D RGBDImage + point cloud from rgb.png, depth.png and intrinsics.json only: on the exported mesh
    vertices (≤ 1 mm)."""
    out = tmp_path / "room"
    result = CliRunner().invoke(main, ["-q", "run", str(samples_dir / "room.yaml"), "--out", str(out), "--no-preview",
                                       "--set", "deform=none", "--set", "triangulate.step=1", "--set",
                                       "predict=linear"])
    assert result.exit_code == 0, result.output
    scale = json.loads((out / "metrics.json").read_text())["depth_png_scale"]
    k = o3d.io.read_pinhole_camera_intrinsic(str(out / "intrinsics.json"))
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.io.read_image(str(out / "rgb.png")), o3d.io.read_image(str(out / "depth.png")),
        depth_scale=scale, depth_trunc=1e6, convert_rgb_to_intensity=False)
    cloud = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, k, project_valid_depth_only=False)
    pts = np.asarray(cloud.points).reshape(k.height, k.width, 3)
    kk = Intrinsics.from_open3d(k)
    checked = 0
    for ply in sorted((out / "objects").glob("*.ply")):
        v = np.asarray(o3d.io.read_triangle_mesh(str(ply)).vertices)
        u = np.rint(kk.fx * v[:, 0] / v[:, 2] + kk.cx).astype(int)
        w = np.rint(kk.fy * v[:, 1] / v[:, 2] + kk.cy).astype(int)
        dist = np.linalg.norm(pts[w, u] - v, axis=1)
        assert np.all(dist <= 1e-3), (ply.name, float(dist.max()))
        checked += v.shape[0]
    assert checked >= 0.999 * k.width * k.height  # (nearly) every pixel is one object's vertex
    colors = np.asarray(cloud.colors).reshape(k.height, k.width, 3)
    assert np.allclose(colors * 255, cv2.imread(str(out / "rgb.png"))[:, :, ::-1], atol=0.5)


def test_an_atomic_write_never_replaces_a_fifo_or_a_folder(tmp_path) -> None:
    """The temporary file is renamed over the target: a FIFO (or, as root, a device node) would become a file."""
    import os

    from depthkit.errors import DataError
    from depthkit.io.atomic import atomic_path

    os.mkfifo(tmp_path / "pipe.png")
    (tmp_path / "dir.png").mkdir()
    for target in (tmp_path / "pipe.png", tmp_path / "dir.png"):
        with pytest.raises(DataError, match="exists and is not a regular file"), atomic_path(target) as tmp:
            tmp.write_bytes(b"x")
    assert not (tmp_path / "pipe.png").is_file() and (tmp_path / "dir.png").is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir.png", "pipe.png"]  # no temporary left behind
