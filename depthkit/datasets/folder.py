"""NYU-style and generic frame folders: rgb/ + depth/ matched by file stem, plus intrinsics.json.

Layout (every file of one frame shares its stem, e.g. `rgb/0001.png`, `depth/0001.png`):

    rgb/          .png or .jpg colour images
    depth/        uint16 PNG depth, metres = value / depth_scale (or depth_raw/ when there is no depth/)
    label13/      optional uint16 PNG NYU 13-class labels (0 = unlabelled), names from intrinsics.json label13.classes
    label40/      optional uint16 PNG NYU-40 ids 0..39 with 255 = ignore; read as id + 1 (0 = unlabelled)
    labels/       optional uint16 PNG (or int .npy) object/class ids (0 = none), names from labels.json ({"id": "name"})
    intrinsics.json  fx, fy, cx, cy, width, height, depth_scale (required: stored value / depth_scale = metres);
                     optional "frames": {stem: {fx, fy, cx, cy, width, height}} per-frame intrinsics;
                     optional "ma_et_al_eval" / "ma_et_al_crop": the published 304×228 intrinsics
    frames.csv    optional; a `scene` column gives Sample.scene

    sparse/       optional sparse input per frame (-> Sample.sparse, `--sampler dataset`): uint16 PNG at
                  depth_scale, .npy metres, or a .csv/.json/.txt list of (u, v, depth) points

Open3D's reconstruction-dataset layout is read the same way:

    color/        .jpg or .png colour images
    depth/        uint16 PNG depth
    camera_intrinsic.json  Open3D's PinholeCameraIntrinsic JSON (width, height, column-major
                  intrinsic_matrix); optional depth_scale (also read from a config.json beside it,
                  as Open3D's reconstruction system takes it), else Open3D's default 1000

Colour and depth files are matched by stem; in the Open3D layout, when no stem
is shared but the counts agree, they are paired in sorted order as Open3D's
reconstruction system pairs them. Label and sparse files are optional per frame.
A frame without a depth file (or the reverse) is a DataError naming the first
unmatched file.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.datasets.base import Dataset, Sample, apply_limit, check_protocol, read_own_sparse
from depthkit.datasets.layout import (
    check_dataset_depth,
    depth_scale,
    frame_intrinsics,
    header_check,
    list_files,
    match_stems,
    optional_intrinsics,
    read_json_object,
    read_meta,
    read_scenes,
)
from depthkit.datasets.transforms import apply_protocol, protocol_sparse
from depthkit.errors import DataError
from depthkit.io.points import POINT_SUFFIXES

#: NYU-Depth-v2 40-class names (Gupta et al.), id 1..40 after the +1 shift of label40/.
NYU40_CLASSES: tuple[str, ...] = (
    "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window", "bookshelf",
    "picture", "counter", "blinds", "desk", "shelves", "curtain", "dresser", "pillow", "mirror", "floor mat",
    "clothes", "ceiling", "books", "refrigerator", "television", "paper", "towel", "shower curtain",
    "box", "whiteboard", "person", "night stand", "toilet", "sink", "lamp", "bathtub", "bag", "otherstructure",
    "otherfurniture", "otherprop",
)

#: Label folders in order of preference.
LABEL_DIRS: tuple[str, ...] = ("label13", "label40", "labels")


@dataclass(frozen=True)
class FolderRecord:
    name: str
    scene: str | None
    rgb: Path
    depth: Path
    labels: Path | None
    sparse: Path | None = None


def _names_from(classes: Any, source: str) -> dict[int, str]:
    if not isinstance(classes, dict):
        return {}
    try:
        return {int(k): str(v) for k, v in classes.items()}
    except ValueError:
        raise DataError(f"{source}: class ids must be integers, got {sorted(classes)[:3]}") from None


def label_names(root: Path, meta: dict[str, Any], label_dir: str | None) -> dict[int, str]:
    """Class names for the label folder in use."""
    if label_dir == "label13":
        block = meta.get("label13")
        if block is not None and not isinstance(block, dict):
            raise DataError(f"{root / 'intrinsics.json'}: label13 must be an object with 'classes' ({{\"1\": \"bed\", "
                            f"...}}), got {type(block).__name__}")
        return _names_from((block or {}).get("classes"), f"{root / 'intrinsics.json'} label13.classes")
    if label_dir == "label40":
        return {i + 1: n for i, n in enumerate(NYU40_CLASSES)}
    if label_dir == "labels":
        from depthkit.io.paths import present

        path = root / "labels.json"
        if present(path, "the label names as a JSON file"):
            data = read_json_object(path, "label names", 'class id -> name, or {"classes": {...}}')
            return _names_from(data.get("classes", data) if isinstance(data, dict) else None, str(path))
    return {}


def is_nyu_like(root: Path, meta: dict[str, Any]) -> bool:
    """True for NYU-Depth-v2 folders (published Ma et al. intrinsics, or "NYU" in the name/description)."""
    if "ma_et_al_eval" in meta or "ma_et_al_crop" in meta:
        return True
    return "nyu" in f"{root.name} {meta.get('dataset', '')}".lower()


class FolderLoader:
    """Reads one `FolderRecord` into a `Sample` (picklable, for DataLoader workers)."""

    def __init__(self, root: Path, meta: dict[str, Any], protocol: str, label_dir: str | None,
                 scale: float | None = None, kind: str | None = None, scale_source: str | None = None):
        self.root = root
        self.meta = meta
        self.protocol = protocol
        self.scale = depth_scale(meta, root) if scale is None else scale
        self.scale_source = scale_source or str(root / "intrinsics.json")
        self.names = label_names(root, meta, label_dir)
        self.label40 = label_dir == "label40"
        self.nyu_like = is_nyu_like(root, meta)
        self.eval_k = optional_intrinsics(meta, "ma_et_al_eval", root)
        self.crop_k = optional_intrinsics(meta, "ma_et_al_crop", root)
        self.kind = kind or ("nyu" if self.nyu_like else "folder")

    def read_sparse(self, rec: FolderRecord, k) -> np.ndarray | None:
        """The frame's own sparse input from sparse/ (metres, H×W), or None."""
        if rec.sparse is None:
            return None
        from depthkit.io.points import is_point_list, read_sparse

        sparse = read_sparse(rec.sparse, (k.height, k.width), self.scale)
        # millimetres in a CSV failed the frame at depth.png ("pass --depth-png-scale 28.6 or less"): the depth
        # files' limit applies to the samples too, naming them and how they became metres
        how = ("a point list is read as metres, the depth_scale does not apply to it; write its depths in metres"
               if is_point_list(rec.sparse) else None)
        return check_dataset_depth(sparse, rec.sparse, self.scale, self.scale_source, how=how)

    def __call__(self, rec: FolderRecord) -> Sample:
        from depthkit.io.images import read_depth, read_labels, read_rgb

        k, per_frame = frame_intrinsics(self.meta, rec.name, self.root)
        rgb = read_rgb(rec.rgb, header_check(rec.rgb, k, "RGB image"))
        gt: np.ndarray | None
        depth = read_depth(rec.depth, self.scale, check_size=header_check(rec.depth, k, "depth image"))
        gt = check_dataset_depth(depth, rec.depth, self.scale, self.scale_source)
        labels = None
        if rec.labels is not None:
            labels = read_labels(rec.labels, header_check(rec.labels, k, "label image"))
            if self.label40:
                labels = np.where(labels == 255, 0, labels + 1).astype(np.int32)
        sparse, sparse_error = read_own_sparse(lambda: self.read_sparse(rec, k))
        note = None if sparse is None or gt is None else self.scale_note(rec, sparse, gt)
        # published 304×228 intrinsics belong to the top-level camera only
        eval_k, crop_k = (None, None) if per_frame else (self.eval_k, self.crop_k)
        rgb, gt, labels, k = apply_protocol(self.protocol, self.nyu_like, rgb, gt, labels, k, eval_k, crop_k,
                                            str(rec.rgb))
        sparse = protocol_sparse(self.protocol, self.nyu_like, sparse)
        return Sample(name=rec.name, rgb=rgb, gt=gt, intrinsics=k, scene=rec.scene, gt_labels=labels,
                      label_names=dict(self.names) if labels is not None else {}, source=str(rec.rgb),
                      sparse=sparse, dataset=self.kind, depth_png_scale=self.scale, sparse_error=sparse_error,
                      sparse_note=note)

    def scale_note(self, rec: FolderRecord, sparse: np.ndarray, gt: np.ndarray) -> str | None:
        """The warning line when the frame's sparse/ file and its depth file disagree on the scale (a sparse PNG
        stored at another scale than depth_scale: every metric of its samples off, without a word), else None."""
        from depthkit.arrays import median_ratio
        from depthkit.io.frames import SCALE_WARN_MIN_PIXELS, SCALE_WARN_RATIO

        ratio = median_ratio(gt, sparse, SCALE_WARN_MIN_PIXELS)
        if ratio is None or 1 / SCALE_WARN_RATIO <= ratio <= SCALE_WARN_RATIO:
            return None
        return (f"{rec.sparse} vs {rec.depth}: at the {int(((sparse > 0) & (gt > 0)).sum())} pixels both hold the "
                f"ground truth is {ratio:.3g}× the samples (median); a sparse PNG is read at the depth_scale "
                f"{self.scale:g} of {self.scale_source} as the depth PNG is (a point list or a float .npy as metres): "
                f"store the samples at that scale")


def _sparse_files(root: Path, stems: list[str]) -> dict[str, Path]:
    folder = root / "sparse"
    if not folder.is_dir():
        return {}
    found = list_files(folder, (".png", ".npy", *POINT_SUFFIXES))  # the files `read_sparse` reads
    missing = [s for s in stems if s not in found]
    if missing:
        raise DataError(f"{folder}: has no sparse file for frame {missing[0]!r} ({len(missing)} frame(s) without one)")
    return found


def open_folder(path: str | Path, protocol: str = "auto", limit: int | None = None,
                depth_dir: str | None = None) -> Dataset:
    """Open an rgb/ + depth/ frame folder (see the module docstring); `depth_dir` picks another depth folder."""
    check_protocol(protocol)
    root = Path(path)
    if depth_dir is None:
        depth_dir = "depth" if (root / "depth").is_dir() else "depth_raw"
    rgb_dir, d_dir = root / "rgb", root / depth_dir
    for folder in (rgb_dir, d_dir):
        if not folder.is_dir():
            raise DataError(f"{root}: not a frame folder: {folder.name}/ is missing (expected rgb/ and depth/)")
    meta = read_meta(root)
    rgb, depth = list_files(rgb_dir), list_files(d_dir, (".png", ".npy"))
    stems = match_stems(rgb, depth, root, folders=(rgb_dir, d_dir))
    label_dir = next((d for d in LABEL_DIRS if (root / d).is_dir()), None)
    labels = list_files(root / label_dir, (".png", ".npy")) if label_dir else {}  # .npy: ids above 65535
    sparse = _sparse_files(root, stems)
    scenes = read_scenes(root, stems)
    records = [FolderRecord(s, scenes.get(s), rgb[s], depth[s], labels.get(s), sparse.get(s)) for s in stems]
    records = apply_limit(records, limit)
    return Dataset(root, "folder", records, FolderLoader(root, meta, protocol, label_dir), protocol)


#: Open3D's default depth scale (its reconstruction system's `depth_scale`, millimetres).
OPEN3D_DEPTH_SCALE = 1000.0


def open3d_meta(root: Path) -> tuple[dict[str, Any], float]:
    """(intrinsics as a plain dict, depth scale) of an Open3D layout folder."""
    from depthkit.camera import Intrinsics

    path = root / "camera_intrinsic.json"
    expected = "width, height and a 9-number column-major intrinsic_matrix (Open3D's intrinsic JSON)"
    data = read_json_object(path, "camera intrinsics", expected)
    if "intrinsic_matrix" not in data:
        raise DataError(f"{path}: expected {expected}")
    m = data["intrinsic_matrix"]
    if not isinstance(m, list) or len(m) != 9 or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                         for x in m):
        raise DataError(f"{path}: intrinsic_matrix must be a flat list of 9 numbers (column-major 3x3), got "
                        f"{json.dumps(m)[:60]}")
    k = Intrinsics.from_dict(data, source=str(path))
    return k.to_dict(), open3d_depth_scale(root, data)


def open3d_depth_scale(root: Path, intrinsic: dict[str, Any] | None = None) -> float:
    """The depth scale of an Open3D layout folder: `depth_scale` of its camera_intrinsic.json (`intrinsic`, parsed),
    else of a config.json beside it, else Open3D's default 1000."""
    path = root / "camera_intrinsic.json"
    scale_src: tuple[dict[str, Any], Path] | None = (intrinsic, path) if intrinsic and "depth_scale" in intrinsic \
        else None
    config = root / "config.json"
    from depthkit.io.paths import present

    if scale_src is None and present(config, "Open3D's reconstruction config as a JSON file"):
        cfg = read_json_object(config, "the reconstruction config",
                               "Open3D reconstruction settings such as depth_scale")
        if "depth_scale" in cfg:
            scale_src = (cfg, config)
    return OPEN3D_DEPTH_SCALE if scale_src is None else depth_scale(scale_src[0], root, source=scale_src[1])


def _pair_in_order(color: dict[str, Path], depth: dict[str, Path],
                   root: Path) -> tuple[list[str], dict[str, Path], dict[str, Path]]:
    """Stems shared by color/ and depth/; when none match but the counts agree, pair them in sorted order.

    When some stems match, the others are unmatched files (a DataError naming the first): paired in sorted
    order, a frame missing from depth/ beside an extra depth file shifted every later frame onto the next
    frame's depth, silently."""
    if not set(color) & set(depth) and len(color) == len(depth) and color:
        names = sorted(color)
        depth_sorted = [depth[s] for s in sorted(depth)]
        return names, color, dict(zip(names, depth_sorted, strict=True))
    return match_stems(color, depth, root), color, depth


def open_open3d(path: str | Path, protocol: str = "auto", limit: int | None = None) -> Dataset:
    """Open an Open3D reconstruction-dataset folder: color/, depth/, camera_intrinsic.json (see the module
    docstring)."""
    check_protocol(protocol)
    root = Path(path)
    for name in ("color", "depth"):
        if not (root / name).is_dir():
            raise DataError(f"{root}: not an Open3D dataset folder: {name}/ is missing (expected color/, depth/, "
                            "camera_intrinsic.json)")
    if not (root / "camera_intrinsic.json").is_file():
        raise DataError(f"{root}: camera_intrinsic.json not found (Open3D layout: color/, depth/, "
                        "camera_intrinsic.json)")
    meta, scale = open3d_meta(root)
    color, depth = list_files(root / "color"), list_files(root / "depth", (".png",))
    stems, color, depth = _pair_in_order(color, depth, root)
    records = [FolderRecord(s, None, color[s], depth[s], None) for s in stems]
    source = f"{root / 'camera_intrinsic.json'} or config.json (Open3D: 1000)"
    return Dataset(root, "open3d", apply_limit(records, limit),
                   FolderLoader(root, meta, protocol, None, scale=scale, kind="open3d", scale_source=source), protocol)
