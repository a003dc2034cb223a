"""Hostile COLMAP models (binary and text) read through `batch --dataset MODEL` and `open_dataset`.

Each case was a defect before: an image name that is not UTF-8 was 'internal error (UnicodeDecodeError)', an empty
or '.' name 'internal error (ValueError: PosixPath('.') has an empty name)'.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from cli_result import one_line  # noqa: E402
from click.testing import CliRunner  # noqa: E402

from depthkit.cli.main import main  # noqa: E402
from depthkit.colmap_model import CameraInfo, ImageInfo, write_text_model  # noqa: E402
from depthkit.datasets import open_dataset  # noqa: E402
from depthkit.errors import DataError  # noqa: E402

W, H, F = 48, 36, 40.0
XYZ = np.array([[0.0, 0.0, 2.0], [0.2, 0.1, 2.5], [-0.3, 0.2, 3.0], [0.1, -0.2, 2.2]])


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """text/ and bin/: images/ (2 frames) and sparse/0 of a 2-image, 4-point model (binary: COLMAP 4's five files)."""
    from depthkit.io.images import write_png

    root = tmp_path_factory.mktemp("hostile-colmap")
    images, observations = [], []
    for i, tx in enumerate((0.0, 0.1)):
        w2c = np.eye(4)
        w2c[0, 3] = -tx
        cam = XYZ + w2c[:3, 3]
        uv = F * cam[:, :2] / cam[:, 2:] + [W / 2, H / 2]
        observations.append(np.column_stack([uv, np.arange(len(XYZ))]))
        images.append(ImageInfo(i + 1, f"f{i}.png", 1, w2c))
    text = root / "text"
    write_text_model(text / "sparse" / "0", [CameraInfo(1, "PINHOLE", W, H, (F, F, W / 2, H / 2))], images, XYZ,
                     observations)
    (text / "images").mkdir()
    for i in range(2):
        write_png(text / "images" / f"f{i}.png", np.full((H, W, 3), 60 + 40 * i, np.uint8))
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
