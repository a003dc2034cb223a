"""NYU-style and generic frame folders: rgb/ + depth/ matched by file stem, plus intrinsics.json.

Layout (every file of one frame shares its stem, e.g. `rgb/0001.png`, `depth/0001.png`):

    rgb/          .png or .jpg colour images
    depth/        uint16 PNG depth, metres = value / depth_scale (or depth_raw/ when there is no depth/)
    label13/      optional uint16 PNG NYU 13-class labels (0 = unlabelled), names from intrinsics.json label13.classes
    label40/      optional uint16 PNG NYU-40 ids 0..39 with 255 = ignore; read as id + 1 (0 = unlabelled)
    labels/       optional uint16 PNG object/class ids (0 = none), names from labels.json ({"id": "name"})
    intrinsics.json  fx, fy, cx, cy, width, height, depth_scale (default 1000);
                     optional "frames": {stem: {fx, fy, cx, cy, width, height}} per-frame intrinsics;
                     optional "ma_et_al_eval" / "ma_et_al_crop": the published 304×228 intrinsics
    frames.csv    optional; a `scene` column gives Sample.scene

Label files are optional per frame. A frame in rgb/ without a depth file (or the
reverse) is a DataError naming the first unmatched file.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.datasets.base import Dataset, Sample, apply_limit, check_protocol
from depthkit.datasets.layout import (
    check_size, depth_scale, frame_intrinsics, list_files, match_stems, optional_intrinsics, read_meta, read_scenes,
)
from depthkit.datasets.transforms import apply_protocol
from depthkit.errors import DataError

#: NYU-Depth-v2 40-class names (Gupta et al.), id 1..40 after the +1 shift of label40/.
NYU40_CLASSES: tuple[str, ...] = (
    "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window", "bookshelf",
    "picture", "counter", "blinds", "desk", "shelves", "curtain", "dresser", "pillow", "mirror", "floor mat",
    "clothes", "ceiling", "books", "refrigerator", "television", "paper", "towel", "shower curtain", "box", "whiteboard",
    "person", "night stand", "toilet", "sink", "lamp", "bathtub", "bag", "otherstructure", "otherfurniture", "otherprop",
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
        return _names_from((meta.get("label13") or {}).get("classes"), f"{root / 'intrinsics.json'} label13.classes")
    if label_dir == "label40":
        return {i + 1: n for i, n in enumerate(NYU40_CLASSES)}
    if label_dir == "labels":
        path = root / "labels.json"
        if path.is_file():
            try:
                data = json.loads(path.read_text())
            except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
                raise DataError(f"{path}: cannot read label names ({err.__class__.__name__})") from None
            return _names_from(data.get("classes", data) if isinstance(data, dict) else None, str(path))
    return {}


def is_nyu_like(root: Path, meta: dict[str, Any]) -> bool:
    """True for NYU-Depth-v2 folders (published Ma et al. intrinsics, or "NYU" in the name/description)."""
    if "ma_et_al_eval" in meta or "ma_et_al_crop" in meta:
        return True
    return "nyu" in f"{root.name} {meta.get('dataset', '')}".lower()


class FolderLoader:
    """Reads one `FolderRecord` into a `Sample` (picklable, for DataLoader workers)."""

    def __init__(self, root: Path, meta: dict[str, Any], protocol: str, label_dir: str | None):
        self.root = root
        self.meta = meta
        self.protocol = protocol
        self.scale = depth_scale(meta, root)
        self.names = label_names(root, meta, label_dir)
        self.label40 = label_dir == "label40"
        self.nyu_like = is_nyu_like(root, meta)
        self.eval_k = optional_intrinsics(meta, "ma_et_al_eval", root)
        self.crop_k = optional_intrinsics(meta, "ma_et_al_crop", root)

    def __call__(self, rec: FolderRecord) -> Sample:
        from depthkit.io.images import read_depth, read_labels, read_rgb

        k, per_frame = frame_intrinsics(self.meta, rec.name, self.root)
        rgb = read_rgb(rec.rgb)
        check_size(rec.rgb, rgb.shape, k, "RGB image")
        gt = read_depth(rec.depth, self.scale)
        check_size(rec.depth, gt.shape, k, "depth image")
        labels = None
        if rec.labels is not None:
            labels = read_labels(rec.labels)
            check_size(rec.labels, labels.shape, k, "label image")
            if self.label40:
                labels = np.where(labels == 255, 0, labels + 1).astype(np.int32)
        # published 304×228 intrinsics belong to the top-level camera only
        eval_k, crop_k = (None, None) if per_frame else (self.eval_k, self.crop_k)
        rgb, gt, labels, k = apply_protocol(self.protocol, self.nyu_like, rgb, gt, labels, k, eval_k, crop_k, str(rec.rgb))
        return Sample(name=rec.name, rgb=rgb, gt=gt, intrinsics=k, scene=rec.scene, gt_labels=labels,
                      label_names=dict(self.names) if labels is not None else {}, source=str(rec.rgb))


def open_folder(path: str | Path, protocol: str = "auto", limit: int | None = None, depth_dir: str | None = None) -> Dataset:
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
    stems = match_stems(rgb, depth, root)
    label_dir = next((d for d in LABEL_DIRS if (root / d).is_dir()), None)
    labels = list_files(root / label_dir, (".png",)) if label_dir else {}
    scenes = read_scenes(root)
    records = [FolderRecord(s, scenes.get(s), rgb[s], depth[s], labels.get(s)) for s in stems]
    records = apply_limit(records, limit)
    return Dataset(root, "folder", records, FolderLoader(root, meta, protocol, label_dir), protocol)
