"""COLMAP sparse models: find one, read it (through pycolmap) into numpy, write one as text.

A model folder holds `cameras`, `images` and `points3D`, each as `.bin` or `.txt`
(COLMAP 4 adds `rigs` and `frames`; a model without them is read with one camera per
image, as COLMAP does). COLMAP's layout puts it at `ROOT/sparse/0/` beside `ROOT/images/`.

`read_model(folder)` turns a model into a `ColmapModel`: plain numpy arrays, so a dataset
built on it is small and picklable and workers need no pycolmap object. Conventions:

- COLMAP's image coordinates put the centre of the top-left pixel at (0.5, 0.5);
  depthkit's (`depthkit.camera`) put it at (0, 0). `CameraInfo.params` are COLMAP's own;
  `pinhole_intrinsics` converts (cx − 0.5, cy − 0.5).
- `ImageInfo.cam_from_world` is COLMAP's world-to-camera 4×4 (x right, y down, z forward,
  as depthkit's); its inverse is depthkit's camera-to-world pose.

pycolmap is the optional extra `depthkit[colmap]`; without it `require_pycolmap` is a one-line
UsageError with the install hint. `write_text_model` needs no pycolmap.
"""
from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.colmap_text import BOM
from depthkit.errors import DataError, UsageError

log = logging.getLogger("depthkit")

#: The three files of a model (each `.bin` or `.txt`).
MODEL_FILES = ("cameras", "images", "points3D")
#: Camera models that are a pinhole camera as they are.
PINHOLE_MODELS = ("PINHOLE", "SIMPLE_PINHOLE")
INSTALL_HINT = "pip install 'depthkit[colmap]'"
#: A pose quaternion whose norm is off 1 by more than this is normalised with a warning (COLMAP writes 17 digits;
#: one typed with 4 decimals is off by less than 1e-3).
UNIT_TOLERANCE = 1e-3


def require_pycolmap(what: str = "reading a COLMAP model") -> Any:
    """The pycolmap module, or a one-line UsageError (exit 2) naming the extra that installs it.

    Importing pycolmap installs glog's failure handlers for SIGTERM and SIGINT (among others), which print a
    native stack trace and kill the process; depthkit's own handlers (`depthkit.signals`) or the defaults are
    put back, so Ctrl-C and SIGTERM still end in one line and exit 130/143.
    """
    import signal
    import threading

    main = threading.current_thread() is threading.main_thread()
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} if main else {}
    try:
        import pycolmap
    except ImportError:
        raise UsageError(f"{what} needs pycolmap, which is not installed: {INSTALL_HINT}") from None
    finally:
        for sig, handler in before.items():
            if handler is not None:
                signal.signal(sig, handler)
    return pycolmap


@dataclass(frozen=True)
class CameraInfo:
    """One COLMAP camera: `model` name (e.g. "PINHOLE"), image size in pixels, COLMAP's `params`."""

    id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]

    @property
    def is_pinhole(self) -> bool:
        return self.model in PINHOLE_MODELS


@dataclass
class ImageInfo:
    """One image of a model: `cam_from_world` 4×4 float64 (None when not registered), observed point ids."""

    id: int
    name: str
    camera_id: int
    cam_from_world: np.ndarray | None
    point_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def registered(self) -> bool:
        return self.cam_from_world is not None


@dataclass
class ColmapModel:
    """A sparse model as arrays: `xyz` N×3 float64 world points, `track_length` N int32 (images that
    observe each point), `error` N float32 (mean reprojection error, pixels), `rgb` N×3 uint8, the
    COLMAP ids `point_ids` N int64 that `ImageInfo.point_ids` refer to, and `tri_angle` N float32
    (degrees, `triangulation_angles`: the largest angle between two of the point's viewing rays)."""

    folder: Path
    cameras: dict[int, CameraInfo]
    images: list[ImageInfo]
    point_ids: np.ndarray
    xyz: np.ndarray
    track_length: np.ndarray
    error: np.ndarray
    rgb: np.ndarray
    tri_angle: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))

    def rows(self, ids: np.ndarray) -> np.ndarray:
        """Row index in `xyz` of each COLMAP point id (ids must exist)."""
        order = np.argsort(self.point_ids, kind="stable")
        pos = np.searchsorted(self.point_ids[order], ids)
        return order[np.clip(pos, 0, max(len(order) - 1, 0))]


# -- locating a model ------------------------------------------------------------------------------
def _has(folder: Path, stem: str) -> Path | None:
    for suffix in (".bin", ".txt"):
        p = folder / f"{stem}{suffix}"
        if p.is_file():
            return p
    return None


def is_model_folder(folder: Path) -> bool:
    """True for a folder holding COLMAP `cameras` and `images` files (`.bin` or `.txt`)."""
    return folder.is_dir() and _has(folder, "cameras") is not None and _has(folder, "images") is not None


def model_folder(root: Path) -> Path | None:
    """The model of a COLMAP layout: `root` itself, `root/sparse/0`, `root/sparse`, or None."""
    for cand in (root, root / "sparse" / "0", root / "sparse"):
        if is_model_folder(cand):
            return cand
    return None


def _entry_problem(folder: Path) -> str | None:
    """A model file of `folder` (cameras, images, points3D .bin/.txt) that is there but no regular file (a folder,
    a named pipe, a broken link), named with what is wrong; None when there is none."""
    import os

    from depthkit.io.paths import entry_problem

    for stem in MODEL_FILES:
        for suffix in (".bin", ".txt"):
            p = folder / f"{stem}{suffix}"
            problem = entry_problem(p) if os.path.lexists(p) else None
            if problem:
                return f"{p}: {problem}; expected the COLMAP model's {stem} file"
    return None


def model_problem(root: Path) -> str | None:
    """What is wrong with the model of a folder laid out as COLMAP's (`images/` beside `sparse/`) that `model_folder`
    found none in: an empty `sparse/0` (or `sparse/`), a model file that is a folder or no regular file, a missing
    cameras or images file. None for a folder without that layout."""
    if not (root / "images").is_dir() or not (root / "sparse").is_dir():
        return None
    folder = root / "sparse" / "0" if (root / "sparse" / "0").is_dir() else root / "sparse"
    problem = _entry_problem(folder)
    if problem:
        return problem
    names = sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))
    if not names:
        return (f"{folder}: the COLMAP model folder is empty (expected cameras, images and points3D as .bin or .txt; "
                f"did the mapping register any image?)")
    missing = [stem for stem in ("cameras", "images") if _has(folder, stem) is None]
    shown = ", ".join(names[:6]) + (f", … ({len(names)} entries)" if len(names) > 6 else "")
    return (f"{folder}: no COLMAP model: {' and '.join(f'{m}.bin/.txt' for m in missing)} missing (it holds "
            f"{shown}; expected cameras, images and points3D as .bin or .txt)")


def image_folder(root: Path, model: Path) -> Path | None:
    """The image folder of a layout: `images/` of the root (COLMAP's layout), else beside the model."""
    for cand in (root / "images", model / "images", model.parent / "images", model.parent.parent / "images"):
        if cand.is_dir():
            return cand
    return None


def points_file(model: Path) -> Path:
    """`points3D.bin` / `.txt` of a model folder, or a DataError naming the folder."""
    found = _has(model, "points3D")
    problem = _entry_problem(model) if found is None else None
    if problem:
        raise DataError(problem)
    if found is None:
        raise DataError(f"{model}: COLMAP model without points3D.bin or points3D.txt (the sparse points are the "
                        f"samples; export the whole model)")
    return found


# -- reading ---------------------------------------------------------------------------------------
def model_format(folder: Path) -> str:
    """"bin" or "txt": the files pycolmap reads (COLMAP: all three .bin, else all three .txt); a DataError for a mix."""
    for suffix in ("bin", "txt"):
        if all((folder / f"{stem}.{suffix}").is_file() for stem in MODEL_FILES):
            return suffix
    present = [p.name for stem in MODEL_FILES for p in (folder / f"{stem}.bin", folder / f"{stem}.txt") if p.is_file()]
    raise DataError(f"{folder}: the COLMAP model mixes binary and text files ({', '.join(present)}); COLMAP reads "
                    f"cameras, images and points3D all as .bin or all as .txt (convert with colmap model_converter)")


def read_model(folder: str | Path) -> ColmapModel:
    """Read a COLMAP model folder (binary or text) into a `ColmapModel`; one-line errors for bad input."""
    from depthkit.colmap_binary import check_binary_model
    from depthkit.colmap_text import check_text_model

    folder = Path(folder)
    points_file(folder)
    fmt = model_format(folder)
    both = fmt == "bin" and all((folder / f"{stem}.txt").is_file() for stem in MODEL_FILES)
    if fmt == "bin":
        check_binary_model(folder)
    if fmt == "txt" or both:
        check_text_model(folder)
    pycolmap = require_pycolmap()
    rec = _reconstruction(pycolmap, folder, fmt)
    cameras = {int(cid): CameraInfo(int(cid), str(c.model_name), int(c.width), int(c.height),
                                    tuple(float(p) for p in c.params)) for cid, c in rec.cameras.items()}
    n = rec.num_points3D()
    ids = np.zeros(n, np.int64)
    xyz = np.zeros((n, 3), np.float64)
    track = np.zeros(n, np.int32)
    error = np.zeros(n, np.float32)
    rgb = np.zeros((n, 3), np.uint8)
    viewers: list[np.ndarray] = []
    for i, (pid, p) in enumerate(sorted(rec.points3D.items())):
        ids[i], xyz[i], track[i], error[i], rgb[i] = pid, p.xyz, p.track.length(), p.error, p.color
        viewers.append(np.array([e.image_id for e in p.track.elements], dtype=np.int64))
    images = []
    unnormalised: list[str] = []
    listing = folder / f"images.{fmt}"
    frames = folder / f"frames.{fmt}"  # COLMAP 4: an image's pose is its frame's (images.* poses are not read)
    for iid, im in sorted(rec.images.items()):
        name = _image_name(im, int(iid), listing)
        pose = None
        if im.has_pose:
            where = (f"{frames}: the frame of image {iid} ({name})" if frames.is_file() else
                     f"{listing}: image {iid} ({name})")
            pose = _cam_from_world(im.cam_from_world(), where)
            norm = float(np.linalg.norm(im.cam_from_world().rotation.quat))
            if abs(norm - 1.0) > UNIT_TOLERANCE:
                unnormalised.append(f"{where}: the rotation quaternion (QW QX QY QZ) has norm {norm:.4g}, not 1")
        obs = np.array([p.point3D_id for p in im.points2D if p.has_point3D()], dtype=np.int64)
        unknown = obs[~np.isin(obs, ids)] if ids.size else obs[:0]  # no points at all: the dataset says so
        if unknown.size:  # pycolmap keeps them; `ColmapModel.rows` would give them another point's row
            raise DataError(f"{listing}: image {iid} ({name}) observes 3-D point {int(unknown[0])}, which "
                            f"points3D.{fmt} does not hold ({unknown.size} such observation(s)); expected every "
                            f"POINT3D_ID of an image to be a point of the model (-1 for none)")
        images.append(ImageInfo(int(iid), name, int(im.camera_id), pose, obs))
    bad = np.flatnonzero(~np.all(np.isfinite(xyz), axis=1))
    if bad.size:
        raise DataError(f"{folder / f'points3D.{fmt}'}: 3-D point {int(ids[bad[0]])} has NaN or infinite coordinates "
                        f"({bad.size} such point(s))")
    _check_spread(folder / f"points3D.{fmt}", ids, xyz)
    if both:
        differs = _disagreement(rec, _reconstruction(pycolmap, folder, "txt"), folder)
        if differs:
            raise DataError(f"{folder}: holds the model twice, as .bin and as .txt files, and they disagree "
                            f"({differs}); COLMAP reads the .bin files: delete the set that is out of date")
    if fmt == "bin":  # the log lines once the model is read, so that an error stays the only line
        _say_which(folder, both)
    if unnormalised:
        more = f" ({len(unnormalised) - 1} more image(s) too)" if len(unnormalised) > 1 else ""
        log.warning("%s%s; normalised, as COLMAP does", unnormalised[0], more)
    centres = {im.id: camera_centre(im.cam_from_world) for im in images if im.cam_from_world is not None}
    return ColmapModel(folder, cameras, images, ids, xyz, track, error, rgb,
                       triangulation_angles(xyz, viewers, centres))


def _say_which(folder: Path, both: bool) -> None:
    """One log line for a binary model with text files beside it: COLMAP reads the .bin files."""
    stray = [f"{stem}.txt" for stem in (*MODEL_FILES, "rigs", "frames") if (folder / f"{stem}.txt").is_file()]
    if both:
        log.info("%s: holds the model as .bin and as .txt files; reading the .bin files, as COLMAP does (the .txt "
                 "files must hold the same model)", folder)
    elif stray:
        log.warning("%s: reading the binary model (.bin files), as COLMAP does; %s beside it %s ignored (not a "
                    "whole text model)", folder, ", ".join(stray), "is" if len(stray) == 1 else "are")


def _check_spread(path: Path, ids: np.ndarray, xyz: np.ndarray) -> None:
    """A DataError for a model of two or more 3-D points that all lie at one position (no scene has that)."""
    if len(xyz) >= 2 and not np.ptp(xyz, axis=0).any():
        raise DataError(f"{path}: all {len(xyz)} 3-D points lie at one position {xyz[0].tolist()} (3-D points "
                        f"{int(ids[0])} to {int(ids[-1])}); expected the points of a scene (did the writer fill in "
                        f"one value?)")


def _reconstruction(pycolmap: Any, folder: Path, fmt: str) -> Any:
    """The pycolmap Reconstruction of the `fmt` ("bin" or "txt") files of `folder`; a one-line DataError naming them.

    Text files that start with a UTF-8 byte-order mark, which COLMAP reads as part of the first line, are given to
    pycolmap as copies without it (in a temporary folder; the user's files stay as they are)."""
    texts = [folder / f"{stem}.txt" for stem in (*MODEL_FILES, "rigs", "frames")] if fmt == "txt" else []
    texts = [p for p in texts if p.is_file()]
    if any(_starts_with_bom(p) for p in texts):
        import tempfile

        with tempfile.TemporaryDirectory(prefix="depthkit-colmap-") as tmp:
            try:
                for src in texts:
                    data = src.read_bytes()
                    (Path(tmp) / src.name).write_bytes(data[len(BOM):] if data.startswith(BOM) else data)
            except OSError as err:
                raise DataError(f"{folder}: its text files start with a UTF-8 byte-order mark, which COLMAP cannot "
                                f"read, and copying them without it into {tmp} failed ({err.strerror or err}); "
                                f"remove the mark (the first 3 bytes) or free space there") from None
            return _read_reconstruction(pycolmap, Path(tmp), folder, fmt)
    return _read_reconstruction(pycolmap, folder, folder, fmt)


def _starts_with_bom(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(len(BOM)) == BOM


def _read_reconstruction(pycolmap: Any, source: Path, folder: Path, fmt: str) -> Any:
    try:
        rec = pycolmap.Reconstruction()
        (rec.read_binary if fmt == "bin" else rec.read_text)(str(source))
    except Exception as err:  # noqa: BLE001 - pycolmap raises RuntimeError/ValueError with a C++ message
        text = str(err).strip().splitlines()[-1] if str(err).strip() else type(err).__name__
        files = ", ".join(f"{stem}.{fmt}" for stem in MODEL_FILES)
        raise DataError(f"{folder}: cannot read the COLMAP model ({files}: {text[:160]}); expected the files as COLMAP "
                        f"writes them (one cut short or edited by hand?)") from None
    return rec


def _disagreement(binary: Any, text: Any, folder: Path) -> str | None:
    """What differs between the .bin and the .txt files of one model folder (None: they hold the same model, as
    `colmap model_converter` writes them: cameras, image names and poses, 3-D points to 1e-6)."""
    def close(a: Any, b: Any) -> bool:
        a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
        return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-6, atol=1e-6))

    for what, a, b in (("camera", binary.cameras, text.cameras), ("image", binary.images, text.images),
                       ("3-D point", binary.points3D, text.points3D)):
        if len(a) != len(b):
            return f"{len(a)} {what}(s) in the .bin files, {len(b)} in the .txt files"
        if set(a) != set(b):
            return f"{what} {min(set(a) ^ set(b))} is in only one of them"
    for cid, c in binary.cameras.items():
        t = text.cameras[cid]
        if (c.model_name, c.width, c.height) != (t.model_name, t.width, t.height) or not close(c.params, t.params):
            return (f"camera {cid}: {c.model_name} {c.width}x{c.height} {[float(p) for p in c.params]} in "
                    f"cameras.bin, {t.model_name} {t.width}x{t.height} {[float(p) for p in t.params]} in cameras.txt")
    for iid, im in binary.images.items():
        t = text.images[iid]
        name, other = _image_name(im, iid, folder / "images.bin"), _image_name(t, iid, folder / "images.txt")
        if (name, im.camera_id, im.has_pose) != (other, t.camera_id, t.has_pose) or (
                im.has_pose and not close(im.cam_from_world().matrix(), t.cam_from_world().matrix())):
            return f"image {iid}: {name!r} in images.bin, {other!r} in images.txt, camera, pose or registration differ"
    ids = sorted(binary.points3D)
    a = np.array([binary.points3D[i].xyz for i in ids]).reshape(-1, 3)
    b = np.array([text.points3D[i].xyz for i in ids]).reshape(-1, 3)
    if not close(a, b):
        i = int(np.argmax(np.abs(a - b).max(axis=1)))
        return f"3-D point {ids[i]}: {a[i].tolist()} in points3D.bin, {b[i].tolist()} in points3D.txt"
    return None


def _image_name(image: Any, iid: int, listing: Path) -> str:
    """The name of a pycolmap Image; a DataError naming `listing` for a name that is not UTF-8 or names no file."""
    import posixpath

    try:
        name = str(image.name)
    except UnicodeDecodeError as err:  # pybind11 decodes COLMAP's std::string as UTF-8
        raw = err.object
        raise DataError(f"{listing}: image {iid}: its name {raw!r} is not UTF-8 text (byte {err.start}: "
                        f"{raw[err.start:err.start + 1]!r}); rename the image file and the model's image "
                        f"to a UTF-8 name") from None
    if posixpath.normpath(name.replace("\\", "/")) == ".":
        raise DataError(f"{listing}: image {iid} is named {name!r}, which names no file; expected the image's path "
                        f"relative to the image folder (e.g. 'frame0001.png')")
    return name


def _cam_from_world(rigid: Any, where: str) -> np.ndarray:
    """COLMAP's world-to-camera 4×4 of a pycolmap Rigid3d, its quaternion normalised as COLMAP's text reader does;
    a DataError naming `where` for a quaternion of zero norm or a non-finite or absurd translation."""
    from depthkit.poses import check_translation, quaternion_to_matrix

    q = np.asarray(rigid.rotation.quat, dtype=np.float64)  # x, y, z, w
    t = np.asarray(rigid.translation, dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(norm) or norm < 1e-9:
        raise DataError(f"{where}: the rotation quaternion (QW QX QY QZ) {q[[3, 0, 1, 2]].tolist()} has norm "
                        f"{norm:.3g}; expected a unit quaternion")
    if not np.all(np.isfinite(t)):
        raise DataError(f"{where}: the translation (TX TY TZ) {t.tolist()} holds NaN or infinite values")
    check_translation(t, where)
    pose = np.eye(4)
    pose[:3, :3] = quaternion_to_matrix(q / norm, where)
    pose[:3, 3] = t
    return pose


def camera_centre(cam_from_world: np.ndarray) -> np.ndarray:
    """World position (3,) of a camera from its world-to-camera 4×4 (−Rᵀt)."""
    m = np.asarray(cam_from_world, dtype=np.float64)
    return -m[:3, :3].T @ m[:3, 3]


def triangulation_angles(xyz: np.ndarray, viewers: Sequence[np.ndarray], centres: dict[int, np.ndarray]) -> np.ndarray:
    """N float32 degrees: for each point the largest angle between the rays to it from two of its `viewers`.

    COLMAP's convention (its `filter_min_tri_angle` keeps a point when any pair of its track's
    cameras sees it under at least that angle): the maximum over the track's image pairs.
    `viewers[i]` are the image ids observing point i (ids without a centre, unregistered, are
    skipped); a point with fewer than two distinct centres gets 0.
    """
    out = np.zeros(len(xyz), np.float32)
    by_length: dict[int, list[int]] = {}
    rays_of: list[np.ndarray] = []
    for i, ids in enumerate(viewers):
        c = np.array([centres[j] for j in dict.fromkeys(ids.tolist()) if j in centres]).reshape(-1, 3)
        rays_of.append(c)
        by_length.setdefault(len(c), []).append(i)
    for n, rows in by_length.items():
        if n < 2:
            continue
        rays = np.asarray(xyz, np.float64)[rows][:, None, :] - np.stack([rays_of[i] for i in rows])  # P×n×3
        rays /= np.maximum(np.linalg.norm(rays, axis=2, keepdims=True), 1e-300)
        cos = np.einsum("pik,pjk->pij", rays, rays).reshape(len(rows), -1).min(axis=1)
        out[rows] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out


def pinhole_intrinsics(camera: CameraInfo) -> Intrinsics:
    """depthkit intrinsics of a PINHOLE / SIMPLE_PINHOLE camera (principal point moved by −0.5 px)."""
    p = camera.params
    if camera.model == "SIMPLE_PINHOLE":
        fx = fy = p[0]
        cx, cy = p[1], p[2]
    elif camera.model == "PINHOLE":
        fx, fy, cx, cy = p[:4]
    else:
        raise DataError(f"camera {camera.id}: model {camera.model} is not a pinhole camera")
    return Intrinsics(float(fx), float(fy), float(cx) - 0.5, float(cy) - 0.5, camera.width, camera.height)


# -- writing (text) ----------------------------------------------------------------------------------
def write_text_model(folder: str | Path, cameras: Sequence[CameraInfo], images: Sequence[ImageInfo],
                     xyz: np.ndarray, observations: Sequence[np.ndarray], error: np.ndarray | None = None,
                     rgb: np.ndarray | None = None) -> Path:
    """Write a COLMAP text model (cameras.txt, images.txt, points3D.txt) into `folder`.

    `images[i].cam_from_world` is world-to-camera (4×4); `observations[i]` is a K×3 array of
    (x, y, point index) in COLMAP's image coordinates (pixel centres at +0.5), the point index
    a row of `xyz` (N×3 world points). Point ids are the row + 1; `error` (N, pixels) and `rgb`
    (N×3 uint8) default to 0 and grey. Tracks are derived from the observations.
    """
    from depthkit.io.atomic import write_text_atomic
    from depthkit.poses import matrix_to_quaternion

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    error = np.zeros(len(xyz)) if error is None else np.asarray(error, dtype=np.float64)
    rgb = np.full((len(xyz), 3), 128, np.uint8) if rgb is None else np.asarray(rgb, dtype=np.uint8)
    lines = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]"]
    lines += [f"{c.id} {c.model} {c.width} {c.height} " + " ".join(repr(float(p)) for p in c.params) for c in cameras]
    write_text_atomic(out / "cameras.txt", "\n".join(lines) + "\n")
    tracks: list[list[str]] = [[] for _ in range(len(xyz))]
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "#   POINTS2D[] as (X, Y, POINT3D_ID)"]
    for im, obs in zip(images, observations, strict=True):
        m = np.asarray(im.cam_from_world, dtype=np.float64)
        qx, qy, qz, qw = matrix_to_quaternion(m[:3, :3])
        t = m[:3, 3]
        pose = " ".join(repr(float(v)) for v in (qw, qx, qy, qz, *t))
        lines.append(f"{im.id} {pose} {im.camera_id} {im.name}")
        obs = np.asarray(obs, dtype=np.float64).reshape(-1, 3)
        parts = []
        for k, (x, y, row) in enumerate(obs):
            r = int(row)
            parts.append(f"{float(x)!r} {float(y)!r} {r + 1 if r >= 0 else -1}")
            if r >= 0:
                tracks[r].append(f"{im.id} {k}")
        lines.append(" ".join(parts))
    write_text_atomic(out / "images.txt", "\n".join(lines) + "\n")
    lines = ["# 3D point list with one line of data per point:",
             "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    for i, p in enumerate(xyz):
        if tracks[i]:
            c = rgb[i]
            x, y, z = (repr(float(v)) for v in p)
            lines.append(f"{i + 1} {x} {y} {z} {int(c[0])} {int(c[1])} {int(c[2])} {float(error[i])!r} "
                         + " ".join(tracks[i]))
    write_text_atomic(out / "points3D.txt", "\n".join(lines) + "\n")
    return out
