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
from depthkit.errors import DataError, UsageError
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


def test_map_points_beyond_the_depth_range_are_refused_naming_the_map(orbit, tmp_path):
    """A map in the wrong unit (or --scale 1e12) gave samples of 2e12 m that ran the whole pipeline into 'pass
    --depth-png-scale 0 or less'; a double 1e300 point became an infinite sample. A scale that puts the whole scene
    out of range is refused when the dataset opens; one far point when its frame loads."""
    root, frames = orbit
    with pytest.raises(UsageError, match=r"--scale: .*map.ply: the samples' median depth is 2.\d+e\+12 m at --scale "
                                         r"1e\+12 \(2.\d+ model units\); expected a scene between 1 mm and 1000 m"):
        with_point_map(open_dataset(root / "seq"), root / "map.ply", root / "traj.log", scale=ScaleSpec.parse(1e12))
    far = frames[0]["pose"] @ np.array([0.0, 0.0, 5000.0, 1.0])
    xyz = np.vstack([np.asarray(o3d.io.read_point_cloud(str(root / "map.ply")).points), far[:3]])
    assert o3d.io.write_point_cloud(str(tmp_path / "far.ply"), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz)))
    ds = with_point_map(open_dataset(root / "seq"), tmp_path / "far.ply", root / "traj.log", splat_radius=0)
    with pytest.raises(DataError, match=r"far.ply: a map point seen by frame 000 lies at depth 5000 m \(pixel "
                                        r"u=\d+, v=\d+\), above 1000 m \(map units x scale 1\)"):
        ds[0]
    assert ds.input_paths == ([str(tmp_path / "far.ply"), str(root / "traj.log")], [])


@pytest.mark.parametrize("flag", [["--all-points"], ["--min-track-length", "3"], ["--gt", "depth"],
                                  ["--gt-scale", "1000"], ["--max-reprojection-error", "2"]])
def test_colmap_only_options_with_a_map_are_refused(orbit, tmp_path, flag):
    """They were silently ignored on a frame folder with --sparse-map."""
    root, _ = orbit
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    r = CliRunner().invoke(main, ["-q", "evaluate", str(tmp_path / "linear.yaml"), "--dataset", str(root / "seq"),
                                  "--sparse-map", str(root / "map.ply"), "--poses", str(root / "traj.log"),
                                  "--sampler", "dataset", *flag, "--out", str(tmp_path / "e")])
    lines = r.stderr.strip().splitlines()
    assert r.exit_code == 2 and len(lines) == 1 and not (tmp_path / "e").exists(), r.output
    assert lines[0].startswith("depthkit: error: --") and flag[0] in lines[0] and "for a COLMAP model only" in lines[0]


def test_a_splat_radius_without_a_map_or_all_points_is_refused(orbit, tmp_path):
    """It was silently ignored."""
    root, _ = orbit
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    r = CliRunner().invoke(main, ["-q", "evaluate", str(tmp_path / "linear.yaml"), "--dataset", str(root / "seq"),
                                  "--splat-radius", "2", "--out", str(tmp_path / "e")])
    assert r.exit_code == 2 and not (tmp_path / "e").exists(), r.output
    assert r.stderr.strip() == ("depthkit: error: --splat-radius: sets the visibility test of --all-points (a COLMAP "
                                "model) or --sparse-map; neither was given")
