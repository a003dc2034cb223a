"""Items left from round 43, each a defect before (round 44).

- `depthkit view CLOUD.ply --save P` of a 5 M-point cloud took 3.9 GB and 52 s (every point became a triangle of
  the software preview); a cloud of more than `PREVIEW_MAX_POINTS` is drawn from every k-th point (the file's
  order), 0.98 GB and 19 s there, and the line says "1 geometry" (it said "1 geometries");
- `--target-faces 1` (quadric collapse with the boundary kept) stopped at hundreds of faces per object without a
  word; one warning says how many meshes kept more faces than asked, and the most;
- under `python -OO` (PYTHONOPTIMIZE=2) every plugin's description was blank in `depthkit plugins` and
  `plugins show` (the class `__doc__` is None there); it is read from the plugin's source file then;
- `depthkit.fuse(..., progress=True)` (and every other progress line, a stage line, `sfm`'s phases, `train`'s
  epochs) with `sys.stderr = None` (pythonw, an embedding host): `print(..., file=sys.stderr)` is a print to
  stdout there, so the lines landed in the caller's stdout; they go nowhere now (`depthkit.progress.eprint`);
- `--color-max 1e300` was taken (exit 0) and painted every depth map one colour; over 1e6 m (1000 km) is refused
  in one line, as under 1 µm was;
- a frame folder's `sparse/*.csv` in millimetres (a point list is metres): the frame failed at depth.png, "1728
  pixel(s) up to 2085.000 m do not fit a uint16 PNG at scale 1000; pass --depth-png-scale 31.4 or less", an option
  that was not to blame; the samples get the depth files' 1000 m limit, and the frame fails naming the CSV, the
  pixel and that a point list is metres (a sampler drawing from the ground truth still runs the frame);
- (a regression of this round's pool logging, found in review) a caller's `warnings` filter on a warning class of
  its own `__main__` (a notebook's, a script's), then `fuse(..., jobs=2)` or `batch --jobs 2` through the API: the
  driver sent its filters to the workers by pickle, the class did not unpickle there, and the pool died while
  starting ("--jobs: a worker process died while starting"); the filters go by category name now, and one of a
  class the worker cannot import stays in the driver.
"""
from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
from click.testing import CliRunner
from tiny_inputs import write_sequence

import depthkit
import depthkit.viewer as viewer
from depthkit.camera import Intrinsics
from depthkit.cli.main import main
from depthkit.frame import Frame
from depthkit.io.outputs import simplify_final_meshes
from depthkit.render import grid_mesh


def _cloud(n: int) -> o3d.geometry.PointCloud:
    rng = np.random.default_rng(0)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.uniform(-1, 1, (n, 3)) + [0, 0, 3]))
    cloud.colors = o3d.utility.Vector3dVector(rng.uniform(0, 1, (n, 3)))
    return cloud


def test_preview_points_takes_every_kth_point_of_a_large_cloud():
    cloud = _cloud(2500)
    few = viewer.preview_points(cloud, limit=1000)
    assert len(few.points) == 834  # every 3rd
    np.testing.assert_array_equal(np.asarray(few.points)[:3], np.asarray(cloud.points)[[0, 3, 6]])
    assert viewer.preview_points(cloud, limit=2500) is cloud


def test_view_of_a_cloud_over_the_limit_draws_a_subsample(tmp_path, monkeypatch):
    path = tmp_path / "cloud.ply"
    o3d.io.write_point_cloud(str(path), _cloud(3000))
    before = path.read_bytes()
    monkeypatch.setattr(viewer, "PREVIEW_MAX_POINTS", 500)
    drawn: list[int] = []
    original = viewer.points_as_mesh
    monkeypatch.setattr(viewer, "points_as_mesh", lambda c: (drawn.append(len(c.points)), original(c))[1])
    result = CliRunner().invoke(main, ["view", str(path), "--save", str(tmp_path / "p.png")])
    assert result.exit_code == 0, result.output
    assert drawn == [500] and "drew 1 geometry into" in result.stderr
    png = o3d.io.read_image(str(tmp_path / "p.png"))
    assert np.asarray(png).min() < 255  # points drawn
    assert path.read_bytes() == before


def test_target_faces_below_what_the_outline_allows_is_said(caplog):
    h, w = 36, 48
    depth = np.full((h, w), 2.0) + np.linspace(0, 0.5, w)[None, :]
    rgb = np.full((h, w, 3), 128, np.uint8)
    k = Intrinsics(fx=50.0, fy=50.0, cx=w / 2, cy=h / 2, width=w, height=h)
    sparse = np.zeros((h, w), np.float32)
    sparse[::6, ::6] = depth[::6, ::6]
    frame = Frame(rgb=rgb, sparse=sparse, intrinsics=k)
    frame.meshes = {1: grid_mesh(depth, rgb, k), 2: grid_mesh(depth, rgb, k)}
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        report = simplify_final_meshes(frame, {"target_faces": 1})
    kept = [r["faces_after"] for r in report["objects"].values()]
    assert min(kept) > 1
    lines = [r.getMessage() for r in caplog.records if "--target-faces" in r.getMessage()]
    assert len(lines) == 1 and "2 of 2 mesh(es) kept more faces" in lines[0] and f"up to {max(kept)}" in lines[0]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        simplify_final_meshes(frame, {"target_faces": 10_000})  # more than they have: nothing to say
    assert not [r for r in caplog.records if "--target-faces" in r.getMessage()]


def test_plugin_help_under_python_OO():
    done = subprocess.run([sys.executable, "-OO", "-m", "depthkit.cli.main", "plugins", "show", "predict.guided"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "Edge-aware local plane fits" in done.stdout
    listing = subprocess.run([sys.executable, "-OO", "-m", "depthkit.cli.main", "plugins"], capture_output=True,
                             text=True, timeout=120)
    assert "Felzenszwalb graph segmentation" in listing.stdout


def test_fuse_progress_with_no_stderr_writes_nothing_to_stdout(tmp_path, monkeypatch, capsys):
    root, _ = write_sequence(tmp_path / "seq", 3)
    monkeypatch.setattr(sys, "stderr", None)
    result = depthkit.fuse("nyu", root, progress=True)
    monkeypatch.undo()
    assert len(result.scene.vertices) > 0
    assert capsys.readouterr().out == ""


def test_color_max_over_1000_km_is_refused(tmp_path):
    from cli_frames import refused

    samples = Path(__file__).resolve().parents[2] / "samples"
    line = refused(tmp_path, samples / "room", 2, ["run", samples / "room.yaml", "--color-max", "1e300",
                                                   "--out", tmp_path / "out"], "--color-max", "at most 1e+06 m")
    assert "1e+300" in line


def test_a_frame_folders_millimetre_csv_names_the_csv(tmp_path):
    import cv2
    from cli_frames import invoke
    from tiny_inputs import write_gradient_frames

    ds = write_gradient_frames(tmp_path / "ds", 1)
    depth = cv2.imread(str(ds / "depth" / "0000.png"), cv2.IMREAD_UNCHANGED)
    (ds / "sparse").mkdir()
    rows = [f"{u},{v},{depth[v, u]:.1f}" for v in range(2, depth.shape[0], 6) for u in range(2, depth.shape[1], 6)]
    (ds / "sparse" / "0000.csv").write_text("u,v,depth\n" + "\n".join(rows) + "\n")  # millimetres
    samples = Path(__file__).resolve().parents[2] / "samples"
    result = invoke(tmp_path, "batch", samples / "nyu.yaml", "--dataset", ds, "--out", tmp_path / "out")
    assert result.exit_code == 1
    reason = (tmp_path / "out" / "failures.csv").read_text().splitlines()[1]
    assert "sparse/0000.csv: depth" in reason and "is above 1000 m (a point list is read as metres" in reason
    assert "--depth-png-scale" not in reason
    drawn = invoke(tmp_path, "batch", samples / "nyu.yaml", "--dataset", ds, "--samples", "20", "--out",
                   tmp_path / "out2")
    assert drawn.exit_code == 0, drawn.output


def test_a_warning_filter_on_a_main_class_reaches_the_workers_without_it():
    import pickle
    import warnings

    from depthkit.runner.local import driver_logging

    mine = type("MyWarning", (UserWarning,), {"__module__": "__main__"})
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=mine)
        warnings.filterwarnings("error", category=DeprecationWarning, module="x")
        sent = pickle.dumps(driver_logging())
    child = ("import pickle, sys; from depthkit.runner.local import _filters; level, sent = "
             "pickle.loads(sys.stdin.buffer.read()); print([f[2].__name__ for f in _filters(sent)][:2])")
    done = subprocess.run([sys.executable, "-c", child], input=sent, capture_output=True, timeout=120)
    assert done.returncode == 0, done.stderr.decode()
    assert "DeprecationWarning" in done.stdout.decode() and "MyWarning" not in done.stdout.decode()
