"""`depthkit sfm`: photos or video frames -> a COLMAP sparse model (pycolmap, CPU), in COLMAP's own layout.

    from depthkit.sfm import list_source, run_sfm
    source = list_source("../shared/data/rgbd_dataset_freiburg1_rpy", every=3)
    report = run_sfm(source, "out/rpy-model")

Input (`list_source`): a plain image folder (PNG/JPEG, sorted by name), a TUM RGB-D sequence
(`rgb.txt`; its depth paired by time stamp, its published camera with its lens distortion,
`tum_camera`), or a frame folder
(`rgb/` with `frames.csv` or `depth/`, as `batch` reads it: images from `rgb/` in name order, depth paired
by name; `--scene` picks one scene of `frames.csv`; `intrinsics.json` gives the camera and `depth_scale`), or an
Open3D reconstruction-system folder (`color/` with `depth/` or `camera_intrinsic.json`, as the Open3D dataset reader
reads it: images from `color/` in name order, depth paired by name, the camera from `camera_intrinsic.json`), or a
COLMAP folder (`images/` with or without `sparse/0/`, no image at the top: the images of `images/`; its model is not
used, `--dataset FOLDER` reads that).
`every`/`limit` thin the list (the first `limit` frames, then every K-th).

Phases, each reported on stderr with its seconds:
1. **prepare**: `OUT/images/` holds a symbolic link per image to the original (no copy), and
   `OUT/depth/` one per paired depth image (TUM, frame folders), named after the image;
2. **extract**: SIFT features into `OUT/database.db` (`pycolmap.extract_features`, CPU, in chunks
   so progress shows); one shared camera for a sequence (or known intrinsics: `camera`), one per
   image size for a plain folder;
3. **match**: `sequential` (each frame against its next 10 and 2^k-th neighbours: video frames) or
   `exhaustive` (every pair: the default for a small unordered photo set);
4. **map**: incremental mapping (`pycolmap.incremental_mapping`, seeded); the model with the most
   registered images is written to `OUT/sparse/0/` (binary), other models are counted in the report.

Quality: extraction uses DSP-SIFT (`domain_size_pooling`) and matching a guided second pass, COLMAP's own
quality options. On the 34 TUM fr1/rpy frames (every 3rd) they registered 34/34 images with 584 observations
per image in 117 s, against 31/34, 220 per image and 39 s with plain SIFT. The database and the model are
bit-identical from run to run (extraction and mapping on one thread, `EXTRACT_THREADS`). A given camera stays
fixed in bundle adjustment, distortion included (COLMAP's check that distortion parameters stay under
`max_extra_param` is for estimated ones and is widened for it). Each pycolmap phase runs in a child process
(`depthkit.colmap_process`): COLMAP ends its process when one of its checks fails, and there that is one line, not
a native stack trace.

`OUT` is then what COLMAP writes (`images/`, `sparse/0/`, `database.db`): its GUI opens it
(File > Import model: `sparse/0`, image path `images`), and `depthkit --dataset OUT` reads it
(`depthkit.datasets.colmap`). `OUT/depthkit-sfm.json` holds the state, the input list (with
time stamps and depth files), the depth PNG scale and the report.

Resuming: the state file records the last finished phase. A run cut short (Ctrl-C, SIGTERM, a
crash) leaves `OUT` marked half-written; `resume=True` continues after the last finished phase
(with the same input list and options), otherwise it is refused in one line. A finished model is
replaced only with `overwrite=True`; a non-empty folder depthkit did not write is never touched.
A run that fails on its data (mapping registers nothing, or no point) removes what it wrote, and so does
one whose disk fills up; a disk that cannot hold the database (`space_needed`) is refused before any write.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from depthkit.errors import DataError, UsageError

log = logging.getLogger("depthkit")

MATCHERS = ("sequential", "exhaustive")
#: Up to this many images are matched exhaustively by default (every pair; sequential beyond). On TUM fr1/rpy
#: (every 3rd frame, 34 images) exhaustive registered 34/34 in 37 s, sequential 25/34 in 16 s.
EXHAUSTIVE_UP_TO = 60
#: Camera models `--camera` accepts, with their parameter names (depthkit's pixel convention for cx, cy).
CAMERA_MODELS: dict[str, tuple[str, ...]] = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
    "FULL_OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
}
PHASES = ("prepare", "extract", "match", "map", "done")
STATE_FILE = "depthkit-sfm.json"
#: Images per `extract_features` call (the progress step).
EXTRACT_CHUNK = 8
#: Bytes `database.db` and the model may take, set from COLMAP's limits rather than measured use, so a
#: disk that cannot hold them is refused before COLMAP fills it (it aborts the process, glog's CHECK, on
#: a failed database write): up to 8192 SIFT features of 152 bytes (descriptor + keypoint) per image at
#: 1 megapixel or more, fewer pro rata below; matches and two-view geometry per image pair; and a margin.
#: (34 TUM frames of 640×480, exhaustive: 8.4 MB database + 1.5 MB model, against 32 MB asked here.)
FEATURE_BYTES = 8192 * 152
PAIR_BYTES = 16 << 10
SPACE_MARGIN = 8 << 20
#: The smallest image side passed to COLMAP (its SIFT extraction ends the process on a 1×1 image).
MIN_IMAGE_SIDE = 32


@dataclass(frozen=True)
class SourceImage:
    """One input image: `name` in OUT/images/, its `path`, time stamp (seconds) and paired depth file."""

    name: str
    path: str
    timestamp: float | None = None
    depth: str | None = None


@dataclass
class SfmSource:
    """What `list_source` found: the images, the camera they come with (or None) and the depth PNG scale."""

    root: Path
    kind: str  # "images", "tum", "frames", "open3d" or "colmap" (a COLMAP folder's images/)
    images: list[SourceImage]
    camera: str | None = None  # "PINHOLE:fx,fy,cx,cy" in depthkit's pixel convention
    depth_scale: float | None = None
    sequence: bool = False
    left_out: str = ""  # "; …" naming the image files and subfolders a photo folder's listing skips (`left_out`)


@dataclass
class CameraSpec:
    """A COLMAP camera model and its parameters in COLMAP's convention (pixel centres at +0.5); no params: estimated."""

    model: str
    params: tuple[float, ...] = ()

    @classmethod
    def parse(cls, text: str) -> CameraSpec:
        """`MODEL[:p1,p2,...]` with depthkit's principal point (pixel centre at 0, as intrinsics.json)."""
        model, _, rest = str(text).partition(":")
        model = model.strip().upper()
        if model not in CAMERA_MODELS:
            raise UsageError(f"--camera: expected MODEL[:PARAMS] with MODEL one of {', '.join(CAMERA_MODELS)}, "
                             f"got {text!r}")
        names = CAMERA_MODELS[model]
        if not rest.strip():
            return cls(model)
        from depthkit.numbers import number_hint, parse_number

        parsed = [parse_number(v, whole=False) for v in rest.split(",")]
        values = [v for v in parsed if v is not None]
        if len(values) != len(parsed):
            bad = next(v for v, p in zip(rest.split(","), parsed, strict=True) if p is None)
            raise UsageError(f"--camera: {model} parameters must be decimal numbers ({','.join(names)}), "
                             f"got {rest!r}{number_hint(bad, False)}")
        if len(values) != len(names) or not all(v == v and abs(v) != float("inf") for v in values):
            raise UsageError(f"--camera: {model} takes {len(names)} finite numbers ({','.join(names)}), got {rest!r}")
        focal = [v for n, v in zip(names, values, strict=True) if n in ("f", "fx", "fy")]
        if any(f <= 0 for f in focal):
            raise UsageError(f"--camera: focal lengths must be positive, got {rest!r}")
        colmap = [v + 0.5 if n in ("cx", "cy") else v for n, v in zip(names, values, strict=True)]
        return cls(model, tuple(colmap))

    def reader_params(self) -> str:
        return ",".join(repr(float(p)) for p in self.params)

    def principal_point(self) -> tuple[float, float] | None:
        """(cx, cy) in COLMAP's convention (pixel centres at +0.5), or None when the camera is estimated."""
        if not self.params:
            return None
        names = CAMERA_MODELS[self.model]
        return self.params[names.index("cx")], self.params[names.index("cy")]


@dataclass
class SfmReport:
    """The outcome of `run_sfm` (also the `report` block of depthkit-sfm.json)."""

    out: Path
    images: int
    registered: int
    points: int
    seconds: dict[str, float] = field(default_factory=dict)
    models: list[dict[str, int]] = field(default_factory=list)
    unregistered: list[str] = field(default_factory=list)
    observations_per_image: float = 0.0
    mean_track_length: float = 0.0
    mean_reprojection_error: float = 0.0
    matcher: str = ""
    camera: str = ""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["out"] = str(self.out)
        return d


# -- the input --------------------------------------------------------------------------------------
def _thin(items: list, every: int, limit: int | None) -> list:
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise UsageError(f"--every: expected a positive integer, got {every!r}")
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
        raise UsageError(f"--limit: expected a positive integer, got {limit!r}")
    return items[:limit][::every]


def list_source(path: str | Path, every: int = 1, limit: int | None = None, scene: str | None = None) -> SfmSource:
    """The images of a plain folder, a TUM sequence or a frame folder (see the module docstring)."""
    from depthkit.io.paths import check_resolvable

    if not str(path).strip():  # an unset shell variable: '' was the current folder, its photos taken in silence
        raise UsageError("IMAGES: empty path; give the folder of photos (or frames) to reconstruct")
    check_resolvable(path, "the image folder")
    root = Path(path)
    if not root.is_dir():
        what = "is a file, not a folder of images" if root.exists() else "image folder not found"
        raise DataError(f"{root}: {what}")
    from depthkit.datasets.tum import association_file, check_side_files

    check_side_files(root)  # a named pipe there is refused, neither waited on nor taken for no list
    if (root / "rgb.txt").is_file() or association_file(root) is not None:
        if scene is not None:
            raise UsageError(f"--scene: {root} is a TUM sequence (one scene)")
        return _tum_source(root, every, limit)
    if is_frame_folder(root):
        return _frames_source(root, every, limit, scene)
    if is_open3d_folder(root):
        if scene is not None:
            raise UsageError(f"--scene: {root} is an Open3D dataset (one scene, no frames.csv)")
        return _open3d_source(root, every, limit)
    if scene is not None:
        raise UsageError(f"--scene: {root} has no frames.csv to take scenes from")
    if is_colmap_folder(root):
        # images/ (+ sparse/0/), COLMAP's project layout: its images are the input (the model, if any, is not used;
        # `--dataset FOLDER` reads it as it is); "found 0 images" before
        logging.getLogger("depthkit").info("%s: a COLMAP folder; reading its images/ (to use its model as it is: "
                                           "--dataset %s)", root, root)
        return _photo_source(root, root / "images", "colmap", every, limit)
    return _photo_source(root, root, "images", every, limit)


#: Image formats a photo folder may hold that sfm does not read (COLMAP would, but the model's frames are read as
#: PNG/JPEG): such files were skipped without a word.
OTHER_IMAGE_SUFFIXES = (".bmp", ".tif", ".tiff", ".webp", ".gif", ".heic", ".heif", ".avif", ".jp2", ".ppm", ".pgm",
                        ".exr", ".dng", ".cr2", ".cr3", ".nef", ".arw", ".orf", ".rw2", ".raf")


def _photo_source(root: Path, folder: Path, kind: str, every: int, limit: int | None) -> SfmSource:
    """The PNG/JPEG files of `folder` (a photo folder, or a COLMAP folder's images/), sorted by name; what it skips
    (`left_out`) is one warning once the run starts (`warn_before_work`), or part of the "needs at least 2 images"
    line when too few are left."""
    from depthkit.datasets.layout import IMAGE_SUFFIXES, list_files

    files = list_files(folder, IMAGE_SUFFIXES)
    images = _thin([SourceImage(p.name, str(p.absolute())) for p in files.values()], every, limit)
    return SfmSource(root, kind, images, left_out=left_out(folder))


def _holds_images(folder: Path, suffixes: tuple[str, ...]) -> bool:
    try:
        return any(q.suffix.lower() in suffixes and not q.name.startswith(".") for q in folder.iterdir())
    except OSError:  # unreadable: nothing to say about it
        return False


def left_out(folder: Path) -> str:
    """"; …" naming what a photo folder holds that sfm skips: files of another image format (`OTHER_IMAGE_SUFFIXES`)
    and subfolders that hold PNG/JPEG files (sfm reads one folder, COLMAP's would be nested names); "" for none."""
    from depthkit.datasets.layout import IMAGE_SUFFIXES
    from depthkit.io.outfolder import lies_inside

    def shown(names: list[str]) -> str:
        return ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")

    others, subfolders = [], []
    for p in sorted(folder.iterdir()):
        if p.name.startswith("."):
            continue
        if p.suffix.lower() in OTHER_IMAGE_SUFFIXES and p.is_file():
            others.append(p.name)
        elif p.is_dir() and not lies_inside(folder, p) and _holds_images(p, IMAGE_SUFFIXES):  # not a link up
            subfolders.append(p.name + "/")
    note = ""
    if others:
        note += (f"; {len(others)} image file(s) of another format are left out ({shown(others)}): sfm reads PNG and "
                 f"JPEG, convert them")
    if subfolders:
        note += (f"; the images in the subfolder(s) {shown(subfolders)} are left out: sfm reads the images of one "
                 f"folder, not of its subfolders (give each folder, or gather the images in one)")
    return note


def is_frame_folder(root: Path) -> bool:
    """Whether `root` is a frame folder as `batch` reads it: `rgb/` with `frames.csv`, or with `depth/` (or
    `depth_raw/`) beside it, or `rgb/` and no image at the top level (images are then taken from `rgb/`)."""
    from depthkit.datasets.layout import IMAGE_SUFFIXES

    if not (root / "rgb").is_dir():
        return False
    if os.path.lexists(root / "frames.csv") or (root / "depth").is_dir() or (root / "depth_raw").is_dir():
        return True
    return not any(p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") for p in root.iterdir())


def is_colmap_folder(root: Path) -> bool:
    """Whether `root` is a COLMAP project folder: `images/` and no image at the top level (`sparse/` beside it or
    not yet)."""
    from depthkit.datasets.layout import IMAGE_SUFFIXES

    if not (root / "images").is_dir():
        return False
    return not any(p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") for p in root.iterdir())


def is_open3d_folder(root: Path) -> bool:
    """Whether `root` is an Open3D reconstruction-system folder: `color/` with `depth/` or `camera_intrinsic.json`
    beside it, or `color/` and no image at the top level (images are then taken from `color/`)."""
    from depthkit.datasets.layout import IMAGE_SUFFIXES

    if not (root / "color").is_dir():
        return False
    if (root / "depth").is_dir() or os.path.lexists(root / "camera_intrinsic.json"):
        return True
    return not any(p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") for p in root.iterdir())


def _open3d_source(root: Path, every: int, limit: int | None) -> SfmSource:
    """Images from `color/` in name order, depth from `depth/` paired by name (in sorted order when no name is
    shared and the counts agree, as the Open3D reader pairs them), the camera from camera_intrinsic.json (none:
    estimated) and the depth scale as the Open3D reader takes it (camera_intrinsic.json, config.json, else 1000)."""
    from depthkit.datasets.folder import open3d_depth_scale, open3d_meta
    from depthkit.datasets.layout import list_files

    color = list_files(root / "color")
    depth = list_files(root / "depth", (".png",)) if (root / "depth").is_dir() else {}
    stems = sorted(color)
    if depth and not set(color) & set(depth) and len(color) == len(depth):
        depth = dict(zip(stems, (depth[s] for s in sorted(depth)), strict=True))
    if os.path.lexists(root / "camera_intrinsic.json"):
        meta, scale = open3d_meta(root)
        camera: str | None = f"PINHOLE:{meta['fx']},{meta['fy']},{meta['cx']},{meta['cy']}"
    else:
        camera, scale = None, open3d_depth_scale(root)
    images = [SourceImage(color[s].name, str(color[s].absolute()), None,
                          str(depth[s].absolute()) if s in depth else None) for s in stems]
    return SfmSource(root, "open3d", _thin(images, every, limit), camera,
                     scale if any(i.depth for i in images) else None, sequence=True)


def _tum_source(root: Path, every: int, limit: int | None) -> SfmSource:
    from depthkit.datasets.tum import (
        TUM_DEPTH_SCALE,
        _resolve_intrinsics,
        association_file,
        check_one_file_per_stamp,
        drop_repeated_lines,
        in_seconds,
        read_associations,
        read_list,
    )
    from depthkit.poses import associate

    listed = association_file(root)
    depth_for: dict[int, str] = {}
    if (root / "rgb.txt").is_file() and ((root / "depth.txt").is_file() or listed is None):
        listing = root / "rgb.txt"
        stamps, names, files, header = read_list(listing)
        check_one_file_per_stamp(listing, stamps, names, files)  # as open_tum: a line repeated as it is counts once
        stamps, names, files = drop_repeated_lines(stamps, names, files)
        stamps = in_seconds(listing, stamps)  # nanoseconds (a ROS export) paired with no depth
        if (root / "depth.txt").is_file():
            d_stamps, d_names, d_files, _ = read_list(root / "depth.txt")
            check_one_file_per_stamp(root / "depth.txt", d_stamps, d_names, d_files)
            d_stamps, d_names, d_files = drop_repeated_lines(d_stamps, d_names, d_files)
            d_stamps = in_seconds(root / "depth.txt", d_stamps)
            depth_for = {i: str(d_files[j].absolute()) for i, j in associate(stamps, d_stamps)}
    else:
        assert listed is not None
        listing, header = listed, []
        stamps, names, files, d_paths = read_associations(listed)
        stamps = in_seconds(listed, stamps)
        order = sorted(range(len(stamps)), key=stamps.__getitem__)
        stamps, files, d_paths = [stamps[i] for i in order], [files[i] for i in order], [d_paths[i] for i in order]
        depth_for = {i: str(d.absolute()) for i, d in enumerate(d_paths)}
    k, scale, _ = _resolve_intrinsics(root, header, None, listing)
    images = [SourceImage(f.name, str(f.absolute()), float(t), depth_for.get(i))
              for i, (t, f) in enumerate(zip(stamps, files, strict=True))]
    camera = tum_camera(root, header, k)
    return SfmSource(root, "tum", _thin(images, every, limit), camera, scale if depth_for else TUM_DEPTH_SCALE,
                     sequence=True)


def tum_camera(root: Path, header: list[str], k: Any) -> str:
    """The `--camera` text of a TUM sequence: its published calibration with the lens distortion (FULL_OPENCV,
    OpenCV's k1, k2, p1, p2, k3) when the camera has one and no intrinsics.json overrides it, else PINHOLE.

    fr1/fr2 images are not undistorted, and fr1's distortion is strong (about 24 px at the corners). Ignoring it
    (the plain pinhole) made mapping fold far walls to a fifth of their depth on 6 of the 34 frames of TUM fr1/rpy
    (every 3rd frame: per-frame depth ratios up to 5.1×; with the distortion at most 2.7×, benchmarks/sfm.md).
    """
    from depthkit.datasets.layout import read_meta
    from depthkit.datasets.tum import TUM_CAMERAS, camera_name

    pinhole = f"PINHOLE:{k.fx},{k.fy},{k.cx},{k.cy}"
    name = camera_name(root, header)
    meta = read_meta(root, required=False)
    if meta:  # its camera overrides the published one; its own lens distortion comes with it
        camera = meta_camera(meta, root)
        return camera if camera is not None and camera.startswith("FULL_OPENCV") else pinhole
    if name is None or not any(TUM_CAMERAS[name]["distortion"]):
        return pinhole
    k1, k2, p1, p2, k3 = TUM_CAMERAS[name]["distortion"]
    return f"FULL_OPENCV:{k.fx},{k.fy},{k.cx},{k.cy},{k1},{k2},{p1},{p2},{k3},0,0,0"


def meta_camera(meta: dict[str, Any], root: Path) -> str | None:
    """The `--camera` text of a folder's intrinsics.json: PINHOLE, or FULL_OPENCV with the lens distortion it gives
    (`depthkit.distortion.read_coefficients`); None without fx, fy, cx, cy."""
    from depthkit.distortion import read_coefficients

    if not all(k in meta for k in ("fx", "fy", "cx", "cy")):
        return None
    k = f"{meta['fx']},{meta['fy']},{meta['cx']},{meta['cy']}"
    found = read_coefficients(meta, str(root / "intrinsics.json"))
    if found is None:
        return f"PINHOLE:{k}"
    field, coeffs = found
    if len(coeffs) > 8 and any(coeffs[8:]):
        raise DataError(f"{root / 'intrinsics.json'}: field '{field}' has thin-prism or tilt coefficients (entries "
                        f"9-14), which COLMAP's FULL_OPENCV camera has not; undistort the images first")
    full = [*coeffs[:8], *[0.0] * (8 - min(len(coeffs), 8))]
    return f"FULL_OPENCV:{k}," + ",".join(f"{c!r}" for c in map(float, full))


def _frames_source(root: Path, every: int, limit: int | None, scene: str | None) -> SfmSource:
    from depthkit.datasets.layout import depth_scale, list_files, read_meta, read_scenes

    rgb = list_files(root / "rgb")
    depth = list_files(root / "depth", (".png", ".npy")) if (root / "depth").is_dir() else {}
    scenes = read_scenes(root, rgb)
    stems = sorted(rgb)
    if scene is not None and not os.path.lexists(root / "frames.csv"):
        raise UsageError(f"--scene: {root} has no frames.csv to take scenes from")
    if scene is not None:
        stems = [s for s in stems if scenes.get(s) == scene]
        if not stems:
            raise UsageError(f"--scene: {root / 'frames.csv'} lists no frame of scene {scene!r}")
    meta = read_meta(root, required=False)
    camera = meta_camera(meta, root)
    scale = depth_scale(meta, root) if depth and meta.get("depth_scale") is not None else None
    images = [SourceImage(rgb[s].name, str(rgb[s].absolute()), None,
                          str(depth[s].absolute()) if s in depth else None) for s in stems]
    return SfmSource(root, "frames", _thin(images, every, limit), camera, scale, sequence=True)


def choose_matcher(source: SfmSource, matcher: str | None) -> str:
    """`matcher`, or the default: sequential for a sequence or a large folder, exhaustive for a small photo set."""
    if matcher is not None:
        if matcher not in MATCHERS:
            raise UsageError(f"--matcher: expected one of {', '.join(MATCHERS)}, got {matcher!r}")
        return matcher
    return "sequential" if len(source.images) > EXHAUSTIVE_UP_TO else "exhaustive"


# -- the output folder ---------------------------------------------------------------------------------
def read_state(out: Path) -> dict[str, Any] | None:
    path = out / STATE_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):  # not JSON or UTF-8, a 5000-digit number, nested too deeply
        return None
    return data if isinstance(data, dict) else None


def _write_state(out: Path, data: dict[str, Any]) -> None:
    from depthkit.io.atomic import write_json

    write_json(out / STATE_FILE, data, indent=1)


OWN_ENTRIES = ("images", "depth", "sparse", "database.db", "database.db-shm", "database.db-wal", ".depthkit-sfm-models",
               STATE_FILE)


def _clear(out: Path) -> None:
    for name in OWN_ENTRIES:
        p = out / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()


def check_image_names(source: SfmSource, out: Path) -> None:
    """A one-line DataError for two images of one name in OUT/images (COLMAP knows an image by its name): one file
    name in two folders of a TUM list, or names that differ only in case or NFC / NFD spelling where `out`'s file
    system takes them for one. The second link was skipped, so COLMAP saw only the first image, silently."""
    from depthkit.io.namefold import check_frame_names

    seen: dict[str, SourceImage] = {}
    for im in source.images:
        first = seen.setdefault(im.name, im)
        if first is not im:
            raise DataError(f"{first.path} and {im.path}: both would be the image {im.name!r} in {out / 'images'} "
                            f"(COLMAP knows an image by its file name); rename one of them")
    check_frame_names([im.name for im in source.images], out, lambda i: source.images[i].path,
                      clash=f"their links in {out / 'images'} would be one and COLMAP would see only one of them")


def check_out(out: Path, source: SfmSource, config: dict[str, Any], resume: bool, overwrite: bool) -> str:
    """The phase to start from ("prepare" for a fresh run); a one-line UsageError for a folder it must not touch."""
    from depthkit.io.outfolder import check_writable_parent, check_writable_place, lies_inside, pid_alive

    if lies_inside(out, source.root):  # resolved: through a link to the folder the model was written into it
        raise UsageError(f"--out: {out} lies inside the input folder {source.root}; choose a folder outside it")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} is a file, not a folder")

    check_writable_place(out)
    check_writable_parent(out, "--out", inside=True)  # the model is written into it (a read-only mount, say)
    check_image_names(source, out)
    if not out.exists() or not any(out.iterdir()):
        return "prepare"
    state = read_state(out)
    own = set(p.name for p in out.iterdir()) <= set(OWN_ENTRIES)
    if state is None and own and (out / STATE_FILE).is_file():  # the state file itself was damaged
        if overwrite:
            _clear(out)
            return "prepare"
        raise UsageError(f"--out: {out / STATE_FILE} is not a readable sfm state (damaged or edited?); pass "
                         f"--overwrite to start again, or choose another --out")
    if state is None or not own:
        raise UsageError(f"--out: {out} is not empty and holds files depthkit sfm did not write; choose an empty or "
                         f"new folder")
    phase = state.get("phase")
    busy = state.get("pid")  # the run writing it (a killed run's pid is gone: --resume may take over)
    if phase != "done" and isinstance(busy, int) and busy != os.getpid() and pid_alive(busy):
        raise DataError(f"--out: another depthkit sfm (pid {busy}) is writing {out}; wait for it to finish, or "
                        f"choose another --out")
    if overwrite:
        _clear(out)
        return "prepare"
    old = state.get("config")
    if isinstance(old, dict) and "files" not in old:  # a state written before the images' stamps were kept
        config = {k: v for k, v in config.items() if k != "files"}
    if phase == "done" and resume and old == config:
        return "done"
    if phase == "done":
        report = state.get("report")
        done = report.get("registered") if isinstance(report, dict) else None
        count = f" ({done} images registered)" if isinstance(done, int) else ""
        raise UsageError(f"--out: {out} already holds a finished SfM model{count}; pass --overwrite to make it "
                         f"again, or another --out")
    if not resume:
        last = "none" if phase in (None, "started") else phase
        raise UsageError(f"--out: {out} holds a half-written sfm run (last finished phase: {last}); "
                         f"rerun with --resume to continue it, or --overwrite to start again")
    if isinstance(old, dict) and isinstance(old.get("files"), list) \
            and {**old, "files": None} == {**config, "files": None}:
        then, now = old["files"], config["files"]
        changed = [im.path for i, im in enumerate(source.images) if i >= len(then) or then[i] != now[i]]
        if changed:
            more = f" (and {len(changed) - 1} more)" if len(changed) > 1 else ""
            raise UsageError(f"--resume: {changed[0]}{more} changed since {out} was started (its size or modification "
                             f"time): the run's features are of the old image; use --overwrite to start again")
    if old != config:
        raise UsageError(f"--resume: {out} was started with other images or options; use --overwrite to start again")
    return PHASES[PHASES.index(phase) + 1] if phase in PHASES[:-1] else "prepare"


# -- running pycolmap -------------------------------------------------------------------------------------
def space_needed(n_images: int, pixels: int, matcher: str) -> int:
    """Bytes `run_sfm` asks to find free for `n_images` of `pixels` each (see `FEATURE_BYTES`)."""
    per_image = int(FEATURE_BYTES * min(1.0, pixels / 1e6)) + (64 << 10)
    pairs = n_images * (n_images - 1) // 2 if matcher == "exhaustive" else n_images * 14  # overlap 10 + 2^k
    return n_images * per_image + pairs * PAIR_BYTES + SPACE_MARGIN


def check_images(source: SfmSource, camera: CameraSpec | None) -> int:
    """Read every image once; returns the largest image's pixel count.

    A one-line DataError names an image that cannot be read or is under `MIN_IMAGE_SIDE` (COLMAP would skip
    the first without a word, and crash, SIGSEGV, on the second); a `--camera` whose principal point lies
    outside the images is a UsageError.
    """
    from depthkit.io.images import read_rgb

    bad: list[str] = []
    sizes: set[tuple[int, int]] = set()
    for im in source.images:
        try:
            h, w = read_rgb(im.path).shape[:2]
        except DataError as err:
            bad.append(str(err))
            continue
        if min(h, w) < MIN_IMAGE_SIDE:
            bad.append(f"{im.path}: {w}x{h} pixels, under the {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE} that SIFT needs")
        sizes.add((w, h))
    if bad:
        more = f"; and {len(bad) - 1} more" if len(bad) > 1 else ""
        raise DataError(f"sfm: {len(bad)} of {len(source.images)} images cannot be used ({bad[0]}{more}); "
                        f"remove or replace them, or leave them out with --limit/--every")
    if len(sizes) > 1 and (camera is not None or source.sequence):
        shown = ", ".join(f"{w}x{h}" for w, h in sorted(sizes)[:4]) + (", ..." if len(sizes) > 4 else "")
        if source.sequence:
            raise DataError(f"{source.root}: the sequence's images come in {len(sizes)} sizes ({shown}); its frames "
                            f"share one camera, so they must have one size")
        raise UsageError(f"--camera: the images come in {len(sizes)} sizes ({shown}); one camera describes images "
                         f"of one size: resize them, or leave --camera out (a camera per size is then estimated)")
    pp = camera.principal_point() if camera is not None else None
    if pp is not None:
        for w, h in sorted(sizes):
            if not (0.0 <= pp[0] <= w and 0.0 <= pp[1] <= h):
                raise UsageError(f"--camera: the principal point ({pp[0] - 0.5:g}, {pp[1] - 0.5:g}) lies outside the "
                                 f"{w}x{h} images (cx, cy are pixels from the top-left pixel's centre)")
    return max((w * h for w, h in sizes), default=1 << 20)


def check_space(out: Path, n_images: int, pixels: int, matcher: str) -> None:
    """A one-line DataError when the file system of `out` holds less than `space_needed` (before any write)."""
    from depthkit.io.outfolder import free_bytes, nearest_existing

    free = free_bytes(nearest_existing(out))
    need = space_needed(n_images, pixels, matcher)
    if free is not None and free < need:
        raise DataError(f"--out {out}: about {need / 2**20:.0f} MiB may be needed for the features and matches of "
                        f"{n_images} images, {free / 2**20:.1f} MiB are free there; free some space or "
                        f"choose another --out")


def _say(progress: bool, text: str) -> None:
    if progress:
        from depthkit.progress import eprint

        eprint(f"sfm: {text}")


def _prepare(out: Path, source: SfmSource) -> None:
    (out / "images").mkdir(parents=True, exist_ok=True)
    for im in source.images:
        link = out / "images" / im.name
        if not link.is_symlink() and not link.exists():
            os.symlink(im.path, link)
        if im.depth is not None:
            (out / "depth").mkdir(exist_ok=True)
            d = out / "depth" / (Path(im.name).stem + Path(im.depth).suffix)
            if not d.is_symlink() and not d.exists():
                os.symlink(im.depth, d)


#: Threads of the extraction and mapping phases (matching takes every core). pycolmap numbers the images in the order
#: its extraction threads finish them, so on more than one thread the image ids, and with them the pairs' matches, their
#: verified inliers and the model, changed from run to run (TUM fr1/rpy every 3rd: 28 to 34 images registered over 8
#: runs); bundle adjustment on more than one thread sums in the order its threads finish, and on a busy machine the
#: poses changed in their last digits. On one thread each, the database and the model are bit-identical from run to
#: run (`benchmarks/sfm.md`, "Run to run"), for about 10 s more on 34 images at 640×480.
EXTRACT_THREADS = MAP_THREADS = 1


def _extract(out: Path, source: SfmSource, camera: CameraSpec | None, threads: int, progress: bool,
             colmap_log: bool) -> None:
    from depthkit.colmap_process import run_phase

    job = {"database": str(out / "database.db"), "images": str(out / "images"),
           "threads": min(threads, EXTRACT_THREADS), "names": [im.name for im in source.images], "chunk": EXTRACT_CHUNK,
           "single_camera": bool(source.sequence or camera is not None),
           "camera_model": camera.model if camera is not None else None,
           "camera_params": camera.reader_params() if camera is not None and camera.params else None}
    run_phase("extract", job, lambda text: _say(progress, text), colmap_log)


def _match(out: Path, matcher: str, threads: int, progress: bool, colmap_log: bool) -> None:
    from depthkit.colmap_process import run_phase

    job = {"database": str(out / "database.db"), "matcher": matcher, "threads": threads}
    run_phase("match", job, lambda text: _say(progress, text), colmap_log)


def _map(pycolmap: Any, out: Path, n_images: int, camera: CameraSpec | None, threads: int, progress: bool,
         colmap_log: bool) -> dict[int, Any]:
    """The models mapping found, by COLMAP's index (read back from the child's output folder)."""
    from depthkit.colmap_process import run_phase

    work = out / ".depthkit-sfm-models"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    job: dict[str, Any] = {"database": str(out / "database.db"), "images": str(out / "images"), "models": str(work),
                           "threads": min(threads, MAP_THREADS), "n_images": n_images, "fixed_camera": False}
    if camera is not None and camera.params:
        job.update(fixed_camera=True, max_extra_param=max([1.0] + [abs(p) * 2 for p in camera.params[4:]]))
    run_phase("map", job, lambda text: _say(progress, text), colmap_log)
    models = {int(d.name): pycolmap.Reconstruction(str(d)) for d in sorted(work.iterdir())
              if d.is_dir() and d.name.isdigit()}
    shutil.rmtree(work, ignore_errors=True)
    return models


def run_sfm(source: SfmSource, out: str | Path, matcher: str | None = None, camera: str | None = None,
            resume: bool = False, overwrite: bool = False, progress: bool = True, threads: int | None = None,
            colmap_log: bool = False) -> SfmReport:
    """Run the four phases into `out` (see the module docstring); returns the report.

    `out` is claimed for the run (`depthkit.io.outfolder.claim_folder`): of two runs started into it at
    once, one is refused in one line (exit 1) instead of both passing the state file's pid check. `threads`: the
    matching phase's threads (None or 0: every core this process may use; extraction and mapping take at most
    `EXTRACT_THREADS` / `MAP_THREADS`, so that the model is reproducible)."""
    from depthkit.colmap_model import require_pycolmap
    from depthkit.io.outfolder import check_name_lengths, check_writable_parent, claim_folder, release_folder
    from depthkit.io.paths import check_resolvable

    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 0):
        raise UsageError(f"threads: expected a whole number of threads (0 or None: every core), got {threads!r}")
    if not str(out).strip():  # '' was the current folder and ' ' a folder named so, as no other command takes them
        raise UsageError("--out: empty path; give the folder to write to")
    check_resolvable(out, "out")
    pycolmap = require_pycolmap("depthkit sfm")
    out = Path(out)
    check_name_lengths(out, "--out")  # first: a name no file system takes makes the claim's stat an OSError
    check_writable_parent(out, "--out")  # the claim file goes beside `out`: a read-only place is a usage error
    claim_folder(out, f"--out {out}")
    try:
        return _run_claimed(pycolmap, source, out, matcher, camera, resume, overwrite, progress, threads, colmap_log)
    finally:
        release_folder(out)


def image_stamps(source: SfmSource) -> list[list[int] | None]:
    """[size, mtime_ns] of each image (None where it cannot be stat'ed: `check_images` names it), kept in the run's
    state: an image replaced or edited in place between a stopped run and `--resume` made the resumed phases use
    the features of the old one without a word; now the resume is refused as "started with other images"."""
    stamps: list[list[int] | None] = []
    for im in source.images:
        try:
            st = os.stat(im.path)
        except OSError:
            stamps.append(None)
            continue
        stamps.append([st.st_size, st.st_mtime_ns])
    return stamps


def _run_claimed(pycolmap: Any, source: SfmSource, out: Path, matcher: str | None, camera: str | None,
                 resume: bool, overwrite: bool, progress: bool, threads: int | None, colmap_log: bool) -> SfmReport:
    from depthkit.colmap_process import ColmapStopped
    from depthkit.signals import handle_signals

    if len(source.images) < 2:
        raise DataError(f"{source.root}: sfm needs at least 2 images, found {len(source.images)} "
                        f"(PNG/JPEG files, or the frames of rgb.txt / rgb/ / color/ / images/ after --every/--limit)"
                        f"{source.left_out}")
    cam_text = camera or source.camera
    cam = CameraSpec.parse(cam_text) if cam_text else None
    how = choose_matcher(source, matcher)
    config = {"source": str(source.root.absolute()), "kind": source.kind, "images": [asdict(i) for i in source.images],
              "matcher": how, "camera": cam_text, "files": image_stamps(source)}
    start = check_out(out, source, config, resume, overwrite)
    if start == "done":
        report = _stored_report(out)
        _say(progress, f"{out} already holds this model ({report.registered}/{report.images} images registered)")
        return report
    fresh = start == "prepare" and not out.exists()
    threads = threads or len(os.sched_getaffinity(0))
    pycolmap.logging.minloglevel = 0 if colmap_log else 3
    state = read_state(out) or {}
    seconds: dict[str, float] = dict(state.get("seconds", {}))
    n = len(source.images)
    if start in ("prepare", "extract", "match"):
        check_space(out, n, check_images(source, cam), how)
    if start == "prepare":  # after every refusal: a refused run's one line stays its only one
        warn_before_work(source, how)
    phase = start
    with handle_signals():
        try:
            out.mkdir(parents=True, exist_ok=True)
            if start == "prepare":  # from now on the folder is a (half-written) sfm run: --resume finds it
                _write_state(out, {"phase": "started", "config": config, "seconds": {}, "pid": os.getpid()})
            for phase in PHASES[PHASES.index(start):-1]:
                t0 = time.perf_counter()
                if phase == "prepare":
                    _prepare(out, source)
                elif phase == "extract":
                    _say(progress, f"extract: SIFT features of {n} images (camera {cam_text or 'estimated'})")
                    _extract(out, source, cam, threads, progress, colmap_log)
                elif phase == "match":
                    _say(progress, f"match: {how}")
                    _match(out, how, threads, progress, colmap_log)
                else:
                    _say(progress, "map: incremental mapping")
                    models = _map(pycolmap, out, n, cam, threads, progress, colmap_log)
                    report = _finish(out, models, source, how, cam_text, seconds)
                seconds[phase] = round(time.perf_counter() - t0, 3)
                if phase != "map":
                    _say(progress, f"{phase} done ({seconds[phase]:.1f} s)")
                _write_state(out, {"phase": phase, "config": config, "seconds": seconds, "pid": os.getpid(),
                                   "depth_scale": source.depth_scale, "images": config["images"]})
        except (DataError, OSError, RuntimeError, ColmapStopped) as err:
            from depthkit.io.outfolder import out_of_space

            full = out_of_space(err if isinstance(err, (DataError, OSError)) else OSError(str(err)), out)  # no errno
            if full is None and isinstance(err, ColmapStopped):
                raise ColmapStopped(f"{err}; {out} stays half-written: --resume runs the phase again") from None
            if full is None and not isinstance(err, DataError):
                raise  # a bug: the folder stays marked half-written for --resume
            if fresh:
                shutil.rmtree(out, ignore_errors=True)
            else:
                _clear(out)
            if full is not None:
                what = f"COLMAP: {err.reason}" if isinstance(err, ColmapStopped) else full
                raise DataError(f"--out {out}: no space left on the device in phase {phase}" +
                                (f" ({what})" if what else "") + "; nothing was kept there") from None
            raise
        except KeyboardInterrupt as err:  # Ctrl-C / SIGTERM (depthkit.signals.Interrupted): say what stays
            last = (read_state(out) or {}).get("phase")
            err.note = (f"{out} stays half-written (last finished phase: "  # type: ignore[attr-defined]
                        f"{'none' if last in (None, 'started') else last}); rerun with --resume to continue it")
            raise
    report.seconds = seconds
    _write_state(out, {"phase": "done", "config": config, "seconds": seconds, "depth_scale": source.depth_scale,
                       "images": config["images"], "report": report.to_dict()})
    _say(progress, f"registered {report.registered}/{report.images} images, {report.points} points, "
                   f"{report.observations_per_image:.0f} observations per image -> {out / 'sparse' / '0'}")
    return report


def warn_before_work(source: SfmSource, how: str) -> None:
    """The warnings of a fresh run: the files a photo folder's listing left out, and names out of number order
    for sequential matching (`warn_text_order`)."""
    if source.left_out:
        folder = source.root / "images" if source.kind == "colmap" else source.root
        log.warning("sfm: %s: %s", folder, source.left_out[2:])
    if how == "sequential":
        warn_text_order(source)


def warn_text_order(source: SfmSource) -> None:
    """One warning when the images, in name order as text, are not in the order of the numbers in their names
    (frame_10.png before frame_2.png): sequential matching pairs each image with its next ones in the list, so
    frames of a video named without zero padding were matched with frames far apart in time, without a word."""
    from depthkit.io.namefold import number_order_break

    names = [im.name for im in source.images]
    first = None if source.kind == "tum" else number_order_break(names)
    if first is None:
        return
    log.warning("sfm: the images are taken in name order as text (%s before %s), and sequential matching pairs each "
                "with its next ones in that order: name them with zero-padded numbers (frame_0002.png), or give "
                "--matcher exhaustive", names[first], names[first + 1])


def _stored_report(out: Path) -> SfmReport:
    """The report of a finished run's state file; a one-line UsageError when it was damaged or edited."""
    stored = (read_state(out) or {}).get("report")
    try:
        if not isinstance(stored, dict):
            raise TypeError("no report")
        report = SfmReport(**{**stored, "out": out})
        if not all(isinstance(getattr(report, k), int) for k in ("images", "registered", "points")):
            raise TypeError("counts are not integers")
    except TypeError:
        raise UsageError(f"--resume: {out / STATE_FILE} marks the model finished but holds no readable report "
                         f"(edited or damaged?); pass --overwrite to make the model again") from None
    return report


def _finish(out: Path, models: dict[int, Any], source: SfmSource, matcher: str, camera: str | None,
            seconds: dict[str, float]) -> SfmReport:
    if not models:
        hint = ("the images may overlap too little or be too blurred; try more frames (a smaller --every), "
                "--matcher exhaustive" + ("" if camera else ", or known intrinsics with --camera PINHOLE:fx,fy,cx,cy"))
        raise DataError(f"sfm: mapping registered no image (phase map: {len(source.images)} images, no initial pair "
                        f"with enough matches and parallax); {hint}")
    sizes = sorted(((int(r.num_reg_images()), int(r.num_points3D()), k) for k, r in models.items()), reverse=True)
    best = models[sizes[0][2]]
    if not sizes[0][1]:  # registered images but no point survived the triangulation-angle filter
        raise DataError(f"sfm: mapping registered {sizes[0][0]} of {len(source.images)} images but kept no 3-D point "
                        f"(phase map: too little parallax between the images); try images further apart "
                        f"(a larger --every) or more of them")
    target = out / "sparse" / "0"
    shutil.rmtree(out / "sparse", ignore_errors=True)
    target.mkdir(parents=True)
    best.write(str(target))
    registered = {best.images[i].name for i in best.reg_image_ids()}
    return SfmReport(out=out, images=len(source.images), registered=len(registered), points=int(best.num_points3D()),
                     seconds=seconds, models=[{"registered": s[0], "points": s[1]} for s in sizes],
                     unregistered=[im.name for im in source.images if im.name not in registered],
                     observations_per_image=float(best.compute_mean_observations_per_reg_image()),
                     mean_track_length=float(best.compute_mean_track_length()),
                     mean_reprojection_error=float(best.compute_mean_reprojection_error()),
                     matcher=matcher, camera=camera or "estimated")
