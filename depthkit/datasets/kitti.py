"""KITTI depth completion folders (the `val_selection_cropped` layout and simpler copies of it).

    image/ or rgb/                    colour PNGs
    groundtruth/ or groundtruth_depth/  uint16 PNG, metres = value / 256 (0 = invalid)
    velodyne_raw/                     optional uint16 PNG sparse LiDAR input (-> Sample.sparse)
    intrinsics.json                   fx, fy, cx, cy (width/height optional: taken from the image),
                                      depth_scale (default 256), optional per-frame "frames"
    intrinsics/                       or per-frame .txt calibration: 9 numbers (K, row-major) or
                                      12 (P_rect 3x4); used when intrinsics.json has no values

Files are matched by name after normalising the devkit's tokens: `..._image_0000000005_image_02`,
`..._velodyne_raw_0000000005_image_02` and `..._groundtruth_depth_0000000005_image_02` are one
frame. `Sample.scene` is the frames.csv `scene` column, else the drive (`2011_09_26_drive_0002_sync`)
when the name holds one. KITTI frames are left as stored (protocol "ma" is refused).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.datasets.base import Dataset, Sample, apply_limit, check_protocol
from depthkit.datasets.layout import check_size, depth_scale, has_intrinsics, list_files, match_stems, read_meta, read_scenes
from depthkit.errors import DataError

_TOKENS = re.compile(r"_(velodyne_raw|groundtruth_depth|groundtruth|image)_(?=\d)")
_DRIVE = re.compile(r"^(\d{4}_\d{2}_\d{2}_drive_\d{4}_sync)")


def frame_key(stem: str) -> str:
    """The name shared by one frame's image, LiDAR and ground-truth files.

    >>> frame_key("2011_09_26_drive_0002_sync_groundtruth_depth_0000000005_image_02")
    '2011_09_26_drive_0002_sync_0000000005_image_02'
    """
    return _TOKENS.sub("_", stem, count=1)


def _by_key(files: dict[str, Path]) -> dict[str, Path]:
    return {frame_key(stem): p for stem, p in files.items()}


def read_calib_txt(path: Path, width: int, height: int) -> Intrinsics:
    """Intrinsics from a KITTI DC calibration text file: 9 numbers (K) or 12 (P_rect), row-major."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise DataError(f"{path}: cannot read calibration ({err.__class__.__name__})") from None
    text = re.sub(r"^[A-Za-z_0-9]+:", " ", text, flags=re.M)  # drop "P_rect_02:"-style prefixes
    try:
        values = [float(x) for x in text.split()]
    except ValueError:
        raise DataError(f"{path}: calibration must be 9 (K) or 12 (P_rect) numbers") from None
    if len(values) not in (9, 12):
        raise DataError(f"{path}: calibration must be 9 (K) or 12 (P_rect) numbers, got {len(values)}")
    m = np.asarray(values).reshape(3, -1)
    return Intrinsics(float(m[0, 0]), float(m[1, 1]), float(m[0, 2]), float(m[1, 2]), width, height)


@dataclass(frozen=True)
class KittiRecord:
    name: str
    scene: str | None
    rgb: Path
    gt: Path
    sparse: Path | None
    calib: Path | None


class KittiLoader:
    """Reads one `KittiRecord` into a `Sample`."""

    def __init__(self, root: Path, meta: dict[str, Any]):
        self.root = root
        self.meta = meta
        self.scale = depth_scale(meta, root, default=256.0)

    def intrinsics(self, rec: KittiRecord, width: int, height: int) -> Intrinsics:
        frames = self.meta.get("frames")
        data = frames.get(rec.name) if isinstance(frames, dict) else None
        if data is None and has_intrinsics(self.meta):
            data = self.meta
        if data is not None:
            data = {"width": width, "height": height, **data}
            return Intrinsics.from_dict(data, source=str(self.root / "intrinsics.json"))
        if rec.calib is not None:
            return read_calib_txt(rec.calib, width, height)
        raise DataError(f"{self.root}: no intrinsics for frame {rec.name!r} (expected intrinsics.json or intrinsics/<frame>.txt)")

    def __call__(self, rec: KittiRecord) -> Sample:
        from depthkit.io.images import read_depth, read_rgb

        rgb = read_rgb(rec.rgb)
        k = self.intrinsics(rec, rgb.shape[1], rgb.shape[0])
        check_size(rec.rgb, rgb.shape, k, "RGB image")
        gt = read_depth(rec.gt, self.scale, what="ground truth")
        check_size(rec.gt, gt.shape, k, "ground truth")
        sparse = None
        if rec.sparse is not None:
            sparse = read_depth(rec.sparse, self.scale, what="velodyne_raw")
            check_size(rec.sparse, sparse.shape, k, "velodyne_raw")
        return Sample(name=rec.name, rgb=rgb, gt=gt, intrinsics=k, scene=rec.scene, sparse=sparse, source=str(rec.rgb))


def _first_dir(root: Path, names: tuple[str, ...]) -> Path | None:
    return next((root / n for n in names if (root / n).is_dir()), None)


def open_kitti(path: str | Path, protocol: str = "auto", limit: int | None = None) -> Dataset:
    """Open a KITTI depth-completion folder (see the module docstring)."""
    check_protocol(protocol)
    root = Path(path)
    if protocol == "ma":
        raise DataError(f"{root}: protocol 'ma' is the NYU transform; KITTI frames take 'auto' or 'none'")
    rgb_dir = _first_dir(root, ("image", "rgb"))
    gt_dir = _first_dir(root, ("groundtruth", "groundtruth_depth"))
    if rgb_dir is None or gt_dir is None:
        raise DataError(f"{root}: not a KITTI depth-completion folder: expected image/ (or rgb/) and groundtruth/")
    rgb = list_files(rgb_dir, (".png",))
    gt = list_files(gt_dir, (".png",))
    rgb_keys, gt_keys = _by_key(rgb), _by_key(gt)
    keys = match_stems(rgb_keys, gt_keys, root)
    velo_dir = _first_dir(root, ("velodyne_raw",))
    velo = _by_key(list_files(velo_dir, (".png",))) if velo_dir else {}
    if velo_dir is not None:
        missing = [rgb_keys[k] for k in keys if k not in velo]
        if missing:
            raise DataError(f"{missing[0]}: has no matching velodyne_raw file in {velo_dir}")
    calib_dir = _first_dir(root, ("intrinsics", "calib"))
    calib = _by_key(list_files(calib_dir, (".txt",))) if calib_dir else {}
    meta = read_meta(root, required=not calib)
    scenes = read_scenes(root)
    records = []
    for key in keys:
        name = rgb_keys[key].stem
        drive = _DRIVE.match(name)
        scene = scenes.get(name) or (drive.group(1) if drive else None)
        records.append(KittiRecord(name, scene, rgb_keys[key], gt_keys[key], velo.get(key), calib.get(key)))
    return Dataset(root, "kitti", apply_limit(records, limit), KittiLoader(root, meta), protocol)
