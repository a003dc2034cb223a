"""A first-time user from photos to meshes (round 43): `sfm` on hostile photo folders, `fuse` of the model it writes,
`view` of what was written and of hostile PLY files, in process (CliRunner) or through the Python API, with real
pycolmap/Open3D and no mocks. Each case was a defect before (the docstring of each test says how); a refusal is one
line naming the option or file and what was expected, no --out is left and the inputs are unchanged.

- `sfm PHOTOS --out LINK/model` where LINK is a symbolic link to PHOTOS (or `--out x/../PHOTOS/model`): the check
  that --out lies outside the input compared the paths as written, so the model was written into the photo folder;
  it is refused now, exit 2, the links and `..` resolved;
- a photo folder whose images are partly BMP/TIFF/WebP/HEIC (or in subfolders, as a camera's day folders): those
  were skipped without a word ("mapping registered no image (phase map: 2 images, …)" of a folder of 5 photos, or
  "found 0 images" of a folder of day folders); one warning now names the files and subfolders left out, and the
  "needs at least 2 images" line names them too;
- `fuse PIPE --dataset MODEL` of a model in model units with ground truth (the default `--sampler random`, or
  keypoints/lidar) and its own poses: the depths were drawn from the metric ground truth while the poses were in
  model units, so the frames did not fit together ("the fused scene is empty: ... within --depth-max 3 model
  units", or a wrong scene where the units happened to be near metres); refused before any work, exit 2, naming
  --sampler and --scale-from gt / --scale / --sampler dataset;
- `view MESH.ply --save P.png` of a mesh that does not lie in front of a camera at the origin (a triangle in the
  z = 0 plane, a sphere about the origin, a fused scene.ply in world coordinates): a blank white preview (or half
  the sphere), exit 0, "drew 1 geometries"; a single PLY with a vertex at z <= 0 is now moved in front of the
  preview's camera (a mesh collapsed to one point at the origin too: at least 2 cm ahead);
- `view` of a PLY without a vertex element (a camera element, faces only) or whose vertices have no x, y, z (colours
  only): "not a readable point cloud (Open3D read no points: [Open3D WARNING] Read PLY failed: number of vertex <=
  0.)", for a file that declares 2 vertices; the line now says what the file lacks;
- `--scale-from poses TRAJ` of a model without time stamps (a photo folder's, a frame folder's) against a
  trajectory of another length (a whole TUM groundtruth.txt of 2742 poses for 6 images): matched in order, the 6
  images took the first 6 poses and the model was scaled by them (evaluate: MAE 1.03 m, delta1 0) under an
  "ill-conditioned" warning only; refused, exit 1, naming the file and both counts;
- `sfm FRAMES --matcher sequential` (the default beyond 60 images) of video frames named without zero padding
  (f1.png, f6.png, f11.png, …): taken in name order as text (f1, f11, f16, f21, f6), so each frame was matched with
  frames far apart in time, without a word; one warning names the first pair out of order and the fix;
- `--gt-scale 1000` for a model whose depth/ holds float .npy (what `sfm` of a frame folder links), and `run --gt
  GT.npy --gt-scale 1000` / `--sparse S.npy --sparse-scale 1000` (`depthkit.complete(..., sparse_scale=)` too):
  the scale was ignored without a word (a float .npy is metres); refused, exit 2, naming the option and the file
  (a float .npy in millimetres with --gt-scale 1000 was refused at its depth range, exit 1; now here, exit 2);
- an empty path from an unset shell variable: `sfm "" --out M` took the current folder's photos (here refused as
  "--out: M lies inside the input folder ."), `sfm P --out ""` said "--out: . is not empty", `sfm P --out " "`
  wrote the model into a folder named " ", and `evaluate`/`fuse`/`batch --dataset ""` read the current folder as
  the dataset ("/cwd: not a dataset folder" elsewhere); each is "empty path", exit 2, as every other --out;
- `view MESH.ply` of a PLY whose face lists 0 vertices: Open3D's reader crashed (SIGSEGV, exit 139, no message); a
  face of 1 or 2 vertices was drawn as a triangle of repeated vertices. Refused in one line naming the face
  (ASCII and binary; quads and faces with more properties are read as before);
- `batch PIPE --dataset MODEL --sampler dataset` of a photo model (no ground truth, no --scale): its depths in model
  units were written as metres without a word (depth.png = model units x 1000), and where they passed 65.5 every
  frame failed "up to 111.816 m do not fit a uint16 PNG …; pass --depth-png-scale 256"; a warning now says the
  outputs are in model units, and the failure line says those are model units and names --scale;
- `fuse --dataset MODEL --sampler dataset --poses FILE` without --scale (the model's own points, a trajectory from
  elsewhere): depths in model units placed by poses most likely in metres, without a word; one warning names the
  model, the trajectory and `--scale-from poses FILE` (`depthkit.fusion.sequence.warn_trajectory_units`).
"""
from __future__ import annotations

import importlib.util
import logging
import os
from pathlib import Path

import numpy as np
import pytest
from cli_frames import digest, invoke, refused
from cli_result import one_line
from colmap_frame import write_two_image_model

from depthkit.io.images import write_png

needs_pycolmap = pytest.mark.skipif(importlib.util.find_spec("pycolmap") is None, reason="pycolmap not installed")

PLY_HEAD = "ply\nformat ascii 1.0\n"
XYZ = "property float x\nproperty float y\nproperty float z\n"
FACE = "element face 1\nproperty list uchar int vertex_indices\n"


def _photos(root: Path, count: int = 3, suffix: str = ".png") -> Path:
    """`count` random 64x48 photos in `root` (made)."""
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for i in range(count):
        write_png(root / f"p{i}{suffix}", rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    return root


# -- (1) --out inside the photos through a link ---------------------------------------------------------------------
@needs_pycolmap
@pytest.mark.parametrize("how", ["link", "dotdot"])
def test_an_out_inside_the_photo_folder_through_a_link_or_dotdot_is_refused(tmp_path, how):
    """Was: the model (images/, sparse/, database.db) written into the photo folder, exit 0."""
    photos = _photos(tmp_path / "photos")
    if how == "link":
        (tmp_path / "link").symlink_to(photos)
        out = tmp_path / "link" / "model"
    else:
        out = tmp_path / "elsewhere" / ".." / "photos" / "model"
    before = digest(photos)
    line = one_line(invoke(tmp_path, "sfm", photos, "--out", out), 2)
    assert f"--out: {out} lies inside the input folder {photos}" in line
    assert digest(photos) == before and sorted(p.name for p in photos.iterdir()) == ["p0.png", "p1.png", "p2.png"]


# -- (2) image files sfm skips -----------------------------------------------------------------------------------
def test_photos_of_other_formats_and_in_subfolders_are_named_when_left_out(tmp_path, caplog):
    """Was: p3.bmp, p4.tif and day2/ skipped without a word."""
    import cv2

    from depthkit.sfm import list_source, warn_before_work

    photos = _photos(tmp_path / "photos")
    for name in ("p3.bmp", "p4.tif"):
        assert cv2.imwrite(str(photos / name), np.zeros((48, 64, 3), np.uint8))
    _photos(photos / "day2", 2)
    (photos / "notes.txt").write_text("not an image")
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        source = list_source(photos)
        warn_before_work(source, "exhaustive")  # when the run starts, after every refusal
    assert [im.name for im in source.images] == ["p0.png", "p1.png", "p2.png"]
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 1, said
    assert "2 image file(s) of another format are left out (p3.bmp, p4.tif): sfm reads PNG and JPEG" in said[0]
    assert "the images in the subfolder(s) day2/ are left out" in said[0] and "notes.txt" not in said[0]


def test_a_folder_of_day_folders_says_where_the_photos_are(tmp_path):
    """Was: "sfm needs at least 2 images, found 0 (PNG/JPEG files, …)" of a folder of two folders of photos."""
    photos = tmp_path / "photos"
    _photos(photos / "day1", 2)
    _photos(photos / "day2", 2, ".jpg")
    refused(tmp_path, photos, 1, ["sfm", photos, "--out", tmp_path / "out"],
            "sfm needs at least 2 images, found 0", "the images in the subfolder(s) day1/, day2/ are left out: sfm "
            "reads the images of one folder, not of its subfolders")


def test_a_refused_sfm_of_a_folder_with_files_left_out_is_one_line(tmp_path, caplog):
    """Was: the "left out" warning, then the refusal (--out inside the photos): two lines."""
    import cv2
    from click.testing import CliRunner

    from depthkit.cli.main import main

    photos = _photos(tmp_path / "photos")
    assert cv2.imwrite(str(photos / "p3.bmp"), np.zeros((48, 64, 3), np.uint8))
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        result = CliRunner().invoke(main, ["sfm", str(photos), "--out", str(photos / "model")])
    assert result.exit_code == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.records
    assert "lies inside the input folder" in result.stderr


def test_a_photo_folder_with_nothing_left_out_says_nothing(tmp_path, caplog):
    from depthkit.sfm import list_source, warn_before_work

    photos = _photos(tmp_path / "photos")
    (photos / "empty").mkdir()
    (photos / ".thumbs").mkdir()
    _photos(photos / ".thumbs", 1)
    (photos / "self").symlink_to(".")  # a link to the folder itself holds its own photos: nothing left out
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        assert len(list_source(photos).images) == 3
        warn_before_work(list_source(photos), "exhaustive")
    assert not caplog.records


# -- (3) fuse of a model in model units from metric samples --------------------------------------------------------
def _model_with_ground_truth(root: Path) -> Path:
    write_two_image_model(root)
    (root / "depth").mkdir()
    for i in range(2):
        np.save(root / "depth" / f"f{i}.npy", np.full((36, 48), 2.0, np.float32))
    return root


@pytest.mark.parametrize("sampler", [None, "keypoints"])
def test_fuse_of_a_model_in_model_units_from_ground_truth_samples_is_refused(tmp_path, sampler):
    """Was: completed and fused, then "the fused scene is empty: … within --depth-max 3 model units" (exit 1), or a
    scene of metric depths placed by model-unit poses."""
    model = _model_with_ground_truth(tmp_path / "model")
    extra = ["--sampler", sampler] if sampler else []
    refused(tmp_path, model, 2, ["fuse", tmp_path / "linear.yaml", "--dataset", model, *extra, "--out",
                                 tmp_path / "out"],
            f"--sampler {sampler or 'random'}: draws the samples, and so the depths, from the ground truth in metres",
            "are in model units (no --scale); pass --scale-from gt")


def test_the_python_fuse_refuses_it_too_and_a_scale_lets_it_run(tmp_path):
    import depthkit
    from depthkit.datasets import open_dataset
    from depthkit.errors import UsageError
    from depthkit.fusion import FusionSettings
    from depthkit.scale import ScaleSpec

    model = _model_with_ground_truth(tmp_path / "model")
    linear = [{"stage": "predict", "plugin": "linear"}]
    with pytest.raises(UsageError, match="are in model units"):
        depthkit.fuse(linear, model, samples=20)
    result = depthkit.fuse(linear, open_dataset(model, scale=ScaleSpec("given", 1.0)), samples=20,
                           settings=FusionSettings(min_views=1))
    assert result.metrics["frames"]["fused"] == 2


# -- (4) view of a PLY that does not lie in front of the camera ----------------------------------------------------
@pytest.mark.parametrize("z", ["0", "-2"])
def test_view_of_a_mesh_at_or_behind_the_origin_draws_it(tmp_path, z):
    """Was: a blank white preview, exit 0, "drew 1 geometries"."""
    import cv2

    ply = tmp_path / "tri.ply"
    ply.write_text(PLY_HEAD + "element vertex 3\n" + XYZ + FACE + "end_header\n"
                   f"0 0 {z}\n1 0 {z}\n0 1 {z}\n3 0 1 2\n")
    before = ply.read_bytes()
    r = invoke(tmp_path, "view", ply, "--save", tmp_path / "p.png")
    assert r.exit_code == 0, r.output
    img = cv2.imread(str(tmp_path / "p.png"))
    assert (img < 250).any(axis=2).mean() > 0.1 and ply.read_bytes() == before


def test_view_of_a_mesh_collapsed_to_the_origin_draws_its_point(tmp_path):
    """Was: blank (its one location at z = 0, behind the preview's near limit)."""
    import cv2

    ply = tmp_path / "dot.ply"
    ply.write_text(PLY_HEAD + "element vertex 3\n" + XYZ + FACE + "end_header\n0 0 0\n0 0 0\n0 0 0\n3 0 1 2\n")
    assert invoke(tmp_path, "view", ply, "--save", tmp_path / "p.png").exit_code == 0
    assert (cv2.imread(str(tmp_path / "p.png")) < 250).any(axis=2).sum() >= 1


def test_view_of_a_mesh_in_front_of_the_camera_is_drawn_as_before(tmp_path):
    """depthkit's own camera-frame meshes keep their view (the same picture as the folder's preview)."""
    import open3d as o3d

    from depthkit.render import preview_image
    from depthkit.viewer import file_geometries, in_front

    ply = tmp_path / "box.ply"
    box = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 1.0).translate((-0.5, -0.5, 2.0))
    assert o3d.io.write_triangle_mesh(str(ply), box)
    meshes = [g for _, g in file_geometries(ply)]
    want = preview_image(meshes)
    in_front(meshes)
    assert np.array_equal(preview_image(meshes), want)


# -- (5) PLY files with no vertex element, or no coordinates ------------------------------------------------------
@pytest.mark.parametrize("body, said", [
    ("element camera 1\nproperty float fx\nend_header\n1.0\n", "a PLY without a vertex element"),
    (FACE + "end_header\n3 0 1 2\n", "a PLY without a vertex element"),
    ("element vertex 2\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n1 2 3\n4 5 6\n",
     "its vertices have no x, y, z coordinate (their properties: blue, green, red)"),
])
def test_view_of_a_ply_without_vertex_coordinates_says_what_it_lacks(tmp_path, body, said):
    """Was: "not a readable point cloud (Open3D read no points: [Open3D WARNING] Read PLY failed: number of vertex
    <= 0.)"."""
    ply = tmp_path / "odd.ply"
    ply.write_text(PLY_HEAD + body)
    line = one_line(invoke(tmp_path, "view", ply, "--save", tmp_path / "p.png"), 1, f"{ply}: {said}")
    assert "Open3D" not in line and not (tmp_path / "p.png").exists()


# -- (6) --scale-from poses matched in order to a trajectory of another length ------------------------------------
@pytest.mark.parametrize("extra", [1, -1])
def test_scale_from_poses_in_order_needs_one_pose_per_registered_image(tmp_path, extra):
    """Was: frame i took pose i of whatever the trajectory held, and the model was scaled by that fit."""
    from depthkit.poses import Trajectory, write_tum

    model = _model_with_ground_truth(tmp_path / "model")
    poses = np.repeat(np.eye(4)[None], 2 + extra, axis=0)
    poses[:, 0, 3] = 0.2 * np.arange(2 + extra)
    traj = tmp_path / "metric.txt"
    write_tum(traj, Trajectory(poses, np.arange(2 + extra, dtype=float) + 100.0))
    refused(tmp_path, model, 1, ["evaluate", tmp_path / "linear.yaml", "--dataset", model, "--sampler", "dataset",
                                 "--scale-from", "poses", traj, "--out", tmp_path / "out"],
            f"{traj}: {2 + extra} pose(s), matched in order (the frames have no time stamps): expected one per "
            f"registered image of the model, in name order (2, f0..f1)")



# -- (7) sequential matching of frames whose names sort otherwise as text ------------------------------------------
@pytest.mark.parametrize("names, said", [
    (["f1.png", "f6.png", "f11.png", "f16.png"], "(f16.png before f6.png)"),
    (["f01.png", "f06.png", "f11.png", "f16.png"], None),
    (["a.png", "b.png", "c10.png", "d2.png"], None),
])
def test_sequential_matching_of_unpadded_frame_numbers_is_one_warning(tmp_path, caplog, names, said):
    from depthkit.sfm import list_source, warn_text_order

    photos = tmp_path / "frames"
    photos.mkdir()
    for name in names:
        write_png(photos / name, np.zeros((48, 64, 3), np.uint8))
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        warn_text_order(list_source(photos))
    lines = [r.getMessage() for r in caplog.records]
    if said is None:
        assert not lines
    else:
        assert len(lines) == 1 and said in lines[0] and "zero-padded numbers" in lines[0], lines


# -- (8) a depth scale beside float .npy depth ---------------------------------------------------------------------
def test_gt_scale_for_a_models_float_npy_ground_truth_is_refused(tmp_path):
    """Was: evaluated as without --gt-scale, exit 0."""
    model = _model_with_ground_truth(tmp_path / "model")
    refused(tmp_path, model, 2, ["evaluate", tmp_path / "linear.yaml", "--dataset", model, "--sampler", "dataset",
                                 "--gt-scale", "1000", "--out", tmp_path / "out"],
            "--gt-scale: only applies to depth PNGs or integer .npy; every ground-truth file in "
            f"{model / 'depth'} is a float .npy, whose values are metres (drop --gt-scale)")


@pytest.mark.parametrize("flag", ["--gt-scale", "--sparse-scale"])
def test_a_scale_for_a_float_npy_given_to_run_is_refused(tmp_path, flag):
    """Was: run as without the scale, exit 0."""
    import json

    inputs = tmp_path / "in"
    inputs.mkdir()
    write_png(inputs / "rgb.png", np.zeros((36, 48, 3), np.uint8))
    depth = np.full((36, 48), 2.0, np.float32)
    np.save(inputs / "d.npy", depth)
    np.save(inputs / "s.npy", np.where(np.arange(48)[None, :] % 8 == 0, depth, 0).astype(np.float32))
    (inputs / "k.json").write_text(json.dumps({"fx": 40, "fy": 40, "cx": 24, "cy": 18, "width": 48, "height": 36}))
    args = ["run", tmp_path / "linear.yaml", "--rgb", inputs / "rgb.png", "--sparse", inputs / "s.npy", "--gt",
            inputs / "d.npy", "--intrinsics", inputs / "k.json", "--out", tmp_path / "out"]
    shown = inputs / ("d.npy" if flag == "--gt-scale" else "s.npy")
    refused(tmp_path, inputs, 2, [*args, flag, "1000"],
            f"{flag}: only applies to a depth PNG or an integer .npy; {shown} is a float .npy, whose values are metres")
    assert invoke(tmp_path, *args).exit_code == 0  # without the scale: as before


def test_the_python_complete_refuses_a_scale_for_a_float_npy(tmp_path):
    import json

    import depthkit
    from depthkit.errors import UsageError

    write_png(tmp_path / "rgb.png", np.zeros((36, 48, 3), np.uint8))
    np.save(tmp_path / "s.npy", np.full((36, 48), 2.0, np.float32))
    (tmp_path / "k.json").write_text(json.dumps({"fx": 40, "fy": 40, "cx": 24, "cy": 18, "width": 48, "height": 36}))
    with pytest.raises(UsageError, match=r"^sparse_scale: only applies to a depth PNG or an integer \.npy; .*s\.npy "
                                         r"is a float \.npy"):
        depthkit.complete(tmp_path / "rgb.png", tmp_path / "s.npy", tmp_path / "k.json",
                          [{"stage": "predict", "plugin": "linear"}], sparse_scale=1000)


# -- (9) empty paths ----------------------------------------------------------------------------------------------
@needs_pycolmap
@pytest.mark.parametrize("images, out, said", [
    ("", "out", "IMAGES: empty path; give the folder of photos"),
    (" ", "out", "IMAGES: empty path; give the folder of photos"),
    ("photos", "", "--out: empty path; give the folder to write to"),
    ("photos", " ", "--out: empty path; give the folder to write to"),
])
def test_sfm_of_an_empty_path_is_refused(tmp_path, monkeypatch, images, out, said):
    _photos(tmp_path / "photos")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")  # what invoke writes
    before = sorted(os.listdir(tmp_path))
    one_line(invoke(tmp_path, "sfm", images, "--out", out), 2, said)
    assert sorted(os.listdir(tmp_path)) == before


@pytest.mark.parametrize("command", ["evaluate", "fuse", "batch"])
def test_an_empty_dataset_path_is_refused_not_read_as_the_current_folder(tmp_path, monkeypatch, command):
    from depthkit.datasets import open_dataset
    from depthkit.errors import UsageError

    model = _model_with_ground_truth(tmp_path / "model")
    monkeypatch.chdir(model)  # the current folder is a dataset: it was read as --dataset ""
    refused(tmp_path, model, 2, [command, tmp_path / "linear.yaml", "--dataset", "", "--sampler", "dataset",
                                 "--out", tmp_path / "out"], "--dataset: empty path; give the dataset folder")
    with pytest.raises(UsageError, match="^path: empty"):
        open_dataset("")


# -- (10) faces of fewer than 3 vertices ---------------------------------------------------------------------------
def _binary_mesh(path: Path, faces: list[list[int]], colour: bool = False) -> Path:
    import struct

    extra = "property uchar red\n" if colour else ""
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex 3\n{XYZ}element face {len(faces)}\n"
            f"property list uchar int vertex_indices\n{extra}end_header\n").encode()
    body = struct.pack("<9f", 0, 0, 1, 1, 0, 1, 0, 1, 1)
    for f in faces:
        body += struct.pack(f"<B{len(f)}i", len(f), *f) + (b"\x09" if colour else b"")
    path.write_bytes(head + body)
    return path


@pytest.mark.parametrize("kind, faces, said", [
    ("ascii", "3 0 1 2\n0\n", "face 1 lists 0 vertex(es)"),
    ("ascii", "2 0 1\n", "face 0 lists 2 vertex(es)"),
    ("binary", [[0, 1, 2], []], "face 1 lists 0 vertex(es)"),
    ("colour", [[0, 1]], "face 0 lists 2 vertex(es)"),
])
def test_view_of_a_face_of_fewer_than_three_vertices_is_refused(tmp_path, kind, faces, said):
    """Was: SIGSEGV in Open3D's PLY reader (a face of 0), or a triangle of a repeated vertex drawn (1, 2)."""
    ply = tmp_path / "m.ply"
    if kind == "ascii":
        ply.write_text(PLY_HEAD + f"element vertex 3\n{XYZ}element face {faces.count(chr(10))}\n"
                       "property list uchar int vertex_indices\nend_header\n0 0 1\n1 0 1\n0 1 1\n" + faces)
    else:
        _binary_mesh(ply, faces, colour=kind == "colour")
    one_line(invoke(tmp_path, "view", ply, "--save", tmp_path / "p.png"), 1,
             f"{ply}: {said}, a face needs at least 3 (a corrupt PLY)")
    assert not (tmp_path / "p.png").exists()


def test_view_of_quads_and_coloured_triangles_still_draws(tmp_path):
    for name, faces, colour in (("quad.ply", [[0, 1, 2, 0]], False), ("col.ply", [[0, 1, 2], [2, 1, 0]], True)):
        r = invoke(tmp_path, "view", _binary_mesh(tmp_path / name, faces, colour), "--save", tmp_path / "p.png")
        assert r.exit_code == 0, r.output


# -- (11) batch of a photo model in model units ---------------------------------------------------------------------
def test_batch_of_a_model_without_ground_truth_says_its_outputs_are_in_model_units(tmp_path, caplog):
    """Was: exit 0 without a word, depth.png holding model units x 1000 as millimetres."""
    model = tmp_path / "model"
    write_two_image_model(model)
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        r = invoke(tmp_path, "batch", tmp_path / "linear.yaml", "--dataset", model, "--sampler", "dataset", "--out",
                   tmp_path / "out")
    assert r.exit_code == 0, r.output
    said = [rec.getMessage() for rec in caplog.records if "model units" in rec.getMessage()]
    assert len(said) == 1 and "is in model units (no --scale) and has no ground truth: the depths, depth.png and " \
                              "meshes written are in model units, not metres" in said[0]


def test_a_depth_png_failure_of_a_model_in_model_units_says_so(tmp_path):
    """Was: "… up to 250.000 m do not fit a uint16 PNG at scale 1000 …; pass --depth-png-scale 256" of model units."""
    from depthkit.datasets import open_dataset
    from depthkit.errors import DataError
    from depthkit.io.exports import map_images

    model = tmp_path / "model"
    write_two_image_model(model, unit=100.0)  # depths 200 to 300 model units
    frame = open_dataset(model)[0].to_frame(sampler="dataset")
    with pytest.raises(DataError, match=r"do not fit a uint16 PNG .*; those are model units, not metres \(a sparse "
                                        r"model without --scale\): pass --scale S"):
        map_images(frame, np.full((36, 48), 230.0, np.float32))


@pytest.mark.parametrize("scale", [None, "1"])
def test_fuse_of_a_models_own_points_with_a_trajectory_from_elsewhere_warns_of_the_units(tmp_path, scale, caplog):
    """`fuse --dataset MODEL --sampler dataset --poses FILE` without --scale: the depths are in model units and a
    trajectory from elsewhere most likely metres; the frames were placed at one scale and built at another without a
    word. One warning names both and --scale-from poses FILE; with --scale there is nothing to say."""
    from click.testing import CliRunner

    from depthkit.cli.main import main

    write_two_image_model(tmp_path / "model")
    (tmp_path / "traj.txt").write_text("0.0 0 0 0 0 0 0 1\n1.0 0.1 0 0 0 0 0 1\n")
    (tmp_path / "lin.yaml").write_text("- {stage: predict, plugin: linear}\n")
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        CliRunner().invoke(main, ["fuse", str(tmp_path / "lin.yaml"), "--dataset", str(tmp_path / "model"),
                                  "--sampler", "dataset", "--poses", str(tmp_path / "traj.txt"), "--out",
                                  str(tmp_path / "out"), *(["--scale", scale] if scale else [])])
    said = [r.getMessage() for r in caplog.records if "the poses come from" in r.getMessage()]
    if scale:
        assert not said, said
    else:
        assert len(said) == 1 and "is in model units (no --scale)" in said[0], said
        assert f"pass --scale-from poses {tmp_path / 'traj.txt'}" in said[0]
