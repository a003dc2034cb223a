"""KITTI depth completion: the `val_selection_cropped` layout (and simpler copies of it) and the official trees.

The `val_selection_cropped` layout (`data_depth_selection/depth_selection/val_selection_cropped/`):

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
when the name holds one. Frames are left as stored under "auto"/"none"; protocol "kitti"
gives the benchmark's bottom-centre 1216×352 crop (`depthkit.datasets.transforms.kitti_crop`);
"ma" is refused.

The official trees (`open_kitti_tree`), as the devkit's `data_depth_annotated.zip` and
`data_depth_velodyne.zip` unpack beside the KITTI raw data:

    ROOT/data_depth_annotated/{train,val}/<drive>/proj_depth/groundtruth/image_0{2,3}/<frame>.png
    ROOT/data_depth_velodyne/{train,val}/<drive>/proj_depth/velodyne_raw/image_0{2,3}/<frame>.png
    ROOT/<raw>/<date>/<drive>/image_0{2,3}/data/<frame>.png   colour, <raw> one of RAW_DIRS (or none)
    ROOT/<raw>/<date>/calib_cam_to_cam.txt                    P_rect_02 / P_rect_03 give the intrinsics

(the colour images may also sit inside the depth trees' drive folders, `<drive>/image_0X/data/`, and
the calibration in the drive folder). The split is `val` when present, else `train`; a path to one
split folder (`.../data_depth_annotated/val`) works too. Frames are named
`<drive>_<frame>_image_0X` like `val_selection_cropped`'s, scene = drive.
"""
from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.datasets.base import Dataset, Sample, apply_limit, check_protocol, read_own_sparse
from depthkit.datasets.layout import (
    check_dataset_depth,
    check_size,
    depth_scale,
    has_intrinsics,
    header_check,
    list_files,
    match_stems,
    read_meta,
    read_scenes,
)
from depthkit.errors import DataError, UsageError
from depthkit.numbers import decimal_float, parse_number

#: KITTI's depth PNG convention: metres = value / 256 (0 = invalid).
KITTI_DEPTH_SCALE = 256.0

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
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise DataError(f"{path}: cannot read calibration ({err.__class__.__name__})") from None
    text = re.sub(r"^[A-Za-z_0-9]+:", " ", text, flags=re.M)  # drop "P_rect_02:"-style prefixes
    bad = [x for x in text.split() if parse_number(x, whole=False) is None or not np.isfinite(float(x))]
    if bad:
        raise DataError(f"{path}: calibration must be 9 (K) or 12 (P_rect) finite decimal numbers, got {bad[0]!r}")
    values = [decimal_float(x) for x in text.split()]
    if len(values) not in (9, 12):
        raise DataError(f"{path}: calibration must be 9 (K) or 12 (P_rect) numbers, got {len(values)}")
    return _camera_matrix(values, width, height, str(path))


def _camera_matrix(values: list[float], width: int, height: int, source: str) -> Intrinsics:
    """Intrinsics from a row-major 3x3 K or 3x4 P; bad values (NaN, fx <= 0, ...) are DataErrors naming `source`."""
    m = check_pinhole(values, source)
    return Intrinsics.from_dict({"fx": float(m[0, 0]), "fy": float(m[1, 1]), "cx": float(m[0, 2]), "cy": float(m[1, 2]),
                                 "width": width, "height": height}, source=source)


def check_pinhole(values: list[float], source: str) -> np.ndarray:
    """The 3x3 or 3x4 row-major matrix of `values` (a K or a P_rect), or a DataError naming `source` unless its
    left 3x3 block is a pinhole camera matrix: last row (0, 0, 1), no skew. A transposed K (cx, cy in the last
    row) was read as a principal point of (0, 0), and a skew was dropped, silently."""
    from depthkit.camera import _check_camera_matrix

    m = np.asarray(values, dtype=np.float64).reshape(3, -1)
    what = "K (9 numbers, row-major)" if m.shape[1] == 3 else "P_rect (12 numbers, row-major)"
    entries = "2 and 4" if m.shape[1] == 3 else "2 and 5"
    _check_camera_matrix(m[:, :3], source, what, entries)
    return m


def read_sized_rgb(path: Path, intrinsics_of: Callable[[int, int], Intrinsics]) -> tuple[np.ndarray, Intrinsics]:
    """(RGB, intrinsics) of a frame whose intrinsics may take their size from the image (`intrinsics_of(w, h)`).

    The intrinsics are made from the size the image's header states and checked against it before it is
    decoded (a stated width/height that differs, or a calibration no camera of that size has, fails in a
    second), and against the decoded size after; the ground truth and LiDAR are then checked against them
    before they are decoded."""
    from depthkit.io.images import read_rgb

    def check(shape: tuple[int, int]) -> None:
        check_size(path, shape, intrinsics_of(shape[1], shape[0]), "RGB image")

    rgb = read_rgb(path, check)
    return rgb, intrinsics_of(rgb.shape[1], rgb.shape[0])


@dataclass(frozen=True)
class KittiRecord:
    name: str
    scene: str | None
    rgb: Path
    gt: Path
    sparse: Path | None
    calib: Path | None


def kitti_sample(rec: Any, rgb: np.ndarray, gt: np.ndarray | None, sparse: np.ndarray | None, k: Intrinsics,
                 protocol: str, scale: float = KITTI_DEPTH_SCALE) -> Sample:
    """A KITTI `Sample`, with the protocol's crop applied to every array."""
    from depthkit.datasets.transforms import apply_protocol, protocol_sparse

    rgb, gt, _, k = apply_protocol(protocol, False, rgb, gt, None, k, name=str(rec.rgb))
    sparse = protocol_sparse(protocol, False, sparse)
    return Sample(name=rec.name, rgb=rgb, gt=gt, intrinsics=k, scene=rec.scene, sparse=sparse, source=str(rec.rgb),
                  dataset="kitti", depth_png_scale=scale)


class KittiLoader:
    """Reads one `KittiRecord` into a `Sample`."""

    def __init__(self, root: Path, meta: dict[str, Any], protocol: str = "auto"):
        self.root = root
        self.meta = meta
        self.protocol = protocol
        self.scale = depth_scale(meta, root, default=KITTI_DEPTH_SCALE)

    def intrinsics(self, rec: KittiRecord, width: int, height: int) -> Intrinsics:
        frames = self.meta.get("frames")
        data = frames.get(rec.name) if isinstance(frames, dict) else None
        if data is None and has_intrinsics(self.meta):
            data = self.meta
        if data is not None:
            data = {"width": width, "height": height, **data}
            return Intrinsics.from_dict(data, source=str(self.root / "intrinsics.json"), warn_unknown=False)
        if rec.calib is not None:
            return read_calib_txt(rec.calib, width, height)
        raise DataError(f"{self.root}: no intrinsics for frame {rec.name!r} (expected intrinsics.json or "
                        "intrinsics/<frame>.txt)")

    def __call__(self, rec: KittiRecord) -> Sample:
        from depthkit.io.images import read_depth

        rgb, k = read_sized_rgb(rec.rgb, lambda w, h: self.intrinsics(rec, w, h))
        source = str(self.root / "intrinsics.json") if "depth_scale" in self.meta else "KITTI (256)"
        gt = read_depth(rec.gt, self.scale, what="ground truth", check_size=header_check(rec.gt, k, "ground truth"))
        gt = check_dataset_depth(gt, rec.gt, self.scale, source)

        def own_sparse() -> np.ndarray | None:
            if rec.sparse is None:
                return None
            sparse = read_depth(rec.sparse, self.scale, what="velodyne_raw",
                                check_size=header_check(rec.sparse, k, "velodyne_raw"))
            return check_dataset_depth(sparse, rec.sparse, self.scale, source)

        sparse, sparse_error = read_own_sparse(own_sparse)
        sample = kitti_sample(rec, rgb, gt, sparse, k, self.protocol, self.scale)
        sample.sparse_error = sparse_error
        return sample


def _first_dir(root: Path, names: tuple[str, ...]) -> Path | None:
    return next((root / n for n in names if (root / n).is_dir()), None)


def open_kitti(path: str | Path, protocol: str = "auto", limit: int | None = None) -> Dataset:
    """Open a KITTI depth-completion folder (see the module docstring)."""
    check_protocol(protocol)
    root = Path(path)
    if protocol == "ma":
        raise UsageError(f"{root}: protocol 'ma' is the NYU transform; KITTI frames take 'auto', 'kitti' or 'none'")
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
    scenes = read_scenes(root, [rgb_keys[k].stem for k in keys])
    records = []
    for key in keys:
        name = rgb_keys[key].stem
        drive = _DRIVE.match(name)
        scene = scenes.get(name) or (drive.group(1) if drive else None)
        records.append(KittiRecord(name, scene, rgb_keys[key], gt_keys[key], velo.get(key), calib.get(key)))
    return Dataset(root, "kitti", apply_limit(records, limit), KittiLoader(root, meta, protocol), protocol)


# -- the official data_depth_annotated / data_depth_velodyne trees ---------------------------------------
#: Folders under ROOT searched for the KITTI raw data (`<date>/<drive>/image_0X/data`), "" = ROOT itself.
RAW_DIRS: tuple[str, ...] = ("", "raw", "kitti_raw", "data_raw", "raw_data", "kitti_raw_data")
TREES = ("data_depth_annotated", "data_depth_velodyne")
SPLITS = ("val", "train")
_FRAME_FILE = re.compile(r"^\d{10}\.png$")


def is_kitti_tree(path: Path) -> bool:
    """True for a folder holding the official trees, or one split folder of them."""
    if any((path / t).is_dir() for t in TREES):
        return True
    return _split_drives(path) is not None


def _split_drives(split_dir: Path) -> list[Path] | None:
    """Drive folders (`<drive>/proj_depth/`) of a split folder, or None when it is not one."""
    if not split_dir.is_dir():
        return None
    drives = sorted(p for p in split_dir.iterdir() if p.is_dir() and (p / "proj_depth").is_dir())
    return drives or None


@dataclass(frozen=True)
class KittiTreeRecord:
    name: str
    scene: str
    rgb: Path
    gt: Path | None
    sparse: Path | None
    calib: Path
    camera: str


def read_cam_to_cam(path: Path, camera: str, width: int, height: int) -> Intrinsics:
    """Intrinsics of camera `camera` ("02" or "03") from KITTI's calib_cam_to_cam.txt (its P_rect_0X row)."""
    return _camera_matrix(p_rect(path, camera), width, height, f"{path} P_rect_{camera}")


def p_rect(path: Path, camera: str) -> list[float]:
    """The 12 numbers of the P_rect_0X row of calib_cam_to_cam.txt; DataErrors naming the file and the row for a
    missing row, other than 12 numbers, NaN / non-positive focal lengths, or a second row of other numbers (the
    first was used, silently)."""
    from depthkit.io.text import read_text

    key = f"P_rect_{camera}"
    lines = read_text(path, "KITTI calibration").splitlines()  # not UTF-8: the line and the byte, not the type
    keyed = [(n, line.partition(":")[0], line.partition(":")[2])
             for n, line in enumerate((raw.strip() for raw in lines), 1) if ":" in line]
    rows = [(n, value.strip()) for n, name, value in keyed if name.strip() == key]  # "P_rect_02 : …" too
    if not rows:
        names = list(dict.fromkeys(name.strip() for _, name, _ in keyed))
        held = (f"; it holds {', '.join(names[:6])}{', …' if len(names) > 6 else ''}" if names else
                "; it holds no 'KEY: numbers' line")
        other = " (P2/P3: the KITTI object or odometry calib.txt, not the raw data's calib_cam_to_cam.txt)" \
            if {"P2", "P3"} & set(names) else ""
        raise DataError(f"{path}: no {key} line (expected KITTI's calib_cam_to_cam.txt){held}{other}")
    first, text = rows[0]
    for n, other in rows[1:]:
        if other.split() != text.split():
            raise DataError(f"{path}:{n}: a second {key} line with other numbers than line {first}'s; which is the "
                            "camera's cannot be told (keep one)")
    try:
        values = [decimal_float(x) for x in text.split()]
    except ValueError:
        values = []
    if len(values) != 12:
        raise DataError(f"{path}: {key} must hold 12 numbers (3x4 row-major), got {text[:60]!r}")
    if not all(np.isfinite(values)) or not (values[0] > 0 and values[5] > 0):
        raise DataError(f"{path}: {key} must be a camera matrix with finite numbers and positive focal "
                        f"lengths (entries 1 and 6), got {text[:60]!r}")
    return values


def _find_raw(root: Path, split_dirs: list[Path], drive: str, camera: str) -> tuple[Path | None, Path | None]:
    """(colour folder, calib_cam_to_cam.txt) of one drive, searched in the usual places."""
    date = drive[:10]
    images = [d / drive / f"image_{camera}" / "data" for d in split_dirs]
    calibs = [d / drive / "calib_cam_to_cam.txt" for d in split_dirs]
    for raw in RAW_DIRS:
        base = root / raw if raw else root
        images += [base / date / drive / f"image_{camera}" / "data", base / drive / f"image_{camera}" / "data"]
        calibs += [base / date / "calib_cam_to_cam.txt", base / drive / "calib_cam_to_cam.txt"]
    image = next((p for p in images if p.is_dir()), None)
    from depthkit.io.paths import present

    calib = next((p for p in calibs if present(p, "KITTI's calib_cam_to_cam.txt as a text file")), None)
    return image, calib


class KittiTreeLoader:
    """Reads one `KittiTreeRecord` into a `Sample`."""

    def __init__(self, protocol: str):
        self.protocol = protocol

    def __call__(self, rec: KittiTreeRecord) -> Sample:
        from depthkit.io.images import read_depth

        rgb, k = read_sized_rgb(rec.rgb, lambda w, h: read_cam_to_cam(rec.calib, rec.camera, w, h))
        gt = None
        if rec.gt is not None:
            gt = read_depth(rec.gt, KITTI_DEPTH_SCALE, what="ground truth",
                            check_size=header_check(rec.gt, k, "ground truth"))

        def own_sparse() -> np.ndarray | None:
            if rec.sparse is None:
                return None
            return read_depth(rec.sparse, KITTI_DEPTH_SCALE, what="velodyne_raw",
                              check_size=header_check(rec.sparse, k, "velodyne_raw"))

        sparse, sparse_error = read_own_sparse(own_sparse)
        sample = kitti_sample(rec, rgb, gt, sparse, k, self.protocol)
        sample.sparse_error = sparse_error
        return sample


def open_kitti_tree(path: str | Path, protocol: str = "auto", limit: int | None = None,
                    split: str | None = None) -> Dataset:
    """Open the official KITTI depth-completion trees (see the module docstring)."""
    check_protocol(protocol)
    root = Path(path)
    if protocol == "ma":
        raise UsageError(f"{root}: protocol 'ma' is the NYU transform; KITTI frames take 'auto', 'kitti' or 'none'")
    if _split_drives(root) is not None:  # a split folder of one tree
        kind = ("velodyne_raw" if any((d / "proj_depth" / "velodyne_raw").is_dir() for d in _split_drives(root) or [])
                else "groundtruth")
        trees = {kind: root}
        base = root.parent.parent
    else:
        splits = [s for s in ((split,) if split else SPLITS) if any((root / t / s).is_dir() for t in TREES)]
        if not splits:
            raise DataError(f"{root}: no {'/'.join(split and (split,) or SPLITS)} split in "
                            f"{' or '.join(t + '/' for t in TREES)}")
        chosen = splits[0]
        trees = {}
        if (root / "data_depth_annotated" / chosen).is_dir():
            trees["groundtruth"] = root / "data_depth_annotated" / chosen
        if (root / "data_depth_velodyne" / chosen).is_dir():
            trees["velodyne_raw"] = root / "data_depth_velodyne" / chosen
        base = root
    frames: dict[tuple[str, str, str], dict[str, Path]] = {}
    for kind, tree in trees.items():
        for drive_dir in _split_drives(tree) or []:
            for cam_dir in sorted((drive_dir / "proj_depth" / kind).glob("image_0[23]")):
                for f in sorted(cam_dir.iterdir()):
                    if _FRAME_FILE.match(f.name):
                        frames.setdefault((drive_dir.name, cam_dir.name[-2:], f.stem), {})[kind] = f
    if not frames:
        raise DataError(f"{root}: no frames found under {', '.join(str(t) for t in trees.values())} "
                        "(expected <drive>/proj_depth/<groundtruth|velodyne_raw>/image_0X/<frame>.png)")
    if "groundtruth" in trees and "velodyne_raw" in trees:
        for files in frames.values():
            if "groundtruth" in files and "velodyne_raw" not in files:
                raise DataError(f"{files['groundtruth']}: has no matching velodyne_raw file in {trees['velodyne_raw']}")
        frames = {k: v for k, v in frames.items() if "groundtruth" in v}
    records = []
    raw_cache: dict[tuple[str, str], tuple[Path | None, Path | None]] = {}
    checked: set[tuple[Path, str]] = set()
    for (drive, camera, stem), files in sorted(frames.items()):
        if (drive, camera) not in raw_cache:
            raw_cache[(drive, camera)] = _find_raw(base, list(trees.values()), drive, camera)
        image_dir, calib = raw_cache[(drive, camera)]
        if image_dir is None:
            raise DataError(f"{base}: no colour images for drive {drive} (expected "
                            f"{drive[:10]}/{drive}/image_{camera}/data/ "
                            f"under {' or '.join(repr(r or '.') for r in RAW_DIRS[:3])}, the KITTI raw data)")
        if calib is None:
            raise DataError(f"{base}: no calib_cam_to_cam.txt for drive {drive} (expected "
                            f"{drive[:10]}/calib_cam_to_cam.txt beside the raw data)")
        if (calib, camera) not in checked:  # a broken calibration breaks every frame of the camera: say so now
            check_pinhole(p_rect(calib, camera), f"{calib} P_rect_{camera}")
            checked.add((calib, camera))
        rgb = image_dir / f"{stem}.png"
        if not rgb.is_file():
            raise DataError(f"{rgb}: colour image not found for "
                            f"{files.get('groundtruth') or files.get('velodyne_raw')}")
        records.append(KittiTreeRecord(f"{drive}_{stem}_image_{camera}", drive, rgb, files.get("groundtruth"),
                                       files.get("velodyne_raw"), calib, camera))
    return Dataset(root, "kitti", apply_limit(records, limit), KittiTreeLoader(protocol), protocol)
