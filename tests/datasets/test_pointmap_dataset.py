"""A SLAM map (world PLY + trajectory) as the sparse input of a frame folder: projection, visibility, scale, CLI."""
from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
from click.testing import CliRunner

from depthkit.camera import backproject_pixels
from depthkit.cli.main import main
from depthkit.datasets import open_dataset
from depthkit.datasets.pointmap import with_point_map
from depthkit.errors import DataError
from depthkit.poses import Trajectory, write_log
from depthkit.scale import ScaleSpec


@pytest.fixture(scope="module")
def orbit(tmp_path_factory):
    """rgb/, depth/ (mm PNG), intrinsics.json of 4 room views; map.ply (metres) and traj.log (in order)."""
    from depthkit.io.images import write_depth_png, write_png
    from depthkit.samplegen import render_orbit

    root = tmp_path_factory.mktemp("orbit")
    frames = render_orbit(4, 96, 72)
    k = frames[0]["intrinsics"]
    (root / "seq" / "rgb").mkdir(parents=True)
    (root / "seq" / "depth").mkdir()
    rng = np.random.default_rng(0)
    pts = []
    for i, f in enumerate(frames):
        write_png(root / "seq" / "rgb" / f"{i:03d}.png", f["rgb"])
        write_depth_png(root / "seq" / "depth" / f"{i:03d}.png", f["depth"])
        flat = rng.choice(np.flatnonzero(f["depth"] > 0), 150, replace=False)
        cam = backproject_pixels(f["depth"].ravel()[flat], k, flat)
        pts.append(cam @ f["pose"][:3, :3].T + f["pose"][:3, 3])
    (root / "seq" / "intrinsics.json").write_text(json.dumps({**k.to_dict(), "depth_scale": 1000.0}))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(pts)))
    assert o3d.io.write_point_cloud(str(root / "map.ply"), cloud)
    write_log(root / "traj.log", Trajectory(np.array([f["pose"] for f in frames])))
    return root, frames


def test_map_points_land_on_the_visible_surface(orbit):
    root, frames = orbit
    ds = with_point_map(open_dataset(root / "seq"), root / "map.ply", root / "traj.log")
    assert len(ds) == 4 and "point map" in ds.meta["sparse_source"] and ds.meta["scale"]["mode"] == "model"
    for f, s in zip(frames, ds, strict=True):
        assert np.allclose(s.pose, f["pose"], atol=1e-9)
        ok = (s.sparse > 0) & (s.gt > 0)
        assert ok.sum() > 100
        rel = np.abs(s.sparse[ok] - s.gt[ok]) / s.gt[ok]
        assert np.percentile(rel, 95) < 0.03  # no point from behind a surface
    half = with_point_map(open_dataset(root / "seq"), root / "map.ply", root / "traj.log", scale=ScaleSpec.parse(0.5))
    np.testing.assert_allclose(half[1].sparse, ds[1].sparse * 0.5, rtol=1e-6)
    assert half[1].scale == {"mode": "given", "factor": 0.5}


def test_trajectory_shorter_than_the_frames_fails_those_frames(orbit, tmp_path):
    root, frames = orbit
    write_log(tmp_path / "two.log", Trajectory(np.array([f["pose"] for f in frames[:2]])))
    ds = with_point_map(open_dataset(root / "seq"), root / "map.ply", tmp_path / "two.log")
    assert ds[1].sparse.any()
    with pytest.raises(DataError, match="no pose for frame 002"):
        ds[2]


def test_batch_with_a_sparse_map(orbit, tmp_path):
    root, _ = orbit
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    r = CliRunner().invoke(main, ["-q", "batch", str(tmp_path / "linear.yaml"), "--dataset", str(root / "seq"),
                                  "--sparse-map", str(root / "map.ply"), "--poses", str(root / "traj.log"),
                                  "--sampler", "dataset", "--scale", "1", "--no-meshes", "--out", str(tmp_path / "b")],
                           catch_exceptions=False)
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["completed"] == 4 and summary["dataset"]["scale"] == {"mode": "given", "factor": 1.0}
    assert summary["metrics"]["mae"] < 0.2  # linear interpolation of the room from its map points
    metrics = json.loads((tmp_path / "b" / "000" / "metrics.json").read_text())
    assert metrics["scale"]["mode"] == "given" and metrics["samples"] > 100


def test_map_points_beyond_the_depth_range_are_refused_naming_the_map(orbit):
    """A map in the wrong unit (or --scale 1e12) gave samples of 2e12 m that ran the whole pipeline into 'pass
    --depth-png-scale 0 or less'; a double 1e300 point became an infinite sample."""
    root, _ = orbit
    ds = with_point_map(open_dataset(root / "seq"), root / "map.ply", root / "traj.log", scale=ScaleSpec.parse(1e12))
    with pytest.raises(DataError, match=r"map.ply: a map point seen by frame 000 lies at depth [\d.e+]+ m \(pixel "
                                        r"u=\d+, v=\d+\), above 1000 m \(map units x scale 1e\+12\)"):
        ds[0]
    assert ds.input_paths == ([str(root / "map.ply"), str(root / "traj.log")], [])
