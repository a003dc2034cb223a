"""Hostile SLAM point maps, trajectories and scale options (`--sparse-map PLY --poses FILE`, `--scale-from poses`).

Each case was a defect before: a PLY header whose vertex count Open3D allocated before reading (2e9 vertices:
std::bad_alloc or the OOM killer), a `.pts` cut short that came back padded with uninitialised memory, an empty
`--poses ""` that silently used the dataset's own poses, a map behind every camera reported as 'no ground truth',
a straight camera path whose Sim(3) rolled the world about it, a 64-pixel splat that took a minute per frame, a
trajectory in millimetres beside a map in metres that failed every frame but the first on its own.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pytest
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_sequence

from depthkit.cli.main import main
from depthkit.errors import DataError
from depthkit.pointmap import read_point_map, zbuffer

XYZ = "property float x\nproperty float y\nproperty float z\n"



@pytest.fixture(scope="module")
def seq(tmp_path_factory) -> Path:
    """A 3-frame TUM sequence (camera moving along x) with groundtruth.txt; map.ply (its world points) beside it."""
    root = tmp_path_factory.mktemp("hostile-maps")
    s, xyz = write_sequence(root)
    _ply(root / "map.ply", xyz)
    (root / "linear.yaml").write_text("stages:\n  - {stage: predict, plugin: linear}\n")
    return s


def _ply(path: Path, xyz: np.ndarray, count: int | None = None) -> Path:
    path.write_bytes(f"ply\nformat binary_little_endian 1.0\nelement vertex {len(xyz) if count is None else count}\n"
                     f"{XYZ}end_header\n".encode() + np.asarray(xyz, "<f4").tobytes())
    return path


def invoke(args):
    return CliRunner().invoke(main, ["-q", *[str(a) for a in args]])


def refused(args, code: int, *needles: str) -> str:
    return one_line(CliRunner().invoke(main, ["-q", *[str(a) for a in args]]), code, *needles)


def batch(seq: Path, out: Path, *extra) -> list:
    return ["batch", seq.parent / "linear.yaml", "--dataset", seq, "--sampler", "dataset", "--no-meshes",
            "--out", out, *extra]


# -- point-map files ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name, text, needle", [
    ("huge.ply", f"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\n{XYZ}end_header\n"
                 + "\0" * 36, "declares 1000000000000 vertices, at least 12000000000000 bytes of binary_little_endian "
                              "data, but 36 bytes follow the header"),
    ("huge-ascii.ply", f"ply\nformat ascii 1.0\nelement vertex 1000000000000\n{XYZ}end_header\n0 0 2\n",
     "declares 1000000000000 vertices, at least 6000000000000 bytes of ascii data, but 6 bytes"),
    ("faces.ply", f"ply\nformat ascii 1.0\nelement vertex 1\n{XYZ}element face 1000000000000\n"
                  "property list uchar int vertex_indices\nend_header\n0 0 2\n", "1000000000000 'face' elements"),
    ("word.ply", f"ply\nformat ascii 1.0\nelement vertex 1e9\n{XYZ}end_header\n0 0 2\n",
     "element vertex has count '1e9', expected a whole number"),  # was read as 1 vertex
    ("huge.pcd", "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1000000000000\n"
                 "HEIGHT 1\nPOINTS 1000000000000\nDATA binary\n" + "\0" * 12,
     "truncated or malformed PCD: its header declares 1000000000000 points"),
    ("cut.pts", "3\n0 0 2\n1 1 2\n", "truncated .pts point cloud: its first line declares 3 points, 2 row(s) follow"),
    ("nocount.pts", "0 0 2\n1 1 2\n", "its first line must be the point count, got '0 0 2'"),
])
def test_a_header_claiming_more_than_the_file_holds_is_refused_before_allocating(tmp_path, name, text, needle):
    """Open3D resized its arrays to the declared count first: 2e9 vertices were std::bad_alloc (an 'out of memory'
    exit, or the OOM killer with overcommit); the cut .pts came back with a third point of uninitialised memory."""
    path = tmp_path / name
    path.write_bytes(text.encode())
    with pytest.raises(DataError, match=None) as err:
        read_point_map(path)
    assert str(err.value).startswith(f"{path}: ") and needle in str(err.value), str(err.value)


def test_a_huge_vertex_claim_on_the_command_line_is_one_line_and_no_output(seq, tmp_path):
    bad = _ply(tmp_path / "claim.ply", np.zeros((2, 3)), count=2_000_000_000)
    refused(batch(seq, tmp_path / "out", "--sparse-map", bad, "--poses", seq / "groundtruth.txt"), 1,
            f"{bad}: truncated or malformed PLY: its header declares 2000000000 vertices")
    assert not (tmp_path / "out").exists()


def test_nan_points_are_dropped_with_a_warning_and_an_all_nan_map_is_refused(tmp_path, caplog):
    """A map with one NaN point (an organised cloud's invalid pixel) was refused whole; now noisy input is input."""
    xyz = np.array([[0.0, 0.0, 2.0], [np.nan, 0.0, 2.0], [1.0, np.inf, 2.0], [0.5, 0.5, 2.0]])
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        got = read_point_map(_ply(tmp_path / "some.ply", xyz))
    assert got.tolist() == [[0.0, 0.0, 2.0], [0.5, 0.5, 2.0]]
    assert "some.ply: 2 of 4 point(s) with NaN or infinite coordinates dropped" in caplog.text
    with pytest.raises(DataError, match=r"all.ply: all 2 point\(s\) have NaN or infinite coordinates"):
        read_point_map(_ply(tmp_path / "all.ply", xyz[1:3]))


def test_a_folder_as_the_map_is_named_a_folder(tmp_path):
    (tmp_path / "x.ply").mkdir()
    with pytest.raises(DataError, match=r"x.ply: the point map is a folder, not a file"):  # was "not found"
        read_point_map(tmp_path / "x.ply")


# -- trajectories ------------------------------------------------------------------------------------------------
def test_an_empty_poses_or_map_is_refused_not_read_as_dataset(seq, tmp_path):
    """`--poses "$TRAJ"` with TRAJ unset ran with the sequence's own poses, rc 0; '--poses " "' said ': not found';
    `--sparse-map ""` said '.: the point map is a folder'."""
    refused(batch(seq, tmp_path / "out", "--sparse-map", "", "--poses", seq / "groundtruth.txt"), 2,
            "--sparse-map: empty path")
    for blank in ("", " "):
        for command in ("batch", "fuse"):
            args = batch(seq, tmp_path / "out", "--sparse-map", seq.parent / "map.ply", "--poses", blank)
            if command == "fuse":
                args = ["fuse", seq.parent / "linear.yaml", "--dataset", seq, "--sampler", "dataset",
                        "--sparse-map", seq.parent / "map.ply", "--poses", blank, "--out", tmp_path / "out"]
            refused(args, 2, "--poses: empty path")
    refused(batch(seq, tmp_path / "out", "--sparse-map", seq.parent / "map.ply", "--poses", seq / "groundtruth.txt",
                  "--scale-from", "poses", " "), 2, "--scale-from: expected 'gt' or 'poses FILE'")
    assert not (tmp_path / "out").exists()


def test_unreadable_trajectory_text_names_the_file_and_line(seq, tmp_path):
    huge = tmp_path / "huge.json"  # was 'internal error (ValueError: Exceeds the limit (4300 digits) ...)'
    huge.write_text('{"parameters": [{"extrinsic": [' + "1" * 5000 + ",0,0,0,0,1,0,0,0,0,1,0,0,0,0,1]}]}")
    latin = tmp_path / "latin.txt"  # was 'cannot read trajectory file (UnicodeDecodeError)'
    latin.write_bytes(b"100.0 0 0 0 0 0 0 1\n# caf\xe9\n100.1 0.05 0 0 0 0 0 1\n")
    for path, needle in ((huge, f"{huge}: holds a number too long to read"),
                         (latin, f"{latin}:2: trajectory file is not UTF-8 text (byte 25")):
        refused(batch(seq, tmp_path / "out", "--sparse-map", seq.parent / "map.ply", "--poses", path), 1, needle)
    assert not (tmp_path / "out").exists()


# -- visibility ----------------------------------------------------------------------------------------------------
def test_a_map_behind_every_camera_is_refused_before_any_work(seq, tmp_path):
    """Every frame failed with 'the sparse input of rgb/....png holds no samples' (naming the image, not the map);
    with --scale-from gt it was '--scale-from gt: SEQ has no ground-truth depth', a sequence that has it."""
    behind = _ply(tmp_path / "behind.ply", [[0.0, 0.0, -2.0], [0.3, 0.1, -1.0], [0.0, 0.0, 0.0]])
    for extra in ([], ["--scale-from", "gt"]):
        refused(batch(seq, tmp_path / "out", "--sparse-map", behind, "--poses", seq / "groundtruth.txt", *extra), 1,
                f"{behind}: none of its 3 points lies in front of any of the 3 camera(s) posed by "
                f"{seq / 'groundtruth.txt'}", "world-to-camera")
    assert not (tmp_path / "out").exists()


def test_a_frame_that_sees_no_map_point_fails_with_the_reason(seq, tmp_path):
    """One point in front of every camera but inside only the first frame's image: the other frames fail, and
    failures.csv says which map and pose, not that the frame's RGB image 'holds no samples'."""
    import csv

    corner = _ply(tmp_path / "corner.ply", [[-1.04, -0.75, 2.0]] * 5)
    result = invoke(batch(seq, tmp_path / "out", "--sparse-map", corner, "--poses", seq / "groundtruth.txt"))
    assert result.exit_code == 1 and "2 of 3 frames failed" in result.stderr, result.output
    rows = list(csv.DictReader((tmp_path / "out" / "failures.csv").read_text().splitlines()))
    assert [r["frame"] for r in rows] == ["100.100000", "100.200000"]
    assert (f"{corner} from frame 100.100000 (0 of its 5 points inside the 48x36 image, 5 in front of the camera: "
            f"check the frame's pose) holds no samples") in rows[0]["reason"]


def test_a_large_splat_radius_is_exact_and_fast():
    """At --splat-radius 64 the z-buffer looped over the disc's 13,000 offsets per point: 55 s for 200k points."""
    rng = np.random.default_rng(0)
    n, shape = 400, (30, 40)
    u, v, z = rng.uniform(-3, 43, n), rng.uniform(-3, 33, n), rng.uniform(1, 3, n)
    for r in (0, 3, 9):  # the per-point route (few points) and the row-filter route (a large disc) agree exactly
        ref = np.full(shape, np.inf)
        for ui, vi, zi in zip(np.rint(u).astype(int), np.rint(v).astype(int), z, strict=True):
            if 0 <= ui < shape[1] and 0 <= vi < shape[0]:
                yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
                disc = (xx - ui) ** 2 + (yy - vi) ** 2 <= r * r + r
                ref[disc] = np.minimum(ref[disc], zi)
        assert np.array_equal(zbuffer(u, v, z, shape, r), ref), r
    m = 200_000
    t = time.perf_counter()
    buf = zbuffer(rng.uniform(0, 304, m), rng.uniform(0, 228, m), rng.uniform(1, 3, m), (228, 304), 64)
    assert time.perf_counter() - t < 10 and np.isfinite(buf).all()


# -- scale ---------------------------------------------------------------------------------------------------------
def test_scale_from_a_straight_path_keeps_the_metric_world(seq, tmp_path):
    """The cameras move along a line: Umeyama's rotation about it is free, and the map and poses came out rolled
    about that line in a world that was not the metric trajectory's (the samples were right, the world was not)."""
    from scipy.spatial.transform import Rotation

    from depthkit.datasets import open_dataset
    from depthkit.datasets.pointmap import with_point_map
    from depthkit.poses import Trajectory, read_tum, write_tum
    from depthkit.scale import ScaleSpec

    gt = read_tum(seq / "groundtruth.txt")
    world = np.eye(4)
    world[:3, :3] = Rotation.from_rotvec([0.4, 1.1, -0.7]).as_matrix()
    world[:3, 3] = [1.0, 2.0, 3.0]
    metric = np.array([world @ np.diag([2.0, 2.0, 2.0, 1.0]) @ p @ np.diag([0.5, 0.5, 0.5, 1.0]) for p in gt.poses])
    write_tum(tmp_path / "metric.txt", Trajectory(metric, gt.timestamps))
    ds = with_point_map(open_dataset(seq), seq.parent / "map.ply", seq / "groundtruth.txt",
                        ScaleSpec.parse(None, ["poses", str(tmp_path / "metric.txt")]))
    assert ds.meta["scale"]["factor"] == pytest.approx(2.0, rel=1e-5)
    assert ds.meta["scale"]["rotation"].startswith("camera orientations")
    for sample, want in zip(ds, metric, strict=True):
        np.testing.assert_allclose(sample.pose, want, atol=1e-5)
    plain = with_point_map(open_dataset(seq), seq.parent / "map.ply", seq / "groundtruth.txt")
    np.testing.assert_allclose(ds[1].sparse, plain[1].sparse * 2.0, rtol=1e-5)


def test_scale_from_poses_with_a_still_model_trajectory_names_it(seq, tmp_path):
    still = tmp_path / "still.txt"  # was 'scale: the model's camera centres all coincide' (no file, no way out)
    still.write_text("".join(f"{100 + 0.1 * i:.6f} 0 0 0 0 0 0 1\n" for i in range(3)))
    refused(batch(seq, tmp_path / "out", "--sparse-map", seq.parent / "map.ply", "--poses", still, "--scale-from",
                  "poses", seq / "groundtruth.txt"), 1,
            f"the model's camera centres at the 3 frames matched to {seq / 'groundtruth.txt'} all coincide",
            "--scale S")
    assert not (tmp_path / "out").exists()


def test_a_trajectory_in_millimetres_beside_a_map_in_metres_is_refused_before_any_work(seq, tmp_path):
    """Every frame but the first failed on its own ("... 0 of its N points inside the image ...: check the frame's
    pose"): the poses' positions were in millimetres, the map in metres. Refused up front, naming the map, the
    trajectory and the likely unit."""
    rows = [line.split() for line in (seq / "groundtruth.txt").read_text().splitlines()
            if line.strip() and not line.startswith("#")]
    mm = tmp_path / "mm.txt"
    mm.write_text("".join(f"{r[0]} {float(r[1]) * 1000} {float(r[2]) * 1000} {float(r[3]) * 1000} "
                          f"{' '.join(r[4:])}\n" for r in rows))
    refused(batch(seq, tmp_path / "out", "--sparse-map", seq.parent / "map.ply", "--poses", mm), 1,
            f"{seq.parent / 'map.ply'}: the cameras posed by {mm} are a median", "are its positions in millimetres")
    assert not (tmp_path / "out").exists()
    assert invoke(batch(seq, tmp_path / "ok", "--sparse-map", seq.parent / "map.ply", "--poses",
                        seq / "groundtruth.txt")).exit_code == 0
