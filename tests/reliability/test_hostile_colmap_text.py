"""Hostile COLMAP text models: each line is checked (`depthkit.colmap_text`) before pycolmap reads it.

pycolmap's text reader takes numbers with C++ `>>`. Before, a camera's last parameter `18.0xyz`, a POINT3D_ID `4x`
or `4.0` and an odd token at the end of a track were read without a word (the track element dropped), a name with
a space was cut at it (the frame then failed to load), a colour 300 wrapped to 44; a duplicate id, an unknown
CAMERA_ID or IMAGE_ID, a POINT2D_IDX out of range, a short line or `nan` was 'cannot read the COLMAP model (...:
Check failed: camera.VerifyParams())' or 'Rig with ID 20 does not exist', naming no file or line, and a UTF-8 BOM
(which COLMAP does not skip) refused a good model. A model whose points all coincide, or in which no image
observes a point, was read with exit 0 and frames without samples; a non-unit quaternion was normalised silently.
"""
from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from cli_result import one_line  # noqa: E402
from click.testing import CliRunner  # noqa: E402
from colmap_frame import write_two_image_model  # noqa: E402

from depthkit.cli.main import main  # noqa: E402
from depthkit.colmap_binary import CAMERA_MODELS  # noqa: E402
from depthkit.colmap_model import read_model  # noqa: E402
from depthkit.colmap_text import check_text_model  # noqa: E402
from depthkit.datasets import open_dataset  # noqa: E402
from depthkit.errors import DataError  # noqa: E402

POSE1 = b"1 1.0 0.0 0.0 0.0 -0.0 0.0 0.0 1 f0.png"
OBS1 = b"24.0 18.0 1 27.2 19.6 2 20.0 20.666666666666668 3 25.818181818181817 14.363636363636363 4"


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """images/ (2 frames) and sparse/0 (text: cameras.txt line 3, images.txt lines 4-7, points3D.txt lines 3-6)."""
    root = tmp_path_factory.mktemp("hostile-colmap-text")
    model = root / "m"
    write_two_image_model(model)
    (root / "linear.yaml").write_text("stages:\n  - {stage: predict, plugin: linear}\n")
    assert (model / "sparse" / "0" / "images.txt").read_bytes().splitlines()[3:5] == [POSE1, OBS1]
    return root


@pytest.fixture
def root(built, tmp_path) -> Path:
    """A fresh copy of the dataset root; its model is root/sparse/0."""
    return shutil.copytree(built / "m", tmp_path / "m")


def sub(stem: str, old: bytes, new: bytes) -> Callable[[Path], None]:
    """An edit of `stem`.txt of a model folder: `old` (once in the file) becomes `new`."""
    def edit(sparse: Path) -> None:
        path = sparse / f"{stem}.txt"
        data = path.read_bytes()
        assert data.count(old) == 1, (stem, old)
        path.write_bytes(data.replace(old, new))
    return edit


def _contents(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# -- each line as COLMAP writes it ----------------------------------------------------------------------------------
CASES = {
    # cameras.txt
    "last parameter 18.0xyz (was read as 18.0)": (sub("cameras", b"18.0\n", b"18.0xyz\n"),
                                                  "cameras.txt:3: expected cy (PARAMS of camera 1) as a finite "
                                                  "decimal number, got '18.0xyz'"),
    "focal 60.0xyz": (sub("cameras", b"48 36 40.0", b"48 36 60.0xyz"), "cameras.txt:3: expected fx (PARAMS of "
                      "camera 1) as a finite decimal number, got '60.0xyz'"),
    "focal nan": (sub("cameras", b"48 36 40.0", b"48 36 nan"), "cameras.txt:3: expected fx (PARAMS of camera 1) as "
                  "a finite decimal number, got 'nan'"),
    "focal inf": (sub("cameras", b"40.0 24.0", b"inf 24.0"), "cameras.txt:3: expected fy (PARAMS of camera 1) as a "
                  "finite decimal number, got 'inf'"),
    "five PINHOLE params": (sub("cameras", b"18.0\n", b"18.0 0.1\n"), "cameras.txt:3: expected 4 PARAMS of a "
                            "PINHOLE camera (fx, fy, cx, cy), got 5: '40.0 40.0 24.0 18.0 0.1'"),
    "three PINHOLE params": (sub("cameras", b" 18.0\n", b"\n"), "expected 4 PARAMS of a PINHOLE camera (fx, fy, cx, "
                             "cy), got 3"),
    "width 48px": (sub("cameras", b" 48 36", b" 48px 36"), "cameras.txt:3: expected WIDTH as a whole number of "
                   "pixels, got '48px'"),
    "camera id 1.5": (sub("cameras", b"1 PINHOLE", b"1.5 PINHOLE"), "cameras.txt:3: expected CAMERA_ID as an "
                      "integer 0 to 4294967294, got '1.5'"),
    "model in lower case": (sub("cameras", b"PINHOLE", b"pinhole"), "cameras.txt:3: expected MODEL as a COLMAP "
                            "camera model (PINHOLE, SIMPLE_RADIAL, OPENCV, ...: 18 names in upper case), got "
                            "'pinhole'; did you mean PINHOLE?"),
    "camera twice": (sub("cameras", b"18.0\n", b"18.0\n1 SIMPLE_PINHOLE 48 36 40 24 18\n"), "cameras.txt:4: camera "
                     "1 is listed twice (also on line 3); expected each CAMERA_ID once, got '1'"),
    # images.txt
    "unknown CAMERA_ID": (sub("images", b" 1 f1.png", b" 7 f1.png"), "images.txt:6: image 2 names CAMERA_ID 7, "
                          "which cameras.txt does not hold (its cameras: 1); expected a camera of the model, got '7'"),
    "image twice": (sub("images", b"\n2 1.0", b"\n1 1.0"), "images.txt:6: image 1 is listed twice (also on line 4); "
                    "expected each IMAGE_ID once, got '1'"),
    "QW 1.0abc": (sub("images", POSE1, POSE1.replace(b"1 1.0", b"1 1.0abc", 1)), "images.txt:4: expected QW as a "
                  "finite decimal number, got '1.0abc'"),
    "a name with a space (was cut at it)": (sub("images", b" f1.png", b" f 1.png"), "images.txt:6: expected 10 "
                                            "fields, IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got 11: "
                                            "'2 1.0 0.0 0.0 0.0 -0.1 0.0 0.0 1 f 1.png'; an image NAME cannot "
                                            "hold a space (COLMAP would read 'f')"),
    "a pose line without TZ": (sub("images", POSE1, POSE1.replace(b" 0.0 0.0 1 ", b" 0.0 1 ")), "images.txt:4: "
                               "expected 10 fields, IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got 9"),
    "POINT3D_ID 4x (was read as 4)": (sub("images", OBS1, OBS1 + b"x"), "images.txt:5: expected POINT3D_ID of 2-D "
                                      "point 3 of image 1 as -1 (no point) or a POINT3D_ID (a whole number below "
                                      "2^53), got '4x'"),
    "POINT3D_ID 4.0 (was read as 4)": (sub("images", OBS1, OBS1 + b".0"), "got '4.0'"),
    "POINT3D_ID -2": (sub("images", OBS1, OBS1[:-1] + b"-2"), "images.txt:5: expected POINT3D_ID of 2-D point 3 "
                      "of image 1 as -1 (no point) or a POINT3D_ID (a whole number below 2^53), got '-2'"),
    "POINTS2D not in triples": (sub("images", OBS1, OBS1[:-2]), "images.txt:5: expected the POINTS2D line of image "
                                "1 as (X, Y, POINT3D_ID) triples, got 11 numbers (the last triple lacks 1: "
                                "'25.818181818181817 14.363636363636363')"),
    "a comment in place of POINTS2D": (sub("images", POSE1 + b"\n", POSE1 + b"\n# edited\n"), "images.txt:5: "
                                       "expected the POINTS2D line of image 1 (X Y POINT3D_ID triples, or an empty "
                                       "line) right after its pose line, got a comment '# edited'"),
    "the last POINTS2D line missing": (lambda s: (s / "images.txt").write_bytes(
        (s / "images.txt").read_bytes().rsplit(b"\n", 2)[0] + b"\n"), "images.txt:6: image 2 has no POINTS2D line: "
        "the file ends after its pose line"),
    # points3D.txt
    "a track with an odd token (was dropped)": (sub("points3D", b" 1 0 2 0\n", b" 1 0 2\n"), "points3D.txt:3: "
                                                "expected the TRACK of 3-D point 1 as (IMAGE_ID, POINT2D_IDX) pairs, "
                                                "got 3 numbers (the last, '2', has no POINT2D_IDX)"),
    "a track of an unknown image": (sub("points3D", b" 1 0 2 0\n", b" 1 0 9 0\n"), "points3D.txt:3: the track of "
                                    "3-D point 1 names IMAGE_ID 9, which images.txt does not hold"),
    "POINT2D_IDX out of range": (sub("points3D", b" 1 0 2 0\n", b" 1 0 2 17\n"), "points3D.txt:3: the track of 3-D "
                                 "point 1 names POINT2D_IDX 17 of image 2, which has 4 2-D point(s) in images.txt; "
                                 "expected an index 0 to 3, got '17'"),
    "a track element another point holds": (sub("points3D", b" 1 0 2 0\n", b" 1 1 2 0\n"), "points3D.txt:3: the "
                                            "track of 3-D point 1 names 2-D point 1 of image 1, which observes 3-D "
                                            "point 2 in images.txt; expected the two files to agree"),
    "point twice": (sub("points3D", b"\n2 0.2", b"\n1 0.2"), "points3D.txt:4: 3-D point 1 is listed twice (also on "
                    "line 3); expected each POINT3D_ID once, got '1'"),
    "colour 300 (wrapped to 44)": (sub("points3D", b"2.0 128 128", b"2.0 300 128"), "points3D.txt:3: expected R as "
                                   "an integer 0 to 255, got '300'"),
    "X 1e400": (sub("points3D", b"1 0.0 0.0 2.0", b"1 1e400 0.0 2.0"), "points3D.txt:3: expected X as a finite "
                "decimal number, got '1e400'"),
    "Z 2_0 (Python's float reads 20)": (sub("points3D", b"1 0.0 0.0 2.0", b"1 0.0 0.0 2_0"), "points3D.txt:3: "
                                        "expected Z as a finite decimal number, got '2_0'"),
    "Z in Arabic-Indic digits": (sub("points3D", b"1 0.0 0.0 2.0", "1 0.0 0.0 \u0662.0".encode()), "expected Z as "
                                 "a finite decimal number, got '\u0662.0'"),
    "ERROR nan": (sub("points3D", b"128 128 128 0.0 1 0", b"128 128 128 nan 1 0"), "points3D.txt:3: expected ERROR "
                  "as a finite decimal number, got 'nan'"),
    "a point line cut short": (sub("points3D", b"1 0.0 0.0 2.0 128 128 128 0.0 1 0 2 0", b"1 0.0 0.0 2.0 128 128"),
                               "points3D.txt:3: expected POINT3D_ID X Y Z R G B ERROR TRACK[], got 6 field(s)"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_line_colmap_would_misread_or_refuse_is_named_by_file_and_line(root, case):
    edit, message = CASES[case]
    sparse = root / "sparse" / "0"
    edit(sparse)
    with pytest.raises(DataError) as err:
        read_model(sparse)
    assert str(err.value).startswith(f"{sparse}/") and message in str(err.value), str(err.value)


def test_the_cli_refuses_in_one_line_and_writes_nothing(built, root, tmp_path):
    """Was exit 0, the camera's cy read as 18.0."""
    sparse = root / "sparse" / "0"
    sub("cameras", b"18.0\n", b"18.0xyz\n")(sparse)
    before = _contents(root)
    result = CliRunner().invoke(main, ["-q", "batch", str(built / "linear.yaml"), "--dataset", str(root), "--sampler",
                                       "dataset", "--no-meshes", "--out", str(tmp_path / "out")])
    one_line(result, 1, f"{sparse / 'cameras.txt'}:3: expected cy (PARAMS of camera 1) as a finite decimal number, "
                        f"got '18.0xyz'")
    assert not (tmp_path / "out").exists() and _contents(root) == before


# -- what COLMAP accepts --------------------------------------------------------------------------------------------
def _same_model(a, b) -> None:
    assert a.cameras == b.cameras
    assert [(i.id, i.name, i.camera_id) for i in a.images] == [(i.id, i.name, i.camera_id) for i in b.images]
    for x, y in zip(a.images, b.images, strict=True):
        assert np.allclose(x.cam_from_world, y.cam_from_world) and np.array_equal(x.point_ids, y.point_ids)
    assert np.array_equal(a.point_ids, b.point_ids) and np.allclose(a.xyz, b.xyz)


def test_bom_crlf_tabs_blank_lines_comments_and_trailing_spaces_are_read_as_colmap_writes_them(root):
    """A UTF-8 BOM made pycolmap refuse the model ('Check failed: line_stream >> camera.camera_id ...'); the rest
    COLMAP accepts, and so does the check."""
    sparse = root / "sparse" / "0"
    plain = read_model(sparse)
    for stem in ("cameras", "images", "points3D"):
        path = sparse / f"{stem}.txt"
        lines = path.read_bytes().split(b"\n")
        lines = [ln.replace(b" ", b" \t ", 2) + b"  " if ln and not ln.startswith(b"#") else ln for ln in lines]
        lines.insert(1, b"   # an indented comment")
        path.write_bytes(b"\xef\xbb\xbf" + b"\r\n".join(lines).replace(b"\r\n1 0.0 0.0", b"\r\n\r\n1 0.0 0.0"))
    before = _contents(root)
    assert check_text_model(sparse).bom == ["cameras.txt", "images.txt", "points3D.txt"]
    _same_model(read_model(sparse), plain)
    assert _contents(root) == before  # pycolmap read copies without the BOM


def test_a_text_model_as_pycolmap_writes_it_passes(root, tmp_path):
    """pycolmap writes rigs.txt and frames.txt too, 17 digits, '-0', and a space at the end of each POINTS2D line."""
    out = tmp_path / "pycolmap"
    out.mkdir()
    rec = pycolmap.Reconstruction(str(root / "sparse" / "0"))
    rec.write_text(str(out))
    assert {p.name for p in out.iterdir()} >= {"rigs.txt", "frames.txt"}
    model = check_text_model(out)
    assert sorted(model.cameras) == [1] and sorted(model.images) == [1, 2]
    _same_model(read_model(out), read_model(root / "sparse" / "0"))
    for path in out.iterdir():  # a BOM in rigs.txt or frames.txt too (an editor that adds one to every file)
        path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    _same_model(read_model(out), read_model(root / "sparse" / "0"))


def test_colmaps_own_table_of_camera_models_is_the_checks():
    theirs = {}
    for name, model_id in pycolmap.CameraModelId.__members__.items():
        if name != "INVALID":
            cam = pycolmap.Camera.create_from_model_name(1, name, 1.0, 10, 10)
            theirs[name] = (int(model_id), tuple(p.strip() for p in cam.params_info.split(",")))
    assert theirs == CAMERA_MODELS


def test_an_error_of_minus_one_and_a_track_onto_an_unset_2d_point_are_accepted(root):
    """COLMAP writes ERROR -1 for a point it has not measured, and fills a 2-D point's POINT3D_ID -1 from the track."""
    sparse = root / "sparse" / "0"
    sub("points3D", b"128 128 128 0.0 1 0", b"128 128 128 -1 1 0")(sparse)
    sub("images", OBS1, OBS1[:-1] + b"-1")(sparse)
    model = read_model(sparse)
    assert model.error[0] == -1 and 4 in model.images[0].point_ids.tolist()


def test_a_100k_point_points3d_txt_is_checked_in_linear_time(tmp_path):
    """One numpy pass per check over the whole file (pycolmap's own read of it takes about as long)."""
    n = 100_000
    (tmp_path / "cameras.txt").write_text("1 PINHOLE 640 480 500 500 320 240\n")
    rng = np.random.default_rng(0)
    uv = rng.random((n, 2)) * 400
    obs = " ".join(f"{u:.3f} {v:.3f} {i + 1}" for i, (u, v) in enumerate(uv.tolist()))
    (tmp_path / "images.txt").write_text(f"1 1 0 0 0 0 0 0 1 a.png\n{obs}\n")
    xyz = rng.normal(size=(n, 3)).tolist()
    (tmp_path / "points3D.txt").write_text("".join(f"{i + 1} {x!r} {y!r} {z!r} 10 20 30 0.5 1 {i}\n"
                                                   for i, (x, y, z) in enumerate(xyz)))
    t0 = time.perf_counter()
    model = check_text_model(tmp_path)
    took = time.perf_counter() - t0
    assert model.images == {1: 1} and took < 3.0, took


# -- models no scene has ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("content", [b"", b"  \n\n# no points\n"])
def test_an_empty_points3d_txt_is_a_model_without_points(root, content):
    """An empty file (0 bytes or only blank and comment lines) is a model that holds no points, as COLMAP reads it."""
    (root / "sparse" / "0" / "points3D.txt").write_bytes(content)
    (root / "sparse" / "0" / "images.txt").write_text("1 1 0 0 0 0 0 0 1 f0.png\n\n")
    with pytest.raises(DataError, match=r"points3D.txt: the COLMAP model holds no 3-D points"):
        open_dataset(root)


def test_points_that_all_coincide_are_refused(root):
    """Was read with exit 0: every frame got one sample, at the same point."""
    sparse = root / "sparse" / "0"
    lines = [f"{i} 0.1 0.1 2.0 128 128 128 0.0 1 {i - 1} 2 {i - 1}" for i in range(1, 5)]
    (sparse / "points3D.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"points3D.txt: all 4 3-D points lie at one position \[0.1, 0.1, 2.0\] "
                                        r"\(3-D points 1 to 4\); expected the points of a scene"):
        read_model(sparse)


def test_a_model_in_which_no_image_observes_a_point_is_refused(root):
    """Was exit 0 with a warning that no point passes the point filter, and frames without samples."""
    sparse = root / "sparse" / "0"
    (sparse / "images.txt").write_text("1 1 0 0 0 0 0 0 1 f0.png\n\n2 1 0 0 0 -0.1 0 0 1 f1.png\n\n")
    (sparse / "points3D.txt").write_text("1 0.0 0.0 2.0 128 128 128 0.0\n2 0.1 0.0 2.0 128 128 128 0.0\n")
    with pytest.raises(DataError, match=r"sparse/0: no registered image of the COLMAP model observes a 3-D point "
                                        r"\(their POINTS2D in images.txt are empty or -1\)"):
        open_dataset(root)


def test_a_distorted_cameras_principal_point_outside_its_image_names_that_image(root):
    """Said 'principal point (649.5, 4.0) lies outside the 13x9 image': the camera pycolmap undistorts it to."""
    sub("cameras", b"PINHOLE 48 36 40.0 40.0 24.0 18.0",
        b"OPENCV 48 36 40 40 2400 18 0.01 0 0 0")(root / "sparse" / "0")
    with pytest.raises(DataError, match=r"cameras.txt: camera 1 \(OPENCV 48x36\): principal point \(cx, cy\) = "
                                        r"\(2400, 18\) lies outside the 48x36 image"):
        open_dataset(root)


def test_a_non_unit_quaternion_is_normalised_with_one_warning(root, caplog):
    """COLMAP normalises it; depthkit did too, without a word (a hand edit, or another tool's convention?)."""
    sparse = root / "sparse" / "0"
    sub("images", POSE1, POSE1.replace(b"1 1.0", b"1 2.0", 1))(sparse)
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        model = read_model(sparse)
    assert np.allclose(model.images[0].cam_from_world[:3, :3], np.eye(3))
    warned = [r.getMessage() for r in caplog.records if "quaternion" in r.getMessage()]
    assert warned == [f"{sparse / 'images.txt'}: image 1 (f0.png): the rotation quaternion (QW QX QY QZ) has norm 2, "
                      f"not 1; normalised, as COLMAP does"]


def test_which_files_of_a_folder_with_bin_and_txt_are_read_is_said(root, caplog):
    """COLMAP reads the .bin files; depthkit said nothing (both sets must hold one model: test_hostile_colmap)."""
    sparse = root / "sparse" / "0"
    pycolmap.Reconstruction(str(sparse)).write_binary(str(sparse))
    with caplog.at_level(logging.INFO, logger="depthkit"):
        read_model(sparse)
    assert any("reading the .bin files, as COLMAP does" in r.getMessage() for r in caplog.records)
    caplog.clear()
    (sparse / "images.txt").unlink()
    (sparse / "points3D.txt").unlink()
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        read_model(sparse)
    assert [r.getMessage() for r in caplog.records] == [
        f"{sparse}: reading the binary model (.bin files), as COLMAP does; cameras.txt beside it is ignored (not a "
        f"whole text model)"]


# -- COLMAP 4's rigs.txt and frames.txt (pycolmap writes both) --------------------------------------------------------
FRAME1 = b"1 1 1 0 0 0 -0 0 0 1 CAMERA 1 1"
RIGS_FRAMES = {
    "QW 1abc": ("frames", FRAME1, FRAME1.replace(b"1 1 1 0", b"1 1 1abc 0"), "frames.txt:4: expected QW of "
                "RIG_FROM_WORLD as a finite decimal number, got '1abc'"),
    "a data id cut short": ("frames", FRAME1, FRAME1[:-2], "frames.txt:4: expected DATA_ID of data id 0, got the end "
                            "of the line after 12 field(s)"),
    "an unknown image": ("frames", FRAME1, FRAME1[:-1] + b"7", "frames.txt:4: data id 0 names image 7, which "
                         "images.txt does not hold"),
    "an unknown rig": ("frames", FRAME1, b"1 9" + FRAME1[3:], "frames.txt:4: RIG_ID 9 is not a rig of rigs.txt"),
    "a frame twice": ("frames", FRAME1 + b"\n2 ", FRAME1 + b"\n1 ", "frames.txt:5: frame 1 is listed twice (also on "
                      "line 4); expected each FRAME_ID once"),
    "a field left over": ("frames", FRAME1, FRAME1 + b" 5", "frames.txt:4: expected the end of the line after 13 "
                          "field(s), got '5'"),
    "a sensor id x": ("rigs", b"1 1 CAMERA 1", b"1 1 CAMERA x", "rigs.txt:4: expected REF_SENSOR ID as an integer 0 "
                      "to 4294967294, got 'x'"),
    "an unknown camera": ("rigs", b"1 1 CAMERA 1", b"1 1 CAMERA 5", "rigs.txt:4: REF_SENSOR CAMERA 5 is not a camera "
                          "of cameras.txt"),
    "a sensor type LIDAR": ("rigs", b"1 1 CAMERA 1", b"1 1 LIDAR 1", "rigs.txt:4: expected REF_SENSOR TYPE as CAMERA "
                            "or IMU, got 'LIDAR'"),
}


@pytest.mark.parametrize("case", list(RIGS_FRAMES))
def test_a_rigs_or_frames_line_colmap_would_refuse_is_named(root, tmp_path, case):
    """Were 'Check failed: line_stream >> rig_from_world.rotation().w() >> ...' or 'unordered_map::at'."""
    stem, old, new, message = RIGS_FRAMES[case]
    out = tmp_path / "pycolmap"
    out.mkdir()
    pycolmap.Reconstruction(str(root / "sparse" / "0")).write_text(str(out))
    sub(stem, old, new)(out)
    with pytest.raises(DataError) as err:
        read_model(out)
    assert str(err.value).startswith(f"{out}/{message}"), str(err.value)
