"""Hostile sequence and map workflows (round 42): `fuse`, `evaluate`/`batch` on datasets whose frames differ, in
process (CliRunner) with real runs, no mocks. Each case was a defect before (the docstring of each test says how);
a refusal is one line naming the option or file and what was expected, no --out is left and the inputs are
unchanged.

- `--sampler lidar --elevation` on a dataset whose frames have their own cameras (intrinsics.json `frames`): only
  the first frame's camera was checked, so a first frame of another camera refused the whole dataset while a
  later camera the beams miss let its frames fail one by one ("the LiDAR hits no valid ground-truth pixel", which
  blamed the ground truth); every distinct camera is now checked before any work, and a frame that still meets
  it (the Python API) says the span misses its view; a COLMAP model's cameras (one per image, as sfm makes of a
  photo folder) are read from the model, no frame loaded;
- `fuse --sampler lidar --elevation 30,40`: fuse ran no such check; every frame failed after the work, exit 1;
  now refused up front, exit 2, as batch/evaluate;
- `fuse --poses` with positions in millimetres (cameras 50 m apart, depth 2 m): "the fused scene is empty: no
  surface was seen in 2 of the 3 fused frames within --depth-max 3 m ..." pointed at --depth-max and the viewing
  angle; when no two cameras lie within twice --depth-max the line now says so and asks whether the poses are
  metres; and when the fused frames' median depth lies beyond --depth-max (a COLMAP model fused in model
  units: depths ~125 at --depth-max 3) it gives that median;
- `evaluate`/`fuse --sparse-map MAP` without `--sampler dataset` drew 200 random ground-truth samples per frame,
  the map's points unused without a word (`batch --samples N` too); a map's points are now the samples by
  default (`--samples N` keeps at most N), and a `--sampler` that draws from the ground truth is refused;
- `evaluate --dataset MODEL --sampler dataset` with a COLMAP model in model units (SfM depths ~100 times the metric
  ground truth): scored without a word (MAE 129 m, delta1 0 on TUM fr1/rpy); a warning now says the depths are
  not metres and names --scale-from gt, --scale, --scale-from poses (batch too; none when the units fit);
- rgb.txt listing one time stamp twice: a repeated line warned "1 of 4 RGB frames have no depth within 20 ms and
  are skipped" (of a frame that had its depth); the same stamp with another file kept one of the two under that
  warning. A repeated line is now one frame, two files at one stamp are refused naming both (`sfm` of the
  sequence too: it refused a repeated line as two files to rename, and took two files at one stamp);
- a point cloud (the SLAM map) given as --dataset: the line listed the eight dataset layouts; it now says it is a
  point cloud and shows `--dataset SEQUENCE --sparse-map MAP --poses TRAJECTORY`;
- `view` of a COLMAP model (what `depthkit sfm` writes) or of a half-written sfm folder: "not a depthkit output
  folder (expected objects/*.ply, ...)"; it now names the model and the fuse to run, or the sfm --resume;
- `sfm --resume` after an input image was replaced or edited: the resumed phases used the features of the old
  image without a word (the run's state held only the images' names and paths); each image's size and
  modification time are now kept, and a changed one is named;
- (a guard, fine before) `evaluate` where every frame fails removes only an --out it created: a folder the user
  made (empty, or theirs with --overwrite) or an earlier run stays as it was;
- `fuse` of a COLMAP model without a scale whose scene is empty said "--depth-max 0.5 m (at --voxel 0.01 m)": those
  are model units there, and the line says so.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cli_frames import digest, invoke, refused
from cli_result import one_line
from tiny_inputs import write_gradient_frames, write_sequence

from depthkit.io.images import write_png


# -- (1) the LiDAR view check, one camera per frame ---------------------------------------------------------------
def _frames_with_a_camera(tmp_path: Path, odd: str) -> Path:
    """Three gradient frames; frame `odd` has its own camera, its principal point on the top row (1.4 degrees up)."""
    ds = write_gradient_frames(tmp_path / "ds", 3)
    meta = json.loads((ds / "intrinsics.json").read_text())
    meta["frames"] = {odd: {**{k: meta[k] for k in ("fx", "fy", "cx", "width", "height")}, "cy": 0.5}}
    (ds / "intrinsics.json").write_text(json.dumps(meta))
    return ds


@pytest.mark.parametrize("command", ["batch", "evaluate"])
@pytest.mark.parametrize("odd", ["0000", "0002"])
def test_every_camera_of_a_dataset_is_checked_for_the_lidar_elevations(tmp_path, command, odd):
    """Frame 0002's camera: was exit 1, its frame failed after the run with "hits no valid ground-truth pixel".
    Frame 0000's: was refused naming frame 0000 (as now), but only because it came first."""
    ds = _frames_with_a_camera(tmp_path, odd)
    extra = ["--no-meshes"] if command == "batch" else []
    refused(tmp_path, ds, 2, [command, tmp_path / "linear.yaml", "--dataset", ds, *extra, "--out", tmp_path / "out",
                              "--sampler", "lidar", "--elevation", "5,10"],
            "--elevation 5,10: no LiDAR beam falls on the image", f"the camera of frame {odd} of {ds}",
            "sees (-41.2..1.4 degrees")


def test_elevations_every_camera_sees_run_on_all_frames(tmp_path):
    ds = _frames_with_a_camera(tmp_path, "0001")
    result = invoke(tmp_path, "evaluate", tmp_path / "linear.yaml", "--dataset", ds, "--sampler", "lidar",
                    "--elevation", "-20,0", "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["frames"] == 3 and summary["failed"] == []


def test_a_frame_whose_view_the_beams_miss_says_so_not_ground_truth():
    """The Python API (no pre-check): was "the 64-beam LiDAR hits no valid ground-truth pixel" on all-valid depth."""
    from depthkit.camera import Intrinsics
    from depthkit.errors import DataError
    from depthkit.sampling import sample_lidar

    k = Intrinsics(fx=40.0, fy=40.0, cx=23.5, cy=0.5, width=48, height=36)
    with pytest.raises(DataError, match=r"--elevation 5,10: no LiDAR beam falls on the image: the span lies outside"):
        sample_lidar(np.ones((36, 48), np.float32), k, elevation=(5.0, 10.0))


def test_fuse_refuses_lidar_elevations_its_camera_never_sees_before_any_work(tmp_path):
    """Was exit 1 after completing every frame: "fuse: no frame could be fused (3 skipped: ... hits no valid
    ground-truth pixel)"."""
    seq, _ = write_sequence(tmp_path)
    refused(tmp_path, seq, 2, ["fuse", tmp_path / "linear.yaml", "--dataset", seq, "--out", tmp_path / "out",
                               "--sampler", "lidar", "--elevation", "30,40"],
            "--elevation 30,40: no LiDAR beam falls on the image", "the camera of frame 100.000000")


# -- (2) evaluate where every frame fails: only an --out it created goes ------------------------------------------
@pytest.mark.parametrize("state", ["absent", "nested", "empty", "earlier-run", "users-overwrite"])
def test_an_evaluate_where_no_frame_succeeds_leaves_a_folder_it_did_not_create(tmp_path, state):
    ds = write_gradient_frames(tmp_path / "ds", 2)
    for image in (ds / "rgb").iterdir():
        write_png(image, np.full((36, 48, 3), 128, np.uint8))  # flat grey: no FAST corner, every frame fails
    out = tmp_path / ("a/b/out" if state == "nested" else "out")
    extra: list[str] = []
    if state == "empty":
        out.mkdir()
    elif state == "users-overwrite":
        out.mkdir()
        (out / "notes.txt").write_text("mine\n")
        extra = ["--overwrite"]
    elif state == "earlier-run":
        good = write_gradient_frames(tmp_path / "good", 2)
        done = invoke(tmp_path, "evaluate", tmp_path / "linear.yaml", "--dataset", good, "--out", out)
        assert done.exit_code == 0, done.output
    before, inputs = digest(out) if out.is_dir() else None, digest(ds)
    one_line(invoke(tmp_path, "evaluate", tmp_path / "linear.yaml", "--dataset", ds, "--sampler", "keypoints",
                    "--out", out, *extra), 1, "evaluate: no frame succeeded (2 failed")
    assert digest(ds) == inputs
    if before is None:
        assert not out.exists() and not (tmp_path / "a").exists()
    else:
        assert out.is_dir() and digest(out) == before


# -- (3) a trajectory in millimetres -----------------------------------------------------------------------------
def test_a_trajectory_in_millimetres_is_named_as_the_likely_reason_of_an_empty_scene(tmp_path):
    """Was only "the fused scene is empty: no surface was seen in 2 of the 3 fused frames within --depth-max 3 m
    ...", which pointed at --depth-max and the viewing angle, not at cameras 50 m apart."""
    seq, _ = write_sequence(tmp_path)
    mm = tmp_path / "mm.txt"
    mm.write_text("".join(f"{100 + 0.1 * i:.6f} {50.0 * i} 0 0 0 0 0 1\n" for i in range(3)))
    refused(tmp_path, seq, 1, ["fuse", tmp_path / "linear.yaml", "--dataset", seq, "--poses", mm, "--no-objects",
                               "--out", tmp_path / "out"],
            "the fused scene is empty", "the cameras are at least 50 m apart, more than twice --depth-max",
            "are the poses' positions in metres")


# -- (4) --sparse-map with a sampler that draws from the ground truth ---------------------------------------------
def _map(tmp_path: Path) -> tuple[Path, Path]:
    import open3d as o3d

    seq, xyz = write_sequence(tmp_path / "data")
    ply = tmp_path / "data" / "map.ply"
    o3d.io.write_point_cloud(str(ply), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz)))
    return seq, ply


@pytest.mark.parametrize("command", ["evaluate", "fuse"])
def test_a_sparse_map_gives_the_samples_without_sampler_dataset(tmp_path, command):
    """Was 200 random ground-truth samples per frame, the map's points unused without a word (fuse took only its
    poses; evaluate nothing at all from it)."""
    seq, ply = _map(tmp_path)
    extra = ["--no-objects"] if command == "fuse" else []
    result = invoke(tmp_path, command, tmp_path / "linear.yaml", "--dataset", seq, "--sparse-map", ply, *extra,
                    "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    config = json.loads((tmp_path / "out" / "manifest.json").read_text())["config"]
    assert config["sampling"]["sampler"] == "dataset" and config["sampling"]["samples"] is None


@pytest.mark.parametrize("command", ["batch", "evaluate", "fuse"])
def test_a_sparse_map_with_a_sampler_that_ignores_it_is_refused(tmp_path, command):
    """Was exit 0 with random ground-truth samples, the map's points unused."""
    seq, ply = _map(tmp_path)
    refused(tmp_path, tmp_path / "data", 2, [command, tmp_path / "linear.yaml", "--dataset", seq, "--sparse-map", ply,
                                             "--sampler", "random", "--out", tmp_path / "out"],
            "--sampler random: draws the samples from the ground truth, so the points of --sparse-map would go unused")


def test_samples_alone_with_a_sparse_map_keeps_at_most_that_many_map_points(tmp_path):
    """`batch --sparse-map MAP --samples 20` drew 20 random ground-truth samples; now at most 20 of the map's."""
    seq, ply = _map(tmp_path)
    result = invoke(tmp_path, "batch", tmp_path / "linear.yaml", "--dataset", seq, "--sparse-map", ply, "--samples",
                    "20", "--no-meshes", "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    config = json.loads((tmp_path / "out" / "manifest.json").read_text())["config"]
    assert config["sampling"]["sampler"] == "dataset" and config["sampling"]["samples"] == 20


# -- (5) a COLMAP model in model units scored against metric ground truth -----------------------------------------
@pytest.mark.parametrize("scale, warned", [([], True), (["--scale", "0.01"], False), (["--scale-from", "gt"], False)])
def test_evaluate_warns_when_model_units_are_not_the_ground_truths_metres(tmp_path, caplog, scale, warned):
    """Was exit 0 without a word, scoring depths of 2-3 model units against 2-3 cm of ground truth (delta1 0)."""
    from colmap_frame import H, W, write_two_image_model

    root = tmp_path / "model"
    root.mkdir()
    write_two_image_model(root)
    (root / "depth").mkdir()
    for i in range(2):  # the scene 100 times smaller than the model says: the model's unit is a centimetre
        np.save(root / "depth" / f"f{i}.npy", np.full((H, W), 0.025, np.float32))
    with caplog.at_level("WARNING", logger="depthkit"):
        result = invoke(tmp_path, "evaluate", tmp_path / "linear.yaml", "--dataset", root, "--sampler", "dataset",
                        *scale, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    said = [r.getMessage() for r in caplog.records if "model units (no --scale)" in r.getMessage()]
    if warned:
        assert len(said) == 1 and "the samples of frame f0 are a median" in said[0] and "--scale-from gt" in said[0]
    else:
        assert not said


# -- (6) a time stamp repeated in rgb.txt -------------------------------------------------------------------------
def test_an_rgb_line_repeated_is_one_frame_and_one_stamp_with_two_files_is_refused(tmp_path, caplog):
    """A repeated line warned "1 of 4 RGB frames have no depth within 20 ms and are skipped" (its depth was taken by
    the first copy); one stamp with two files kept one of them, under the same wrong warning."""
    seq, _ = write_sequence(tmp_path)
    lines = (seq / "rgb.txt").read_text().splitlines()
    (seq / "rgb.txt").write_text("\n".join([*lines, lines[1]]) + "\n")
    from depthkit.datasets import open_dataset

    with caplog.at_level("WARNING", logger="depthkit"):
        assert open_dataset(seq).names == ["100.000000", "100.100000", "100.200000"]
    assert not [r for r in caplog.records if "no depth" in r.getMessage()]
    (seq / "rgb" / "other.png").write_bytes((seq / "rgb" / "100.100000.png").read_bytes())
    (seq / "rgb.txt").write_text("\n".join([*lines, "100.100000 rgb/other.png"]) + "\n")
    refused(tmp_path, seq, 1, ["fuse", tmp_path / "linear.yaml", "--dataset", seq, "--out", tmp_path / "out"],
            f"{seq / 'rgb.txt'}: time stamp 100.100000 is listed twice, with 100.100000.png and other.png")


def test_an_empty_scene_of_depths_beyond_depth_max_gives_their_median(tmp_path):
    """A sequence fused at --depth-max 0.5 (its depths 1.5-2 m; a COLMAP model in model units is the common case):
    the line named --depth-max but not that every depth lay beyond it."""
    seq, _ = write_sequence(tmp_path)
    refused(tmp_path, seq, 1, ["fuse", tmp_path / "linear.yaml", "--dataset", seq, "--depth-max", "0.5", "--no-objects",
                               "--out", tmp_path / "out"],
            "the fused scene is empty", "the fused frames' depths have a median of 2, beyond --depth-max 0.5 (raise "
            "--depth-max; a sparse model without --scale or --scale-from is in model units)")


# -- (7) a SLAM map given as the dataset --------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["batch", "evaluate", "fuse"])
def test_a_point_cloud_as_the_dataset_points_at_sparse_map(tmp_path, command):
    """Was "not a dataset: expected a folder (rgb.txt + depth.txt ... a COLMAP model) or one .h5 file": the list of
    eight layouts, none of them what the user had."""
    seq, ply = _map(tmp_path)
    refused(tmp_path, tmp_path / "data", 1, [command, tmp_path / "linear.yaml", "--dataset", ply,
                                             "--out", tmp_path / "out"],
            f"{ply}: not a dataset but a point cloud", "--dataset SEQUENCE --sparse-map map.ply --poses TRAJECTORY")


# -- (8) view of a COLMAP model, or of a half-written sfm folder --------------------------------------------------
@pytest.mark.parametrize("where", ["root", "sparse/0", "half-written"])
def test_view_of_an_sfm_folder_says_what_it_is_and_what_to_run(tmp_path, where):
    """Was "not a depthkit output folder (expected objects/*.ply, or depth.npy, rgb.png and intrinsics.json)" of the
    folder depthkit sfm wrote."""
    from colmap_frame import write_two_image_model

    root = tmp_path / "model"
    root.mkdir()
    if where == "half-written":
        (root / "images").mkdir()
        (root / "depthkit-sfm.json").write_text('{"phase": "extract"}')
        needles = [f"{root}: a depthkit sfm run that has written no model yet", f"--out {root} --resume"]
    else:
        write_two_image_model(root)
        needles = ["a COLMAP model (as depthkit sfm writes)", "depthkit fuse PIPELINE --dataset MODEL"]
    target = root if where != "sparse/0" else root / "sparse" / "0"
    before = digest(root)
    one_line(invoke(tmp_path, "view", "--no-window", target), 2, *needles)
    assert digest(root) == before


# -- (9) sfm --resume after an image changed ----------------------------------------------------------------------
def test_sfm_resume_refuses_an_image_changed_since_the_run_started(tmp_path, tum_dir):
    """Was exit 0: the resumed phases used the features extracted from the old image, without a word."""
    import cv2

    from depthkit.colmap_model import require_pycolmap

    require_pycolmap("the test")
    images = tmp_path / "imgs"
    images.mkdir()
    for i, path in enumerate(sorted((tum_dir / "rgb").glob("*.png"))[60:69:3]):
        small = cv2.resize(cv2.imread(str(path)), (320, 240), interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(images / f"{i}.png"), small)
    model = tmp_path / "model"
    done = invoke(tmp_path, "sfm", images, "--out", model)
    assert done.exit_code == 0, done.output
    state = json.loads((model / "depthkit-sfm.json").read_text())
    state["phase"] = "match"  # as a run stopped while mapping leaves it
    state.pop("report")
    (model / "depthkit-sfm.json").write_text(json.dumps(state))
    (images / "1.png").write_bytes((images / "2.png").read_bytes())  # replaced between the stop and --resume
    before = digest(model)
    one_line(invoke(tmp_path, "sfm", images, "--out", model, "--resume"), 2,
             f"--resume: {images / '1.png'} changed since {model} was started (its size or modification time)",
             "use --overwrite to start again")
    assert digest(model) == before


def test_a_colmap_models_second_camera_is_checked_for_the_lidar_elevations(tmp_path):
    """A model with a camera per image (as sfm makes of a photo folder): only image 1's camera was checked, and image
    2's frame failed after the run ("hits no valid ground-truth pixel")."""
    from colmap_frame import XYZ, F, H, W

    from depthkit.colmap_model import CameraInfo, ImageInfo, write_text_model

    root = tmp_path / "model"
    (root / "images").mkdir(parents=True)
    (root / "depth").mkdir()
    cams = [CameraInfo(1, "PINHOLE", W, H, (F, F, W / 2, H / 2)), CameraInfo(2, "PINHOLE", W, H, (F, F, W / 2, 1.0))]
    images, observations = [], []
    for i, cam in enumerate(cams):
        w2c = np.eye(4)
        w2c[0, 3] = -0.1 * i
        at = XYZ + w2c[:3, 3]
        uv = F * at[:, :2] / at[:, 2:] + [cam.params[2], cam.params[3]]
        observations.append(np.column_stack([uv, np.arange(len(XYZ))]))
        images.append(ImageInfo(i + 1, f"f{i}.png", cam.id, w2c))
        write_png(root / "images" / f"f{i}.png", np.full((H, W, 3), 90, np.uint8))
        np.save(root / "depth" / f"f{i}.npy", np.full((H, W), 2.0, np.float32))
    write_text_model(root / "sparse" / "0", cams, images, XYZ, observations)
    refused(tmp_path, root, 2, ["evaluate", tmp_path / "linear.yaml", "--dataset", root, "--sampler", "lidar",
                                "--elevation", "5,10", "--out", tmp_path / "out"],
            "--elevation 5,10: no LiDAR beam falls on the image", f"the camera of frame f1 of {root}")


def test_sfm_reads_rgb_txt_as_open_tum_does(tmp_path):
    """A repeated rgb.txt line was refused as "X and X: both would be the image ...; rename one of them" (one file);
    one stamp with two files went on to COLMAP, a sequence every other command refuses."""
    from depthkit.sfm import list_source

    seq, _ = write_sequence(tmp_path)
    lines = (seq / "rgb.txt").read_text().splitlines()
    (seq / "rgb.txt").write_text("\n".join([*lines, lines[1]]) + "\n")
    assert [im.name for im in list_source(seq).images] == ["100.000000.png", "100.100000.png", "100.200000.png"]
    (seq / "rgb" / "other.png").write_bytes((seq / "rgb" / "100.100000.png").read_bytes())
    (seq / "rgb.txt").write_text("\n".join([*lines, "100.100000 rgb/other.png"]) + "\n")
    refused(tmp_path, seq, 1, ["sfm", seq, "--out", tmp_path / "out"],
            f"{seq / 'rgb.txt'}: time stamp 100.100000 is listed twice, with 100.100000.png and other.png")


def test_an_empty_scene_of_a_model_in_model_units_says_model_units(tmp_path):
    """The empty-scene line said "--depth-max 0.5 m (at --voxel 0.01 m)" of a COLMAP model fused without a scale,
    whose --depth-max and --voxel are in model units; a metric sequence keeps its metres (test above)."""
    from colmap_frame import write_two_image_model

    root = tmp_path / "model"
    root.mkdir()
    write_two_image_model(root)
    line = refused(tmp_path, root, 1, ["fuse", tmp_path / "linear.yaml", "--dataset", root, "--sampler", "dataset",
                                       "--depth-max", "0.5", "--no-objects", "--out", tmp_path / "out"],
                   "the fused scene is empty")
    assert "--depth-max 0.5 model units" in line and "--voxel 0.01 model units" in line and " m)" not in line, line
