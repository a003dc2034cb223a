"""Hostile layouts and files for the dataset readers, `sfm` and the Python API, round 38: each case was a defect
before (the docstring of each test says how); a refusal is one line naming the file or field, no --out left and the
inputs unchanged.

- `depthkit sfm` on an Open3D reconstruction-system folder (`color/`, `depth/`, `camera_intrinsic.json`) found no
  image ("sfm needs at least 2 images, found 0"): `list_source` now reads it as the Open3D dataset reader does;
- a COLMAP folder (`images/` + `sparse/0/`) whose model folder is empty, or whose cameras.bin is a folder, was "not a
  dataset folder: expected … images/ + sparse/0/ (a COLMAP model)", the very layout given; a points3D.txt folder was
  "without points3D.bin or points3D.txt": the line now says what is wrong in sparse/0;
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from cli_frames import digest, invoke, refused
from cli_result import one_line
from tiny_inputs import write_gradient_frames


def open3d_folder(root: Path, count: int = 3, intrinsic: bool = True) -> Path:
    """`root` as an Open3D reconstruction-system folder: color/, depth/ and (`intrinsic`) camera_intrinsic.json."""
    write_gradient_frames(root, count)
    (root / "rgb").rename(root / "color")
    (root / "intrinsics.json").unlink()
    if intrinsic:
        (root / "camera_intrinsic.json").write_text(json.dumps(
            {"width": 48, "height": 36, "intrinsic_matrix": [40.0, 0, 0, 0, 41.0, 0, 23.5, 17.5, 1]}))
    return root


# -- sfm on an Open3D folder --------------------------------------------------------------------------------------
def test_sfm_reads_an_open3d_reconstruction_folder(tmp_path):
    """`list_source` on color/ + depth/ + camera_intrinsic.json found no image (it looked for rgb/ or top-level
    images): `depthkit sfm` said "needs at least 2 images, found 0". It now lists color/ in name order with depth
    paired by name, the camera of camera_intrinsic.json and Open3D's depth scale (config.json's, else 1000)."""
    from depthkit.datasets import open_dataset
    from depthkit.sfm import CameraSpec, list_source

    root = open3d_folder(tmp_path / "o3d")
    source = list_source(root)
    assert (source.kind, source.sequence, source.depth_scale) == ("open3d", True, 1000.0)
    assert [i.name for i in source.images] == ["0000.png", "0001.png", "0002.png"]
    assert [Path(i.depth).name for i in source.images] == ["0000.png", "0001.png", "0002.png"]  # type: ignore[arg-type]
    k = open_dataset(root)[0].intrinsics  # the camera the Open3D reader reads, in COLMAP's convention
    assert CameraSpec.parse(source.camera).params == (k.fx, k.fy, k.cx + 0.5, k.cy + 0.5)  # type: ignore[arg-type]
    (root / "config.json").write_text('{"depth_scale": 5000}')
    assert list_source(root, every=2).depth_scale == 5000.0 and len(list_source(root, every=2).images) == 2
    (root / "camera_intrinsic.json").unlink()  # no camera file: COLMAP estimates the camera
    assert list_source(root).camera is None
    for p in sorted((root / "depth").iterdir()):  # no name shared, counts equal: paired in order, as the reader does
        p.rename(p.with_name("d" + p.name))
    assert [Path(i.depth).name for i in list_source(root).images] == ["d0000.png", "d0001.png", "d0002.png"]  # type: ignore[arg-type]
    refused(tmp_path, root, 2, ["sfm", root, "--scene", "a", "--out", tmp_path / "out"], "--scene", "Open3D")


# -- a COLMAP folder whose sparse/0 holds no model ----------------------------------------------------------------
@pytest.mark.parametrize("damage, needle", [
    ("empty", "sparse/0: the COLMAP model folder is empty"),
    ("cameras.bin", "sparse/0/cameras.bin: is a folder, not a file; expected the COLMAP model's cameras file"),
    ("points3D.txt", "sparse/0/points3D.txt: is a folder, not a file; expected the COLMAP model's points3D file"),
    ("partial", "sparse/0: no COLMAP model: cameras.bin/.txt missing (it holds images.txt, project.ini"),
])
def test_a_colmap_folder_whose_model_is_empty_or_a_folder_says_what_is_wrong_in_sparse_0(tmp_path, damage, needle):
    """images/ + sparse/0/ with an empty sparse/0, or cameras.bin a folder, was refused as "not a dataset folder:
    expected … images/ + sparse/0/ (a COLMAP model)", the very layout given; points3D.txt a folder (cameras and
    images files there) was "COLMAP model without points3D.bin or points3D.txt". The line now names what is wrong."""
    from colmap_frame import write_two_image_model

    root = tmp_path / "model"
    write_two_image_model(root)
    model = root / "sparse" / "0"
    if damage == "empty":
        for p in model.iterdir():
            p.unlink()
    elif damage == "partial":
        (model / "cameras.txt").unlink()
        (model / "points3D.txt").unlink()
        (model / "project.ini").write_text("[General]\n")
    else:
        stem = damage.split(".")[0]
        (model / f"{stem}.txt").unlink()
        (model / damage).mkdir()
    line = refused(tmp_path, root, 1, ["batch", tmp_path / "linear.yaml", "--dataset", root, "--no-meshes",
                                       "--out", tmp_path / "out"], needle)
    assert "not a dataset folder" not in line


# -- frames.csv with a NUL byte -----------------------------------------------------------------------------------
@pytest.mark.parametrize("data, where", [
    (b"frame,scene\n0000,a\x00b\n0001,a\n", "line 2: a NUL byte (column 7)"),
    ("frame,scene\n0000,a\n".encode("utf-16-le"), "line 1: a NUL byte (column 2)")])
def test_a_nul_byte_in_frames_csv_is_one_line_naming_the_line(tmp_path, data, where):
    """Python's csv keeps a NUL in its field: scene 'a\\x00b' was taken as is (exit 0; `--scene a` then left the
    frame out, a terminal shows 'ab'), and UTF-16 text without a BOM was read as scene names full of NULs."""
    ds = write_gradient_frames(tmp_path / "ds", 2)
    (ds / "frames.csv").write_bytes(data)
    line = refused(tmp_path, ds, 1, ["sfm", ds, "--scene", "a", "--out", tmp_path / "out"],
                   f"{ds / 'frames.csv'}: {where}; expected plain text ('frame,scene' rows)")
    assert ("UTF-16 text? save it as UTF-8" in line) == data.startswith(b"f\x00")
    one_line(invoke(tmp_path, "batch", tmp_path / "linear.yaml", "--dataset", ds, "--no-meshes",
                    "--out", tmp_path / "out"), 1, where)
    assert not (tmp_path / "out").exists()



@pytest.mark.parametrize("listing", ["rgb.txt", "depth.txt", "associations.txt"])
def test_a_nul_byte_in_a_tum_list_is_one_line_not_an_internal_error(tmp_path, listing):
    """A NUL in a file name of rgb.txt, depth.txt or associations.txt reached os.stat: "internal error (ValueError:
    embedded null byte)". It is now refused in one line naming the list, the line and the column."""
    from tiny_inputs import write_sequence

    seq, _ = write_sequence(tmp_path / "data")
    if listing == "associations.txt":
        (seq / "depth.txt").unlink()
        (seq / "rgb.txt").unlink()
        (seq / listing).write_text("100.000000 rgb/100.000000.png 100.000000 depth/100.000000.png\n"
                                   "100.100000 rgb/100.100000.png\x00 100.100000 depth/100.100000.png\n")
        column = 30
    else:
        rows = (seq / listing).read_text().splitlines()
        (seq / listing).write_text("\n".join([rows[0], rows[1] + "\x00", *rows[2:]]) + "\n")
        column = len(rows[1]) + 1
    refused(tmp_path, tmp_path / "data", 1, ["batch", tmp_path / "linear.yaml", "--dataset", seq, "--no-meshes",
                                             "--out", tmp_path / "out"],
            f"{seq / listing}: line 2: a NUL byte (column {column}); expected plain text")

# -- a TUM trajectory with its quaternions written w first --------------------------------------------------------
def _w_first(seq: Path, name: str) -> Path:
    """seq/`name`: groundtruth.txt with each quaternion written `qw qx qy qz`."""
    rows = [ln.split() for ln in (seq / "groundtruth.txt").read_text().splitlines() if ln.strip()]
    (seq / name).write_text("".join(" ".join([*r[:4], r[7], *r[4:7]]) + "\n" for r in rows))
    return seq / name


def _map_ply(path: Path, xyz) -> Path:
    path.write_text(f"ply\nformat ascii 1.0\nelement vertex {len(xyz)}\nproperty float x\nproperty float y\n"
                    "property float z\nend_header\n" + "".join(f"{x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in xyz))
    return path


@pytest.mark.parametrize("given", ["--poses FILE", "groundtruth.txt"])
def test_a_tum_trajectory_written_w_first_is_refused_with_the_hint(tmp_path, given):
    """`qw qx qy qz` (identity "1 0 0 0") reads as a half turn about x: refused only as "none of its points lies in
    front of any camera … (is the trajectory world-to-camera, or of another map?)". Read w first every camera sees the
    map, and the line now says so; the file is not reordered silently. A trajectory that fits has no hint."""
    from tiny_inputs import write_sequence

    seq, xyz = write_sequence(tmp_path / "data")
    ply = _map_ply(tmp_path / "data" / "map.ply", xyz)
    traj = _w_first(seq, "groundtruth.txt" if given == "groundtruth.txt" else "wfirst.txt")
    args = ["batch", tmp_path / "linear.yaml", "--dataset", seq, "--sampler", "dataset", "--no-meshes",
            "--sparse-map", ply, *(["--poses", traj] if given == "--poses FILE" else []), "--out", tmp_path / "out"]
    refused(tmp_path, tmp_path / "data", 1, args, f"{ply}: none of its {len(xyz)} points lies in front",
            "if its quaternions are written w first (qw qx qy qz), reorder them")
    if given == "--poses FILE":
        right = [*args[:-4], "--poses", seq / "groundtruth.txt", "--out", tmp_path / "out"]
        _map_ply(ply, xyz * [1, 1, -1])  # a map behind the (right) cameras: read w first they see it no better
        assert "w first" not in refused(tmp_path, tmp_path / "data", 1, right, "none of its")
        _map_ply(ply, xyz)
        assert invoke(tmp_path, *right).exit_code == 0


# -- the Python API in a process whose current folder was removed -------------------------------------------------
IN_A_REMOVED_FOLDER = """
import os, sys
gone, ds, out = sys.argv[1:4]
os.mkdir(gone); os.chdir(gone); os.rmdir(gone)
import depthkit
from depthkit.sfm import list_source
stages = [{"stage": "predict", "plugin": "linear"}, {"stage": "project", "plugin": "pinhole"},
          {"stage": "triangulate", "plugin": "grid"}]
calls = {
    "complete": lambda: depthkit.complete("rgb/0000.png", ds + "/depth/0000.png", ds + "/intrinsics.json", stages),
    "pipeline": lambda: depthkit.complete(ds + "/rgb/0000.png", ds + "/depth/0000.png", ds + "/intrinsics.json",
                                          "mine.yaml"),
    "open_dataset": lambda: depthkit.open_dataset("ds"),
    "list_source": lambda: list_source("ds"),
    "save": lambda: result.save("out"),
}
result = depthkit.complete(ds + "/rgb/0000.png", ds + "/depth/0000.png", ds + "/intrinsics.json", stages)
assert len(result.meshes) == 1 and len(depthkit.open_dataset(ds)) == 2
for name, call in calls.items():
    try:
        call()
    except depthkit.DepthkitError as err:
        print(name, type(err).__name__, err)
result.save(out)
print("saved", sorted(os.listdir(out))[:2])
"""


def test_the_python_api_in_a_removed_current_folder(tmp_path):
    """With the current folder removed (`os.getcwd()` fails), a relative path was "rgb.png: RGB image file not found"
    ("ds: dataset folder not found", …) though the file may be there, and with absolute paths a mesh pipeline ended
    the whole process in Open3D's MKL ("Intel oneMKL FATAL ERROR: Cannot load …/libOpen3D.so", exit 2) while
    `save(ABSOLUTE)` was a FileNotFoundError from check_output_folder. A relative path is now one depthkit error
    naming it and the removed folder; absolute paths work (meshes, open_dataset, save)."""
    from cases import CWD_GONE_TAIL as tail
    from cases import in_a_removed_folder, up_to_cwd_gone

    ds = write_gradient_frames(tmp_path / "ds", 2)
    before = digest(ds)
    lines, _ = in_a_removed_folder(IN_A_REMOVED_FOLDER, tmp_path / "gone", ds, tmp_path / "out", timeout=120)
    assert up_to_cwd_gone(lines[:-1]) == [
        f"complete DataError rgb/0000.png: rgb {tail}", f"pipeline UsageError mine.yaml: pipeline {tail}",
        f"open_dataset DataError ds: path {tail}", f"list_source DataError ds: the image folder {tail}",
        f"save DataError out: out_dir {tail}"]
    assert all(ln.endswith("give an absolute path or change to a folder that exists") for ln in lines[:-1])
    assert lines[-1] == "saved ['confidence.npy', 'confidence.png']" and digest(ds) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "out"]


# -- KITTI's calib_cam_to_cam.txt ---------------------------------------------------------------------------------
DRIVE = "2011_09_26_drive_0002_sync"
P_RECT = "7.215377e+01 0 3.2e+01 0 0 7.215377e+01 1.2e+01 0 0 0 1 0"


def _kitti_tree(root: Path) -> Path:
    """The official trees of one 64x24 frame of image_02 (ground truth only); returns its calib_cam_to_cam.txt."""
    import numpy as np

    from depthkit.io.images import write_depth_png, write_png

    gt_dir = root / "data_depth_annotated" / "val" / DRIVE / "proj_depth" / "groundtruth" / "image_02"
    rgb_dir = root / "raw" / DRIVE[:10] / DRIVE / "image_02" / "data"
    for d in (gt_dir, rgb_dir):
        d.mkdir(parents=True)
    write_depth_png(gt_dir / "0000000005.png", np.full((24, 64), 10.0, np.float32), scale=256.0)
    write_png(rgb_dir / "0000000005.png", np.full((24, 64, 3), 90, np.uint8))
    return root / "raw" / DRIVE[:10] / "calib_cam_to_cam.txt"


@pytest.mark.parametrize("text, needle", [
    (b"calib_time: 09-Jan-2012\nP2: " + P_RECT.encode() + b"\nP3: " + P_RECT.encode() + b"\n",
     "no P_rect_02 line (expected KITTI's calib_cam_to_cam.txt); it holds calib_time, P2, P3 (P2/P3: the KITTI "
     "object or odometry calib.txt"),
    (b"K_02: 72 0 32 0 72 12 0 0 1\n", "no P_rect_02 line (expected KITTI's calib_cam_to_cam.txt); it holds K_02"),
    (b"calib_time: 09-Jan-2012 \xe9\nP_rect_02: " + P_RECT.encode() + b"\n",
     "calib_cam_to_cam.txt:1: KITTI calibration file is not UTF-8 text (byte 24: b'\\xe9')"),
])
def test_a_kitti_calibration_with_other_keys_or_bytes_names_them(tmp_path, text, needle):
    """A calib_cam_to_cam.txt without P_rect_02 was "no P_rect_02 line" whatever it held (the object benchmark's
    P2/P3, only K_02), a Latin-1 byte "cannot read calibration (UnicodeDecodeError)"; the line now lists the keys it
    holds (and says what P2/P3 come from), or the line and byte. `P_rect_02 : …` (a space before the colon) is read."""
    from depthkit.datasets import open_dataset

    calib = _kitti_tree(tmp_path / "data")
    calib.write_bytes(text)
    refused(tmp_path, tmp_path / "data", 1, ["batch", tmp_path / "linear.yaml", "--dataset", tmp_path / "data",
                                             "--no-meshes", "--out", tmp_path / "out"], needle)
    calib.write_text(f"P_rect_02 : {P_RECT}\n")
    assert open_dataset(tmp_path / "data")[0].intrinsics.fx == 72.15377
