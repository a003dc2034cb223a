"""Ma & Karaman's NYU-Depth-v2 `.h5` files (the `nyudepthv2/{train,val}/<scene>/NNNNN.h5` download).

Each file holds `rgb` (uint8, 3×480×640, channel-first) and `depth` (float32
metres, 480×640). A folder is searched recursively; `Sample.name` is the path
relative to the folder without `.h5`, "/" replaced by "_" (e.g.
`val_official_00001`), and `Sample.scene` is the name of the file's parent
folder when it lies in a sub-folder (the scene for `train/`, "official" for
`val/official/`). The files carry no intrinsics: the NYU Kinect defaults
(`NYU_INTRINSICS`, 640×480, NYU toolbox values) are used, and under the "auto"
and "ma" protocols the Ma et al. transform brings each frame to 304×228.
Non-finite depth becomes 0 (invalid).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.datasets.base import Dataset, Sample, apply_limit, check_protocol
from depthkit.datasets.layout import check_dataset_depth
from depthkit.datasets.transforms import apply_protocol
from depthkit.errors import DataError

#: NYU-Depth-v2 Kinect colour camera at 640×480 (NYU toolbox camera_params.m).
NYU_INTRINSICS = Intrinsics(518.8579011745019, 519.4696111212749, 325.58244941119034, 253.73616633400465, 640, 480)


#: How deep below a folder .h5 files are looked for: Ma et al.'s `nyudepthv2/val/official/00001.h5` is 3 levels
#: below `nyudepthv2/`; 4 allows its parent. A bound, so that `--dataset ~` does not walk a whole disk.
MAX_H5_DEPTH = 4


def h5_files(root: Path, first: bool = False) -> list[Path]:
    """The .h5 files in `root` and up to `MAX_H5_DEPTH` folder levels below it (symbolic links followed, hidden
    folders skipped), sorted by path; with `first`, at most one (for layout detection)."""
    import os

    found: list[Path] = []
    base = len(root.parts)
    seen: set[str] = set()
    for dirpath, dirnames, filenames in os.walk(root, followlinks=True):
        here = Path(dirpath)
        real = os.path.realpath(here)
        if real in seen:  # a folder reached twice through a symbolic link (a loop, or two links to one folder)
            dirnames[:] = []
            continue
        seen.add(real)
        if len(here.parts) - base >= MAX_H5_DEPTH:
            dirnames[:] = []
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in sorted(filenames):
            if name.lower().endswith(".h5") and not name.startswith(".") and (here / name).is_file():
                found.append(here / name)
                if first:
                    return found
    return sorted(found)


@dataclass(frozen=True)
class H5Record:
    name: str
    scene: str | None
    path: Path


def read_h5_frame(path: Path, size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(rgb H×W×3 uint8, depth H×W float32 metres) from one Ma et al. .h5 file.

    `size` (width, height): the frame size expected, checked on the datasets' declared shapes before they are read
    (a 2 KB file may declare 3×30000×30000 of fill values: 10 GB once read)."""
    import h5py

    try:
        with h5py.File(path, "r") as fh:
            missing = [k for k in ("rgb", "depth") if not isinstance(fh.get(k), h5py.Dataset)]
            if missing:
                raise DataError(f"{path}: missing dataset(s) {', '.join(missing)} (expected rgb 3x480x640 uint8, depth "
                                "480x640 float32)")
            shape = tuple(fh["rgb"].shape)
            if len(shape) != 3 or 3 not in (shape[0], shape[2]):
                raise DataError(f"{path}: rgb must be 3xHxW (or HxWx3), got shape {shape}")
            if size is not None and size[::-1] not in (shape[1:], shape[:2]):
                hw = shape[1:] if shape[0] == 3 else shape[:2]
                raise DataError(f"{path}: image is {hw[1]}x{hw[0]} (rgb {'x'.join(map(str, shape))}), expected NYU "
                                f"{size[0]}x{size[1]}")
            if size is not None and tuple(fh["depth"].shape) != size[::-1]:
                raise DataError(f"{path}: depth must be {size[0]}x{size[1]} matching rgb, got shape "
                                f"{tuple(fh['depth'].shape)}")
            rgb = np.asarray(fh["rgb"])
            depth = np.asarray(fh["depth"])
    except OSError as err:
        raise DataError(f"{path}: not a readable HDF5 file ({err.__class__.__name__})") from None
    if rgb.ndim != 3 or 3 not in (rgb.shape[0], rgb.shape[2]):
        raise DataError(f"{path}: rgb must be 3xHxW (or HxWx3), got shape {rgb.shape}")
    if rgb.shape[0] == 3 and rgb.shape[2] != 3:
        rgb = np.transpose(rgb, (1, 2, 0))
    if rgb.dtype != np.uint8:
        raise DataError(f"{path}: rgb must be uint8, got {rgb.dtype}")
    if depth.ndim != 2 or depth.shape != rgb.shape[:2]:
        raise DataError(f"{path}: depth must be HxW matching rgb {rgb.shape[1]}x{rgb.shape[0]}, got shape "
                        f"{depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):  # e.g. uint16 millimetres: read as metres they are 1000x off
        raise DataError(f"{path}: depth must be float metres (Ma et al.'s files hold float32), got {depth.dtype}")
    depth = depth.astype(np.float32)
    depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    return np.ascontiguousarray(rgb), check_dataset_depth(depth, path, None, "an .h5 depth")


class H5Loader:
    """Reads one `H5Record` into a `Sample`."""

    def __init__(self, protocol: str, intrinsics: Intrinsics = NYU_INTRINSICS):
        self.protocol = protocol
        self.intrinsics = intrinsics

    def __call__(self, rec: H5Record) -> Sample:
        depth: np.ndarray | None
        k = self.intrinsics
        rgb, depth = read_h5_frame(rec.path, (k.width, k.height))
        if (rgb.shape[1], rgb.shape[0]) != (k.width, k.height):
            raise DataError(f"{rec.path}: image is {rgb.shape[1]}x{rgb.shape[0]}, expected NYU {k.width}x{k.height}")
        rgb, depth, _, k = apply_protocol(self.protocol, True, rgb, depth, None, k, name=str(rec.path))
        return Sample(name=rec.name, rgb=rgb, gt=depth, intrinsics=k, scene=rec.scene, source=str(rec.path),
                      dataset="nyu", depth_png_scale=1000.0)


def open_nyu_h5(path: str | Path, protocol: str = "auto", limit: int | None = None) -> Dataset:
    """Open one Ma et al. `.h5` file or a folder of them (searched recursively, sorted by path)."""
    check_protocol(protocol)
    root = Path(path)
    if root.is_file():
        files, base = [root], root.parent
    elif root.is_dir():
        files, base = h5_files(root), root
    else:
        raise DataError(f"{root}: .h5 file or folder not found")
    if not files:
        raise DataError(f"{root}: no .h5 files found (expected Ma et al. NYU files with rgb and depth datasets)")
    records = []
    for f in files:
        rel = f.relative_to(base).with_suffix("")
        scene = rel.parent.name if len(rel.parts) > 1 else None
        records.append(H5Record("_".join(rel.parts), scene, f))
    return Dataset(root, "nyu_h5", apply_limit(records, limit), H5Loader(protocol), protocol)
