"""A COLMAP text model written from the synthetic room (known cameras and points) read back as a dataset."""
from __future__ import annotations

import re

import numpy as np
import pytest

pytest.importorskip("pycolmap")

from depthkit.camera import backproject_pixels  # noqa: E402
from depthkit.colmap_model import CameraInfo, ImageInfo, write_text_model  # noqa: E402
from depthkit.datasets import open_dataset  # noqa: E402
from depthkit.datasets.colmap import PointFilter  # noqa: E402
from depthkit.errors import DataError, UsageError  # noqa: E402
from depthkit.poses import Trajectory, invert, write_tum  # noqa: E402
from depthkit.scale import ScaleSpec, fit_trajectory  # noqa: E402


def room_model(root, unit: float = 1.0, n_frames: int = 4, per_frame: int = 60, seed: int = 0):
    """images/, depth/ (.npy metres) and sparse/0 (text) of the room orbit; the model in units of `unit` metres.

    Returns (frames, world points in metres, observations per frame as lists of point rows).
    """
    from depthkit.io.images import write_png
    from depthkit.samplegen import render_orbit

    frames = render_orbit(n_frames, 160, 120)
    k = frames[0]["intrinsics"]
    rng = np.random.default_rng(seed)
    pts = []
    for f in frames:
        flat = rng.choice(np.flatnonzero(f["depth"] > 0), per_frame, replace=False)
        cam = backproject_pixels(f["depth"].ravel()[flat], k, flat)
        pts.append(cam @ f["pose"][:3, :3].T + f["pose"][:3, 3])
    xyz = np.concatenate(pts)
    (root / "images").mkdir(parents=True)
    (root / "depth").mkdir()
    images, observations, seen = [], [], []
    for i, f in enumerate(frames):
        write_png(root / "images" / f"f{i}.png", f["rgb"])
        np.save(root / "depth" / f"f{i}.npy", f["depth"].astype(np.float32))
        w2c = invert(f["pose"])
        cam = xyz @ w2c[:3, :3].T + w2c[:3, 3]
        u = k.fx * cam[:, 0] / cam[:, 2] + k.cx
        v = k.fy * cam[:, 1] / cam[:, 2] + k.cy
        ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
        inside = (cam[:, 2] > 0) & (ui >= 0) & (ui < k.width) & (vi >= 0) & (vi < k.height)
        rows = [r for r in np.flatnonzero(inside) if abs(f["depth"][vi[r], ui[r]] - cam[r, 2]) < 0.01 * cam[r, 2]]
        seen.append(rows)
        observations.append(np.array([[u[r] + 0.5, v[r] + 0.5, r] for r in rows]))
        m = w2c.copy()
        m[:3, 3] /= unit
        images.append(ImageInfo(i + 1, f"f{i}.png", 1, m))
    cam = CameraInfo(1, "PINHOLE", k.width, k.height, (k.fx, k.fy, k.cx + 0.5, k.cy + 0.5))
    error = np.linspace(0.1, 1.5, len(xyz))
    write_text_model(root / "sparse" / "0", [cam], images, xyz / unit, observations, error=error)
    return frames, xyz, seen, error


def expected_samples(frame, xyz, rows, unit=1.0):
    """(pixel -> depth in model units) of the observed points, the nearest per pixel."""
    k = frame["intrinsics"]
    w2c = invert(frame["pose"])
    out: dict[tuple[int, int], float] = {}
    for r in rows:
        c = w2c[:3, :3] @ xyz[r] + w2c[:3, 3]
        key = (int(np.rint(k.fy * c[1] / c[2] + k.cy)), int(np.rint(k.fx * c[0] / c[2] + k.cx)))
        out[key] = min(out.get(key, np.inf), c[2] / unit)
    return out


def expected_angles(frames, xyz, seen):
    """Per point: the largest angle (degrees) between the rays from two frames that observe it (nan: fewer than 2)."""
    viewers: list[list[int]] = [[] for _ in range(len(xyz))]
    for i, rows in enumerate(seen):
        for r in rows:
            viewers[r].append(i)
    out = np.full(len(xyz), np.nan)
    for r, ids in enumerate(viewers):
        rays = [xyz[r] - frames[i]["pose"][:3, 3] for i in ids]
        pairs = [(a, b) for k, a in enumerate(rays) for b in rays[k + 1:]]
        if pairs:
            out[r] = max(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))
                         for a, b in pairs)
    return out, np.array([len(v) for v in viewers])


def test_text_model_round_trips_intrinsics_poses_and_sample_depths(tmp_path):
    frames, xyz, seen, error = room_model(tmp_path)
    ds = open_dataset(tmp_path, points=PointFilter.none())
    assert ds.kind == "colmap" and ds.names == ["f0", "f1", "f2", "f3"]
    assert ds.meta["scale"] == {"mode": "model", "factor": 1.0} and ds.meta["unregistered"] == []
    tracks = np.zeros(len(xyz))
    for rows in seen:
        tracks[rows] += 1
    for f, rows, s in zip(frames, seen, ds, strict=True):
        k = f["intrinsics"]
        assert (s.intrinsics.fx, s.intrinsics.fy, s.intrinsics.cx, s.intrinsics.cy) == pytest.approx(
            (k.fx, k.fy, k.cx, k.cy), abs=1e-12)
        assert np.allclose(s.pose, f["pose"], atol=1e-9)
        np.testing.assert_array_equal(s.gt, f["depth"])
        want = expected_samples(f, xyz, rows)
        assert int(np.count_nonzero(s.sparse)) == len(want)
        for (y, x), z in want.items():
            assert s.sparse[y, x] == np.float32(z)
        hinted = s.sparse_hints["track_length"][s.sparse > 0]
        assert set(np.unique(hinted)) <= set(np.unique(tracks[tracks > 0]))
        assert set(s.sparse_hints) == {"track_length", "reprojection_error", "triangulation_angle"}
        assert np.all(s.sparse_hints["reprojection_error"][s.sparse > 0] >= 0.1 - 1e-6)
        assert not np.any(s.sparse_hints["track_length"][s.sparse == 0])
    # the points a frame was made from sit at their own pixel with the rendered depth
    f, s = frames[0], ds[0]
    own = expected_samples(f, xyz, [r for r in seen[0] if r < 60])  # rows 0..59 were drawn from frame 0
    assert len(own) > 50
    exact = [abs(s.sparse[y, x] - f["depth"][y, x]) <= 1e-5 * f["depth"][y, x] for y, x in own]
    assert np.mean(exact) > 0.9  # the rest share a pixel with a nearer point of another frame (nearest wins)


def test_triangulation_angle_hint_is_the_largest_angle_over_the_track(tmp_path):
    frames, xyz, seen, _ = room_model(tmp_path)
    angles, tracks = expected_angles(frames, xyz, seen)
    s = open_dataset(tmp_path, points=PointFilter.none())[0]
    k, w2c = frames[0]["intrinsics"], invert(frames[0]["pose"])
    checked = 0
    for r in seen[0]:
        c = w2c[:3, :3] @ xyz[r] + w2c[:3, 3]
        y, x = int(np.rint(k.fy * c[1] / c[2] + k.cy)), int(np.rint(k.fx * c[0] / c[2] + k.cx))
        if abs(s.sparse[y, x] - c[2]) > 1e-6 * c[2]:
            continue  # another point is nearer at this pixel
        assert s.sparse_hints["track_length"][y, x] == tracks[r]
        want = 0.0 if np.isnan(angles[r]) else angles[r]
        assert s.sparse_hints["triangulation_angle"][y, x] == pytest.approx(want, abs=1e-4)
        checked += 1
    assert checked > 100 and np.nanmax(angles) > 5  # the orbit gives real parallax


def test_point_filter_drops_short_tracks_small_angles_and_large_errors(tmp_path):
    frames, xyz, seen, error = room_model(tmp_path)
    angles, tracks = expected_angles(frames, xyz, seen)
    everything = open_dataset(tmp_path, points=PointFilter.none())
    default = open_dataset(tmp_path)  # 4 images: tracks of at least 2 (half the images), angles of at least 1.5°
    assert default.meta["points"] == {"min_track_length": 2, "min_tri_angle": 1.5, "max_reprojection_error": None,
                                      "kept": int(np.sum((tracks >= 2) & (np.nan_to_num(angles) >= 1.5))),
                                      "of": int(np.sum(tracks > 0))}
    strict = open_dataset(tmp_path, points=PointFilter(3, 6.0, 1.0))
    for a, d, st in zip(everything, default, strict, strict=True):
        assert np.all(d.sparse_hints["track_length"][d.sparse > 0] >= 2)
        assert np.all(d.sparse_hints["triangulation_angle"][d.sparse > 0] >= 1.5)
        h = st.sparse_hints
        ok = st.sparse > 0
        assert np.all(h["track_length"][ok] >= 3) and np.all(h["triangulation_angle"][ok] >= 6.0 - 1e-4)
        assert np.all(h["reprojection_error"][ok] <= 1.0 + 1e-6)
        assert 0 < np.count_nonzero(st.sparse) < np.count_nonzero(d.sparse) < np.count_nonzero(a.sparse)
        assert np.all(a.sparse[ok] > 0) and np.all(st.sparse[ok] >= a.sparse[ok])  # a dropped point may be nearer
        assert np.mean(st.sparse[ok] == a.sparse[ok]) > 0.9
    assert PointFilter().track_length(40) == 5 and PointFilter().track_length(3) == 2


@pytest.mark.parametrize("bad, flag", [(PointFilter(-1), "--min-track-length"),
                                       (PointFilter(None, -2.0), "--min-tri-angle"),
                                       (PointFilter(None, 1.5, 0.0), "--max-reprojection-error"),
                                       (PointFilter(None, 1.5, float("nan")), "--max-reprojection-error")])
def test_point_filter_rejects_bad_values(tmp_path, bad, flag):
    room_model(tmp_path)
    with pytest.raises(UsageError, match=flag):
        open_dataset(tmp_path, points=bad)


def test_sampler_caps_samples_and_masks_the_hints(tmp_path):
    room_model(tmp_path)
    frame = open_dataset(tmp_path)[1].to_frame(sampler="dataset", samples=10)
    kept = frame.sparse > 0
    assert kept.sum() == 10
    for key in ("track_length", "reprojection_error", "triangulation_angle"):
        hint = frame.aux["sparse_hints"][key]
        assert hint.shape == frame.sparse.shape and hint.dtype == np.float32
        assert np.all(hint[kept] > 0) and not np.any(hint[~kept])
    assert frame.aux["scale"]["mode"] == "model"
    assert "sparse_hints" not in open_dataset(tmp_path)[1].to_frame(sampler="random", samples=10).aux


def test_scale_given_gt_and_poses(tmp_path):
    frames, xyz, seen, _ = room_model(tmp_path, unit=2.0)  # a model unit is 2 m: depths and centres are halved
    model = open_dataset(tmp_path)
    s0 = model[0]
    given = open_dataset(tmp_path, scale=ScaleSpec.parse(2.0))
    np.testing.assert_allclose(given[0].sparse, s0.sparse * 2, rtol=1e-6)
    assert np.allclose(given[0].pose[:3, 3], frames[0]["pose"][:3, 3], atol=1e-9)
    assert given.meta["scale"] == {"mode": "given", "factor": 2.0} and given[0].scale["factor"] == 2.0
    gt = open_dataset(tmp_path, scale=ScaleSpec.parse(None, "gt"))
    assert gt.meta["scale"]["mode"] == "gt" and gt.meta["scale"]["factor"] == pytest.approx(2.0, rel=1e-4)
    traj = tmp_path / "metric.txt"
    write_tum(traj, Trajectory(np.array([f["pose"] for f in frames])))  # no time stamps on the frames: in order
    poses = open_dataset(tmp_path, scale=ScaleSpec.parse(None, ["poses", str(traj)]))
    rec = poses.meta["scale"]
    assert rec["mode"] == "poses" and rec["factor"] == pytest.approx(2.0, rel=1e-6) and rec["conditioning"] == "ok"
    assert np.allclose(poses[2].pose, frames[2]["pose"], atol=1e-6)


def test_sim3_on_a_rotating_camera_says_ill_conditioned():
    rng = np.random.default_rng(0)
    centres = rng.normal(scale=0.002, size=(20, 3))  # a camera that turns in place (2 mm jitter)
    metric = 3.0 * centres + rng.normal(scale=0.002, size=(20, 3))
    sim = fit_trajectory(centres, metric, scene_depth=2.5, source="gt.txt")
    assert sim.record["conditioning"].startswith("ill-conditioned")
    with pytest.raises(DataError, match="at least 3"):
        fit_trajectory(centres[:2], metric[:2], 2.5, "gt.txt")


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_scale_must_be_positive(bad):
    with pytest.raises(UsageError, match="--scale"):
        ScaleSpec.parse(bad)


def test_all_points_adds_visible_points_of_other_frames(tmp_path):
    room_model(tmp_path)
    own = open_dataset(tmp_path)[0]
    every = open_dataset(tmp_path, all_points=True)[0]
    assert np.count_nonzero(every.sparse) >= np.count_nonzero(own.sparse)
    both = (own.sparse > 0) & (every.sparse > 0)
    assert np.abs(every.sparse[both] - own.sparse[both]).max() < 0.05 * own.sparse[both].max()
    ok = (every.sparse > 0) & (every.gt > 0)  # what the z-buffer keeps lies on the visible surface
    assert np.median(np.abs(every.sparse[ok] - every.gt[ok]) / every.gt[ok]) < 0.01


def test_unregistered_images_are_listed_and_missing_images_fail_to_load(tmp_path):
    room_model(tmp_path)
    from depthkit.io.images import write_png

    write_png(tmp_path / "images" / "extra.png", np.zeros((120, 160, 3), np.uint8))
    (tmp_path / "images" / "f2.png").unlink()
    ds = open_dataset(tmp_path)
    assert ds.meta["unregistered"] == ["extra.png"] and len(ds) == 4
    with pytest.raises(DataError, match="listed in the COLMAP model .* but not found on disk"):
        ds[2]
    from depthkit.datasets.base import first_sample

    assert first_sample(ds).name == "f0"


# -- hostile models (each was accepted with garbage output, hung, or said too little before) -----------------------
def _edit(path, old, new):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


def _pose_line(root, image=0):
    lines = (root / "sparse" / "0" / "images.txt").read_text().splitlines()
    return [ln for ln in lines if ln and not ln.startswith("#")][2 * image]


PINHOLE = "PINHOLE 160 120 140.0 140.0 80.0 60.0"


@pytest.mark.parametrize("what, edit, message", [
    ("zero quaternion", lambda r: _edit(r / "sparse/0/images.txt", " ".join(_pose_line(r).split()[:5]),
                                        "1 0 0 0 0"),
     r"sparse/0/images.txt: image 1 \(f0.png\): the rotation quaternion \(QW QX QY QZ\) \[0.0, 0.0, 0.0, 0.0\] has "
     r"norm 0"),
    ("translation 1e300", lambda r: _edit(r / "sparse/0/images.txt", _pose_line(r).split()[5], "1e300"),
     r"images.txt: image 1 \(f0.png\): translation .* beyond 1e\+07"),
    ("name above images/", lambda r: _edit(r / "sparse/0/images.txt", " f1.png", " ../../f1.png"),
     r"image 2 is named '../../f1.png', a path outside the image folder"),
    ("absolute name", lambda r: _edit(r / "sparse/0/images.txt", " f1.png", " /etc/f1.png"),
     r"image 2 is named '/etc/f1.png', a path outside the image folder"),
    ("width 0", lambda r: _edit(r / "sparse/0/cameras.txt", "160 120", "0 120"),
     r"cameras.txt: camera 1 \(PINHOLE 0x120\): image size 0x120 pixels; expected 1 to 65536"),
    ("negative focal", lambda r: _edit(r / "sparse/0/cameras.txt", "140.0 140.0", "-140.0 140.0"),
     r"cameras.txt: camera 1 \(PINHOLE 160x120\): intrinsics: focal lengths must be positive"),
    ("absurd distortion", lambda r: _edit(r / "sparse/0/cameras.txt", PINHOLE,
                                          "OPENCV 160 120 140 140 80 60 1e6 -1e6 5 5"),
     r"camera 1 \(OPENCV 160x120\): parameters .* cannot be undistorted: only 0.\d% of the undistorted view"),
    ("folding distortion", lambda r: _edit(r / "sparse/0/cameras.txt", PINHOLE, "SIMPLE_RADIAL 160 120 140 80 60 -2"),
     r"camera 1 \(SIMPLE_RADIAL 160x120\): parameters .* cannot be undistorted: the distortion folds over"),
    ("mixed formats", lambda r: (r / "sparse/0/points3D.txt").rename(r / "sparse/0/points3D.bin"),
     r"sparse/0: the COLMAP model mixes binary and text files \(cameras.txt, images.txt, points3D.bin\)"),
    ("sfm meta images", lambda r: (r / "depthkit-sfm.json").write_text('{"images": 5}'),
     r"depthkit-sfm.json: 'images' must be a list"),
    ("sfm meta timestamp", lambda r: (r / "depthkit-sfm.json").write_text('{"images": [{"name": "f0.png", '
                                                                            '"timestamp": "noon"}]}'),
     r"depthkit-sfm.json: images\[0\].timestamp must be a finite number"),
    ("sfm meta depth scale", lambda r: (r / "depthkit-sfm.json").write_text('{"depth_scale": -5}'),
     r"depthkit-sfm.json: depth_scale must be a positive number"),
])
def test_a_hostile_model_is_one_line_naming_the_file(tmp_path, what, edit, message):
    room_model(tmp_path)
    edit(tmp_path)
    with pytest.raises(DataError, match=message):
        open_dataset(tmp_path)


def test_a_mild_distortion_and_an_unnormalised_quaternion_are_fine(tmp_path):
    room_model(tmp_path)
    _edit(tmp_path / "sparse/0/cameras.txt", PINHOLE, "SIMPLE_RADIAL 160 120 140 80 60 0.01")
    q = _pose_line(tmp_path).split()[1:5]
    _edit(tmp_path / "sparse/0/images.txt", " ".join(q), " ".join(repr(2 * float(v)) for v in q))  # COLMAP normalises
    ds = open_dataset(tmp_path, points=PointFilter.none())
    assert np.count_nonzero(ds[0].sparse) > 20
    assert np.allclose(ds[0].pose[:3, :3].T @ ds[0].pose[:3, :3], np.eye(3), atol=1e-9)


@pytest.mark.parametrize("factor", [1e-300, 1e-6, 1e6])
def test_a_scale_that_is_no_scene_is_refused_before_any_frame(tmp_path, factor):
    """--scale 1e-300 said 'holds no samples' for every frame; 1e-6 fused a micrometre scene with exit 0."""
    room_model(tmp_path)
    with pytest.raises(UsageError, match=r"--scale: .*sparse/0: the samples' median depth is .* m at --scale "
                                         + re.escape(f"{factor:g}") + r" \(.* model units\); expected a scene"):
        open_dataset(tmp_path, scale=ScaleSpec.parse(factor))


def test_a_trajectory_that_does_not_move_gives_no_scale(tmp_path):
    frames, *_ = room_model(tmp_path)
    traj = tmp_path / "still.txt"
    still = np.array([np.eye(4) for _ in frames])
    write_tum(traj, Trajectory(still))
    with pytest.raises(DataError, match=r"--scale-from poses: .*still.txt: its positions at the 4 matched cameras "
                                        r"all coincide \(spread 0 m\)"):
        open_dataset(tmp_path, scale=ScaleSpec.parse(None, ["poses", str(traj)]))


def test_a_sample_beyond_the_scene_window_is_dropped_with_a_warning(tmp_path, caplog):
    """A point 2000x farther along its ray (4 km) was kept as a sample with the point filter off."""
    frames, xyz, seen, _ = room_model(tmp_path)
    row = seen[0][0]
    centre = frames[0]["pose"][:3, 3]
    far = centre + (xyz[row] - centre) * 2000.0
    lines = (tmp_path / "sparse/0/points3D.txt").read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.split()[:1] == [str(row + 1)])
    fields = lines[at].split()
    lines[at] = " ".join([fields[0], *(repr(float(x)) for x in far), *fields[4:]])
    (tmp_path / "sparse/0/points3D.txt").write_text("\n".join(lines) + "\n")
    for all_points in (False, True):
        caplog.clear()
        ds = open_dataset(tmp_path, points=PointFilter.none(), all_points=all_points)
        assert re.search(r"sparse/0: \d sample\(s\) deeper than 1000 m \(at the scale 1\) are dropped", caplog.text)
        assert 0 < ds[0].sparse.max() < 10
