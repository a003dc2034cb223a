"""Hostile COLMAP models (binary and text) read through `batch --dataset MODEL` and `open_dataset`.

Each case was a defect before: an image name that is not UTF-8 was 'internal error (UnicodeDecodeError)', an empty
or '.' name 'internal error (ValueError: PosixPath('.') has an empty name)'; an image observing a 3-D point id that
points3D does not hold was given another point's depth with exit 0; a bad pose in COLMAP 4's frames.bin was blamed on
images.bin; two images of one frame name were not named; a folder holding the model as .bin and as .txt files that
disagree was read from the .bin files with exit 0 (the .txt edits silently ignored).
"""
from __future__ import annotations

import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from cli_result import one_line  # noqa: E402
from click.testing import CliRunner  # noqa: E402
from colmap_frame import XYZ, F, H, W, write_two_image_model  # noqa: E402

from depthkit.cli.main import main  # noqa: E402
from depthkit.colmap_model import read_model  # noqa: E402
from depthkit.datasets import open_dataset  # noqa: E402
from depthkit.errors import DataError  # noqa: E402


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """text/ and bin/: images/ (2 frames) and sparse/0 of a 2-image, 4-point model (binary: COLMAP 4's five files)."""
    root = tmp_path_factory.mktemp("hostile-colmap")
    text = root / "text"
    write_two_image_model(text)
    binary = root / "bin"
    shutil.copytree(text, binary)
    shutil.rmtree(binary / "sparse" / "0")
    (binary / "sparse" / "0").mkdir()
    pycolmap.Reconstruction(str(text / "sparse" / "0")).write_binary(str(binary / "sparse" / "0"))
    (root / "linear.yaml").write_text("stages:\n  - {stage: predict, plugin: linear}\n")
    return root


@pytest.fixture
def model(built, tmp_path):
    """A fresh copy: model("text") or model("bin") is the dataset root; its sparse/0 is the model folder."""
    return lambda kind: shutil.copytree(built / kind, tmp_path / kind)


def batch(built: Path, data: Path, out: Path):
    return CliRunner().invoke(main, ["-q", "batch", str(built / "linear.yaml"), "--dataset", str(data), "--sampler",
                                     "dataset", "--no-meshes", "--out", str(out)])


def _replace(path: Path, old: bytes, new: bytes) -> None:
    data = path.read_bytes()
    assert data.count(old) == 1, (path, old)
    path.write_bytes(data.replace(old, new))


def _contents(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# -- image names ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind, old, new", [("bin", b"f1.png\0", b"f\xff1.png\0"),
                                            ("text", b" f1.png\n", b" f\xff1.png\n")])
def test_a_name_that_is_not_utf8_is_one_line_naming_the_file_and_image(built, model, tmp_path, kind, old, new):
    """Was 'internal error (UnicodeDecodeError: 'utf-8' codec can't decode byte 0xff ...)' (pybind11 decodes it)."""
    root = model(kind)
    listing = root / "sparse" / "0" / f"images.{'bin' if kind == 'bin' else 'txt'}"
    _replace(listing, old, new)
    before = _contents(root)
    one_line(batch(built, root, tmp_path / "out"), 1,
             f"{listing}: image 2: its name b'f\\xff1.png' is not UTF-8 text (byte 1: b'\\xff')")
    assert not (tmp_path / "out").exists() and _contents(root) == before


@pytest.mark.parametrize("kind, old, new, shown", [("bin", b"f1.png\0", b"\0", "''"),
                                                   ("text", b" f1.png\n", b" .\n", "'.'"),
                                                   ("text", b" f1.png\n", b" sub/..\n", "'sub/..'")])
def test_a_name_that_names_no_file_is_refused(model, kind, old, new, shown):
    """Was 'internal error (ValueError: PosixPath('.') has an empty name)' (the frame name of '' or '.')."""
    root = model(kind)
    listing = root / "sparse" / "0" / f"images.{'bin' if kind == 'bin' else 'txt'}"
    _replace(listing, old, new)
    with pytest.raises(DataError) as err:
        open_dataset(root)
    assert str(err.value).startswith(f"{listing}: image 2 is named {shown}, which names no file; expected the "
                                     f"image's path relative to the image folder"), str(err.value)


@pytest.mark.parametrize("kind, old, new, names", [("bin", b"f1.png\0", b"f0.png\0", "('f0.png' and 'f0.png')"),
                                                   ("text", b" f1.png\n", b" f0.jpg\n", "('f0.jpg' and 'f0.png')")])
def test_two_images_of_one_frame_name_are_named(model, kind, old, new, names):
    """Said only 'two images give the same frame name', not which: now the frame and both image names."""
    root = model(kind)
    _replace(root / "sparse" / "0" / f"images.{'bin' if kind == 'bin' else 'txt'}", old, new)
    with pytest.raises(DataError) as err:
        open_dataset(root)
    assert str(err.value) == (f"{root / 'sparse' / '0'}: two images give the frame name 'f0' {names}; image names "
                              f"must differ by more than the suffix")


# -- observations ---------------------------------------------------------------------------------------------------
def _observe_missing_point(sparse: Path) -> None:
    """Image 1 (f0.png) gets one more 2-D point, observing 3-D point 99, which points3D.txt does not hold."""
    lines = (sparse / "images.txt").read_text().splitlines()
    data = [i for i, ln in enumerate(lines) if ln and not ln.startswith("#")]
    lines[data[1]] += " 30.5 20.5 99"
    (sparse / "images.txt").write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("kind", ["text", "bin"])
def test_an_observation_of_a_point_the_model_lacks_is_refused(built, model, tmp_path, kind):
    """pycolmap keeps such a 2-D point's POINT3D_ID; `ColmapModel.rows` then found the row of the nearest id (the last
    point), so frame f0 was given a sample of a point it never observed, exit 0."""
    root = model("text")
    _observe_missing_point(root / "sparse" / "0")
    if kind == "bin":  # pycolmap writes the same dangling id into images.bin
        rec = pycolmap.Reconstruction(str(root / "sparse" / "0"))
        for p in (root / "sparse" / "0").iterdir():
            p.unlink()
        rec.write_binary(str(root / "sparse" / "0"))
    suffix = "bin" if kind == "bin" else "txt"
    one_line(batch(built, root, tmp_path / "out"), 1,
             f"{root / 'sparse' / '0' / f'images.{suffix}'}: image 1 (f0.png) observes 3-D point 99, which "
             f"points3D.{suffix} does not hold (1 such observation(s))")
    assert not (tmp_path / "out").exists()


def test_the_model_as_written_gives_each_frame_its_own_observations(model):
    """The control for the case above: f0 observes the 4 points, each sample at its own projection and depth."""
    ds = open_dataset(model("bin"))
    sample = ds[0]
    assert sample.name == "f0" and np.count_nonzero(sample.sparse) == 4
    assert np.allclose(np.sort(sample.sparse[sample.sparse > 0]), np.sort(XYZ[:, 2]), atol=1e-6)


# -- poses ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("quat, norm", [((0.0, 0.0, 0.0, 0.0), "norm 0"), ((float("nan"), 0.0, 0.0, 0.0), "norm nan")])
def test_a_bad_pose_in_frames_bin_names_frames_bin(model, quat, norm):
    """COLMAP 4 reads an image's pose from its frame (frames.bin: count, frame id, rig id, QW QX QY QZ, ...); the
    message named images.bin, whose pose COLMAP does not read."""
    root = model("bin")
    frames = root / "sparse" / "0" / "frames.bin"
    data = bytearray(frames.read_bytes())
    struct.pack_into("<4d", data, 16, *quat)
    frames.write_bytes(bytes(data))
    with pytest.raises(DataError) as err:
        read_model(root / "sparse" / "0")
    assert str(err.value).startswith(f"{frames}: the frame of image 1 (f0.png): the rotation quaternion (QW QX QY QZ) "
                                     f"[{quat[0]}, 0.0, 0.0, 0.0] has {norm}"), str(err.value)


# -- a model held twice ---------------------------------------------------------------------------------------------
def test_bin_and_txt_files_that_disagree_are_refused_and_the_same_model_twice_is_read(built, model, tmp_path):
    """Both sets (`colmap model_converter` into the model's own folder): the .bin files were read and a .txt edited
    since was ignored, exit 0. Now they must hold the same model."""
    root = model("bin")
    sparse = root / "sparse" / "0"
    pycolmap.Reconstruction(str(sparse)).write_text(str(sparse))
    assert read_model(sparse).cameras[1].params == (F, F, W / 2, H / 2)  # the same model twice: fine
    _replace(sparse / "cameras.txt", f"{W} {H} 40".encode(), f"{W} {H} 20".encode())
    before = _contents(root)
    one_line(batch(built, root, tmp_path / "out"), 1,
             f"{sparse}: holds the model twice, as .bin and as .txt files, and they disagree (camera 1: PINHOLE 48x36 "
             f"[40.0, 40.0, 24.0, 18.0] in cameras.bin, PINHOLE 48x36 [20.0, 40.0, 24.0, 18.0] in cameras.txt); "
             f"COLMAP reads the .bin files")
    assert not (tmp_path / "out").exists() and _contents(root) == before
    (sparse / "cameras.txt").write_text((sparse / "cameras.txt").read_text().replace(f"{W} {H} 20", f"{W} {H} 40"))
    lines = (sparse / "points3D.txt").read_text().splitlines()
    row = next(i for i, ln in enumerate(lines) if ln.startswith("4 "))
    lines[row] = " ".join(["4", "0.5", *lines[row].split()[2:]])
    (sparse / "points3D.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"and they disagree \(3-D point 4: \[0.1, -0.2, 2.2\] in points3D.bin, "
                                        r"\[0.5, -0.2, 2.2\] in points3D.txt\)"):
        read_model(sparse)
