"""The structural check of COLMAP binary models: a damaged file is one line naming it, before pycolmap reads it."""
from __future__ import annotations

import shutil
import struct
import time
from collections.abc import Callable

import pytest

pycolmap = pytest.importorskip("pycolmap")

import numpy as np  # noqa: E402

from depthkit.colmap_binary import check_binary_model  # noqa: E402
from depthkit.colmap_model import CameraInfo, ImageInfo, read_model, write_text_model  # noqa: E402
from depthkit.errors import DataError  # noqa: E402


@pytest.fixture(scope="module")
def binary(tmp_path_factory):
    """A model of 2 images and 4 points as COLMAP 4 writes it (cameras, images, points3D, rigs, frames .bin)."""
    root = tmp_path_factory.mktemp("model")
    xyz = np.array([[0.0, 0.0, 2.0], [0.2, 0.1, 2.5], [-0.3, 0.2, 3.0], [0.1, -0.2, 2.2]])
    images, observations = [], []
    for i, tx in enumerate((0.0, 0.1)):
        w2c = np.eye(4)
        w2c[0, 3] = -tx
        cam = xyz + w2c[:3, 3]
        uv = 40.0 * cam[:, :2] / cam[:, 2:] + [24.5, 18.5]
        observations.append(np.column_stack([uv, np.arange(len(xyz))]))
        images.append(ImageInfo(i + 1, f"f{i}.png", 1, w2c))
    write_text_model(root / "text", [CameraInfo(1, "PINHOLE", 48, 36, (40.0, 40.0, 24.5, 18.5))], images, xyz,
                     observations)
    out = root / "bin"
    out.mkdir()
    pycolmap.Reconstruction(str(root / "text")).write_binary(str(out))
    return out


@pytest.fixture
def model(binary, tmp_path):
    return shutil.copytree(binary, tmp_path / "m")


def test_a_model_as_colmap_writes_it_passes(model):
    assert sorted(p.name for p in model.iterdir()) == ["cameras.bin", "frames.bin", "images.bin", "points3D.bin",
                                                        "rigs.bin"]
    check_binary_model(model)


CUTS = {
    "emptied": (lambda b: b"", r"it ends inside its record count at byte 0"),
    "last byte cut": (lambda b: b[:-1], r"(it ends inside|.* but only \d+ bytes follow)"),
    "half": (lambda b: b[: len(b) // 2], r"(it ends inside|.* but only \d+ bytes follow)"),
    "count 10^12": (lambda b: struct.pack("<Q", 10**12) + b[8:], r"its record count says 1000000000000 .*, but only"),
    "trailing bytes": (lambda b: b + b"\0" * 5, r"5 bytes follow its last record"),
}


@pytest.mark.parametrize("stem", ["cameras", "images", "points3D", "rigs", "frames"])
@pytest.mark.parametrize("cut", list(CUTS))
def test_a_damaged_file_is_named_with_what_is_wrong(model, stem, cut):
    path = model / f"{stem}.bin"
    damage, message = CUTS[cut]
    path.write_bytes(damage(path.read_bytes()))
    with pytest.raises(DataError, match=rf"{stem}\.bin: not a COLMAP binary model file as COLMAP writes it: {message}"):
        check_binary_model(model)


def test_an_emptied_points3d_is_refused_at_once(model):
    """Before, pycolmap read a count from the empty stream and was still reading after 90 s."""
    (model / "points3D.bin").write_bytes(b"")
    t0 = time.perf_counter()
    with pytest.raises(DataError, match=r"points3D\.bin: not a COLMAP binary"):
        read_model(model)
    assert time.perf_counter() - t0 < 5


def test_an_unknown_camera_model_id(model):
    path = model / "cameras.bin"
    data = bytearray(path.read_bytes())
    struct.pack_into("<i", data, 12, 99)
    path.write_bytes(bytes(data))
    with pytest.raises(DataError, match=r"camera record 1 of 1 has camera model id 99"):
        check_binary_model(model)


# -- ids (pycolmap refused these with 'Check failed: images_.emplace(...)', 'Image with ID 9 does not exist' or
# 'vector::_M_range_check: __n (which is 17) >= this->size()', naming no file or record) ---------------------------
def _second_image(data: bytes) -> int:
    """The offset of the second record of images.bin (count; id, 7 doubles, camera id, name, 2-D points)."""
    off = data.index(b"\0", 8 + 4 + 56 + 4) + 1
    return off + 8 + 24 * struct.unpack_from("<Q", data, off)[0]


def _first_track(data: bytes) -> int:
    """The offset of the first track element of points3D.bin (count; id, xyz, rgb, error, track length)."""
    return 8 + 8 + 24 + 3 + 8 + 8


def _dup_camera(data: bytes) -> bytes:
    return struct.pack("<Q", 2) + data[8:] + data[8:]


def _patch(fmt: str, offset: Callable[[bytes], int], value: int) -> Callable[[bytes], bytes]:
    def edit(data: bytes) -> bytes:
        out = bytearray(data)
        struct.pack_into(fmt, out, offset(data), value)
        return bytes(out)
    return edit


IDS = {
    "camera twice": ("cameras", _dup_camera, r"cameras\.bin: camera record 2 of 2 has CAMERA_ID 1, as record 1 has; "
                     r"expected each CAMERA_ID once"),
    "image twice": ("images", _patch("<I", _second_image, 1), r"images\.bin: image record 2 of 2 has IMAGE_ID 1, as "
                    r"record 1 has"),
    "unknown camera": ("images", _patch("<I", lambda d: 8 + 4 + 56, 7), r"images\.bin: image record 1 \(IMAGE_ID 1\) "
                       r"names CAMERA_ID 7, which cameras\.bin does not hold"),
    "point twice": ("points3D", _patch("<Q", lambda d: 8 + 51 + 16, 1), r"points3D\.bin: 3-D point record 2 of 4 has "
                    r"POINT3D_ID 1, as record 1 has"),
    "point id 2^63": ("points3D", _patch("<Q", lambda d: 8, 2**63 + 5), r"points3D\.bin: 3-D point record 1 of 4 has "
                      r"POINT3D_ID 9223372036854775813; expected an id below 2\^53"),
    "track of image 9": ("points3D", _patch("<I", _first_track, 9), r"points3D\.bin: 3-D point record 1 \(POINT3D_ID "
                         r"1\): its track names IMAGE_ID 9, which images\.bin does not hold"),
    "POINT2D_IDX 17": ("points3D", _patch("<I", lambda d: _first_track(d) + 4, 17), r"its track names 2-D point 17 of "
                       r"image 1, which has 4 2-D point\(s\) in images\.bin; expected an index 0 to 3"),
    "another point's 2-D point": ("points3D", _patch("<I", lambda d: _first_track(d) + 4, 1), r"its track names 2-D "
                                  r"point 1 of image 1, which observes 3-D point 2 in images\.bin"),
}


@pytest.mark.parametrize("case", list(IDS))
def test_an_id_listed_twice_or_naming_nothing_is_named_by_file_and_record(model, case):
    stem, damage, message = IDS[case]
    path = model / f"{stem}.bin"
    path.write_bytes(damage(path.read_bytes()))
    with pytest.raises(DataError, match=message):
        read_model(model)
