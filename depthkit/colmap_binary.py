"""Structural check of a COLMAP binary model (cameras.bin, images.bin, points3D.bin, rigs.bin, frames.bin).

COLMAP's binary reader trusts every count it reads: a file cut short, emptied or overwritten reads
past its end without noticing (zeros or stale bytes), so pycolmap either accepts a damaged model
or, with a count of 10^12 read from garbage, loops and allocates for minutes. `check_binary_model`
walks each file's records as COLMAP writes them (`reconstruction_io_binary.cc`) before pycolmap
reads it: every count must fit in the bytes that are left, and the file must end exactly after its
last record. It reads headers and skips arrays, so it costs one pass over the file, no decoding.
"""
from __future__ import annotations

import struct
from pathlib import Path

from depthkit.errors import DataError

#: COLMAP 4's camera models: name -> (`pycolmap.CameraModelId`, the names of its PARAMS, `Camera.params_info`).
CAMERA_MODELS: dict[str, tuple[int, tuple[str, ...]]] = {
    "SIMPLE_PINHOLE": (0, ("f", "cx", "cy")),
    "PINHOLE": (1, ("fx", "fy", "cx", "cy")),
    "SIMPLE_RADIAL": (2, ("f", "cx", "cy", "k")),
    "RADIAL": (3, ("f", "cx", "cy", "k1", "k2")),
    "OPENCV": (4, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")),
    "OPENCV_FISHEYE": (5, ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4")),
    "FULL_OPENCV": (6, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")),
    "FOV": (7, ("fx", "fy", "cx", "cy", "omega")),
    "SIMPLE_RADIAL_FISHEYE": (8, ("f", "cx", "cy", "k")),
    "RADIAL_FISHEYE": (9, ("f", "cx", "cy", "k1", "k2")),
    "THIN_PRISM_FISHEYE": (10, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "sx1", "sy1")),
    "RAD_TAN_THIN_PRISM_FISHEYE": (11, ("fx", "fy", "cx", "cy", "k0", "k1", "k2", "k3", "k4", "k5", "p0", "p1",
                                        "s0", "s1", "s2", "s3")),
    "SIMPLE_DIVISION": (12, ("f", "cx", "cy", "k")),
    "DIVISION": (13, ("fx", "fy", "cx", "cy", "k")),
    "SIMPLE_FISHEYE": (14, ("f", "cx", "cy")),
    "FISHEYE": (15, ("fx", "fy", "cx", "cy")),
    "EUCM": (16, ("fx", "fy", "cx", "cy", "alpha", "beta")),
    "EQUIRECTANGULAR": (17, ("w", "h")),
}
#: Parameters of each COLMAP camera model id.
CAMERA_PARAMS = {model_id: len(params) for model_id, params in CAMERA_MODELS.values()}


class _Reader:
    """Walks a little-endian file; every read past the end is a DataError naming the file and the record."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self.data = path.read_bytes()
        except OSError as err:
            why = err.strerror or type(err).__name__
            raise DataError(f"{path}: cannot read the COLMAP model file ({why})") from None
        self.pos = 0
        self.what = "its record count"

    def fail(self, why: str) -> DataError:
        return DataError(f"{self.path}: not a COLMAP binary model file as COLMAP writes it: {why} (cut short, "
                         f"overwritten or not a {self.path.name}?)")

    def take(self, fmt: str) -> tuple:
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.data):
            raise self.fail(f"it ends inside {self.what} at byte {len(self.data)}")
        out = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += size
        return out

    def skip(self, n: int) -> None:
        if self.pos + n > len(self.data):
            raise self.fail(f"it ends inside {self.what} at byte {len(self.data)}")
        self.pos += n

    def count(self, fmt: str, smallest: int, what: str) -> int:
        """A count, refused when that many records of at least `smallest` bytes cannot fit in what is left."""
        (n,) = self.take(fmt)
        if n * smallest > len(self.data) - self.pos:
            raise self.fail(f"{self.what} says {n} {what}, but only {len(self.data) - self.pos} bytes follow")
        return int(n)

    def name(self) -> None:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise self.fail(f"{self.what}: its name has no terminating NUL byte")
        self.pos = end + 1

    def done(self) -> None:
        if self.pos != len(self.data):
            raise self.fail(f"{len(self.data) - self.pos} bytes follow its last record")


def _cameras(r: _Reader) -> None:
    n = r.count("Q", 24, "cameras")
    for i in range(n):
        r.what = f"camera record {i + 1} of {n}"
        _, model, _, _ = r.take("IiQQ")
        if model not in CAMERA_PARAMS:
            raise r.fail(f"{r.what} has camera model id {model} (COLMAP's ids are 0..{max(CAMERA_PARAMS)})")
        r.skip(8 * CAMERA_PARAMS[model])


def _images(r: _Reader) -> None:
    n = r.count("Q", 73, "images")
    for i in range(n):
        r.what = f"image record {i + 1} of {n}"
        r.skip(4 + 7 * 8 + 4)  # id, cam_from_world (qw qx qy qz tx ty tz), camera id
        r.name()
        r.skip(24 * r.count("Q", 24, "2-D points"))


def _points(r: _Reader) -> None:
    n = r.count("Q", 51, "3-D points")
    for i in range(n):
        r.what = f"3-D point record {i + 1} of {n}"
        r.skip(8 + 24 + 3 + 8)  # id, xyz, rgb, error
        r.skip(8 * r.count("Q", 8, "track elements"))


def _rigs(r: _Reader) -> None:
    n = r.count("Q", 8, "rigs")
    for i in range(n):
        r.what = f"rig record {i + 1} of {n}"
        _, sensors = r.take("II")
        if sensors > 0:
            r.skip(8)  # reference sensor (type, id)
        for _ in range(max(sensors - 1, 0)):
            r.skip(8)
            (has_pose,) = r.take("B")
            if has_pose:
                r.skip(7 * 8)


def _frames(r: _Reader) -> None:
    n = r.count("Q", 68, "frames")
    for i in range(n):
        r.what = f"frame record {i + 1} of {n}"
        r.skip(4 + 4 + 7 * 8)  # frame id, rig id, rig_from_world
        r.skip(16 * r.count("I", 16, "data ids"))


WALKERS = {"cameras": _cameras, "images": _images, "points3D": _points, "rigs": _rigs, "frames": _frames}


def check_binary_model(folder: str | Path) -> None:
    """A one-line DataError for the first `.bin` file of `folder` whose records do not fill it exactly."""
    folder = Path(folder)
    for stem, walk in WALKERS.items():
        path = folder / f"{stem}.bin"
        if not path.is_file():
            continue
        reader = _Reader(path)
        walk(reader)
        reader.done()
