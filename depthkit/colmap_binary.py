"""Structural check of a COLMAP binary model (cameras.bin, images.bin, points3D.bin, rigs.bin, frames.bin).

COLMAP's binary reader trusts every count it reads: a file cut short, emptied or overwritten reads
past its end without noticing (zeros or stale bytes), so pycolmap either accepts a damaged model
or, with a count of 10^12 read from garbage, loops and allocates for minutes. `check_binary_model`
walks each file's records as COLMAP writes them (`reconstruction_io_binary.cc`) before pycolmap
reads it: every count must fit in the bytes that are left, and the file must end exactly after its
last record. It reads headers and skips arrays, so it costs one pass over the file, no decoding.
Then the ids (pycolmap's own refusals named no file or record: 'Check failed: images_.emplace(...)'): each
CAMERA_ID, IMAGE_ID and POINT3D_ID once, an image's CAMERA_ID a camera of cameras.bin, a track element an
image of images.bin and one of its 2-D points, which observes that point (the tracks in numpy, in one pass).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.errors import DataError

#: COLMAP's "no 3-D point" POINT3D_ID of a 2-D point (uint64 max).
INVALID_POINT = 2**64 - 1
#: POINT3D_IDs are below this (COLMAP's are uint64, numbered from 1; below 2^53 a float64 holds them exactly).
POINT_ID_LIMIT = 2**53
_NONE = np.zeros(0, np.uint64)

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


@dataclass
class _Found:
    """The ids the walk met: camera id -> record, image id -> (record, CAMERA_ID, the 2-D points' POINT3D_IDs), and
    per 3-D point record its id and the offset and length of its track."""

    cameras: dict[int, int] = field(default_factory=dict)
    images: dict[int, tuple[int, int, np.ndarray]] = field(default_factory=dict)
    points: dict[int, int] = field(default_factory=dict)
    tracks: list[tuple[int, int, int]] = field(default_factory=list)  # (POINT3D_ID, offset, elements)


def _twice(r: _Reader, what: str, ident: int, seen: dict[int, Any]) -> None:
    if ident in seen:
        first = seen[ident][0] if isinstance(seen[ident], tuple) else seen[ident]
        raise DataError(f"{r.path}: {r.what} has {what} {ident}, as record {first} has; expected each {what} once")


def _cameras(r: _Reader, found: _Found) -> None:
    n = r.count("Q", 24, "cameras")
    for i in range(n):
        r.what = f"camera record {i + 1} of {n}"
        cid, model, _, _ = r.take("IiQQ")
        if model not in CAMERA_PARAMS:
            raise r.fail(f"{r.what} has camera model id {model} (COLMAP's ids are 0..{max(CAMERA_PARAMS)})")
        r.skip(8 * CAMERA_PARAMS[model])
        _twice(r, "CAMERA_ID", cid, found.cameras)
        found.cameras[cid] = i + 1


def _images(r: _Reader, found: _Found) -> None:
    n = r.count("Q", 73, "images")
    for i in range(n):
        r.what = f"image record {i + 1} of {n}"
        (iid,) = r.take("I")
        r.skip(7 * 8)  # cam_from_world (qw qx qy qz tx ty tz)
        (cid,) = r.take("I")
        r.name()
        k = r.count("Q", 24, "2-D points")
        refs = np.frombuffer(r.data, "<u8", count=3 * k, offset=r.pos).reshape(-1, 3)[:, 2] if k else _NONE
        r.skip(24 * k)
        _twice(r, "IMAGE_ID", iid, found.images)
        found.images[iid] = (i + 1, cid, refs)


_POINT_HEAD = struct.Struct("<Q35xQ")  # POINT3D_ID, (xyz, rgb, error), track length: 51 bytes


def _points(r: _Reader, found: _Found) -> None:
    """The 3-D point records, one struct read each (a model holds 10^5 to 10^6 of them)."""
    n = r.count("Q", 51, "3-D points")
    data, size, head = r.data, len(r.data), _POINT_HEAD.size
    for i in range(n):
        if r.pos + head > size:
            r.what = f"3-D point record {i + 1} of {n}"
            raise r.fail(f"it ends inside {r.what} at byte {size}")
        pid, k = _POINT_HEAD.unpack_from(data, r.pos)
        r.pos += head
        if 8 * k > size - r.pos:
            r.what = f"3-D point record {i + 1} of {n}"
            raise r.fail(f"{r.what} says {k} track elements, but only {size - r.pos} bytes follow")
        found.tracks.append((pid, r.pos, k))
        r.pos += 8 * k
        if pid >= POINT_ID_LIMIT:
            raise DataError(f"{r.path}: 3-D point record {i + 1} of {n} has POINT3D_ID {pid}; expected an id below "
                            f"2^53 (COLMAP numbers its points from 1; garbage or another format?)")
        if pid in found.points:
            r.what = f"3-D point record {i + 1} of {n}"
            _twice(r, "POINT3D_ID", pid, found.points)
        found.points[pid] = i + 1


def _rigs(r: _Reader, found: _Found) -> None:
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


def _frames(r: _Reader, found: _Found) -> None:
    n = r.count("Q", 68, "frames")
    for i in range(n):
        r.what = f"frame record {i + 1} of {n}"
        r.skip(4 + 4 + 7 * 8)  # frame id, rig id, rig_from_world
        r.skip(16 * r.count("I", 16, "data ids"))


WALKERS = {"cameras": _cameras, "images": _images, "points3D": _points, "rigs": _rigs, "frames": _frames}


def _first_bad_element(found: _Found, track: np.ndarray, owner_id: np.ndarray) -> int:
    """The first track element (row of `track`, IMAGE_ID and POINT2D_IDX) whose image, 2-D point or its POINT3D_ID
    (`owner_id`, the element's point, or none) the images do not hold; -1 for none."""
    known = np.array(sorted(found.images), dtype=np.int64)
    if not known.size:
        return 0
    slot = np.clip(np.searchsorted(known, track[:, 0]), 0, len(known) - 1)
    counts = np.array([len(found.images[int(i)][2]) for i in known], dtype=np.int64)
    bad = (known[slot] != track[:, 0]) | (track[:, 1] >= counts[slot])
    if bad.any():
        return int(np.argmax(bad))
    refs = np.concatenate([found.images[int(i)][2] for i in known])[(np.cumsum(counts) - counts)[slot] + track[:, 1]]
    wrong = np.flatnonzero((refs != INVALID_POINT) & (refs != owner_id))
    return int(wrong[0]) if wrong.size else -1


def _cross_check(folder: Path, found: _Found, data: bytes) -> None:
    """Each image's CAMERA_ID a camera of cameras.bin; each track element an image of images.bin and one of its 2-D
    points, which observes this point (or none: COLMAP fills it). `data` is points3D.bin."""
    images, points = folder / "images.bin", folder / "points3D.bin"
    for iid, (record, cid, _) in found.images.items():
        if cid not in found.cameras:
            raise DataError(f"{images}: image record {record} (IMAGE_ID {iid}) names CAMERA_ID {cid}, which "
                            f"cameras.bin does not hold; expected a camera of the model")
    if not found.tracks:
        return
    pid = np.array([t[0] for t in found.tracks], dtype=np.uint64)  # COLMAP's ids are uint64
    offset, length = (np.array([t[i] for t in found.tracks], dtype=np.int64) for i in (1, 2))
    size = 8 * length
    at = np.repeat(offset, size) + np.arange(int(size.sum())) - np.repeat(np.cumsum(size) - size, size)
    track = np.frombuffer(data, np.uint8)[at].view("<u4").reshape(-1, 2).astype(np.int64)
    owner = np.repeat(np.arange(len(pid)), length)
    e = _first_bad_element(found, track, pid[owner])
    if e < 0:
        return
    iid, idx = (int(v) for v in track[e])
    where = f"{points}: 3-D point record {owner[e] + 1} (POINT3D_ID {pid[owner[e]]}): its track names"
    if iid not in found.images:
        raise DataError(f"{where} IMAGE_ID {iid}, which images.bin does not hold; expected an image of the model")
    refs = found.images[iid][2]
    if idx >= len(refs):
        raise DataError(f"{where} 2-D point {idx} of image {iid}, which has {len(refs)} 2-D point(s) in "
                        f"images.bin; expected an index 0 to {len(refs) - 1}")
    raise DataError(f"{where} 2-D point {idx} of image {iid}, which observes 3-D point {int(refs[idx])} in "
                    f"images.bin; expected the two files to agree")


def check_binary_model(folder: str | Path) -> None:
    """A one-line DataError for the first `.bin` file of `folder` whose records do not fill it exactly, for an id
    listed twice, and for an image or track that names what the model does not hold."""
    folder = Path(folder)
    found = _Found()
    points = b""
    for stem, walk in WALKERS.items():
        path = folder / f"{stem}.bin"
        if not path.is_file():
            continue
        reader = _Reader(path)
        walk(reader, found)
        reader.done()
        points = reader.data if stem == "points3D" else points
    if (folder / "cameras.bin").is_file() and (folder / "images.bin").is_file():
        _cross_check(folder, found, points)
