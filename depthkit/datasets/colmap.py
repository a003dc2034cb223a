"""A COLMAP sparse model as a dataset: every registered image is a frame, its SfM points its samples.

    ROOT/images/...            the images the model was made from (COLMAP's layout)
    ROOT/sparse/0/             cameras, images, points3D (.bin or .txt); ROOT may also be the model folder itself
    ROOT/depth/<stem>.png|npy  optional ground truth, paired with the images by file stem (or `gt=DIR`)
    ROOT/depthkit-sfm.json     optional, written by `depthkit sfm`: time stamps, the depth PNG scale

Each registered image becomes a `Sample`:
- intrinsics from its camera: PINHOLE and SIMPLE_PINHOLE as they are (COLMAP's principal point
  − 0.5 px, depthkit's pixel-centre convention); every other perspective model (SIMPLE_RADIAL,
  OPENCV, fisheye models, …) is undistorted through pycolmap (`undistort_camera`: the pinhole
  camera COLMAP's own undistorter makes, image and ground truth resampled onto it); a model that
  cannot be (a spherical camera) is refused in one line;
- `pose`: the inverse of COLMAP's `cam_from_world` (camera-to-world), in the chosen scale;
- `sparse`: the z-depth of every 3-D point the image observes, at its projection (one per pixel,
  the nearest), or with `all_points` every point of the model that passes the z-buffer visibility
  test of `depthkit.pointmap` (splat radius `splat_radius` pixels);
- `sparse_hints`: `track_length`, `reprojection_error` (pixels) and `triangulation_angle` (degrees,
  the largest angle between two of the point's viewing rays, COLMAP's convention) of each sample's point;
- only points that pass `PointFilter` become samples: by default those seen by at least
  `MIN_TRACK_LENGTH` images (fewer in a small model) under COLMAP's minimum angle; short tracks
  were the worst points on a camera that mostly rotates (`benchmarks/sfm.md`). `depthkit.hints`
  turns the hints into a per-sample prior weight;
- `gt`: the paired depth image (0 where there is none), for `evaluate`.

Images of `images/` that the model did not register are listed in a warning and in
`Dataset.meta["unregistered"]`, and skipped. An image the model lists that is missing on disk
stays a frame that fails to load, so `batch`/`evaluate` record it in failures.csv and go on.
Depths and poses are in model units unless `scale` (`depthkit.scale.ScaleSpec`) says otherwise;
`Dataset.meta["scale"]` and every sample's `scale` record which.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.colmap_model import (
    CameraInfo,
    ColmapModel,
    image_folder,
    model_folder,
    model_format,
    pinhole_intrinsics,
    points_file,
    read_model,
)
from depthkit.datasets.base import Dataset, Sample, apply_limit, check_protocol
from depthkit.datasets.layout import IMAGE_SUFFIXES, list_files
from depthkit.distortion import DISTORTION_GRID, warp_failure
from depthkit.errors import DataError, UsageError
from depthkit.io.images import is_float_npy
from depthkit.pointmap import SPLAT_RADIUS, TOLERANCE, project_world, rasterize_samples, visible
from depthkit.scale import (
    ScaleSpec,
    Similarity,
    check_scene_depth,
    fit_trajectory,
    match_poses,
    read_poses,
    scale_from_gt,
)

log = logging.getLogger("depthkit")

#: The file `depthkit sfm` writes beside images/ and sparse/.
SFM_META = "depthkit-sfm.json"
#: Suffixes of ground-truth depth files.
DEPTH_SUFFIXES = (".png", ".npy")
#: Default point filter (see `PointFilter`), measured on TUM fr1/rpy (every 3rd frame, published distortion) and NYU
#: office_0011 (benchmarks/sfm.md): points seen by 2-4 images were 16-27 % off in median on TUM (5+ images: 9-12 %),
#: and dropping them took the TUM completion MAE from 0.635 to 0.518 m (NYU: unchanged, 0.811).
MIN_TRACK_LENGTH = 5
#: COLMAP's own minimum triangulation angle (degrees; its mapper keeps no point below it).
MIN_TRI_ANGLE = 1.5


@dataclass(frozen=True)
class PointFilter:
    """Which model points become samples: seen by at least `min_track_length` images (None: `MIN_TRACK_LENGTH`,
    at most half the registered images and at least 2, so a small model keeps its points), under a
    triangulation angle of at least `min_tri_angle` degrees, with a mean reprojection error of at most
    `max_reprojection_error` pixels (None: any)."""

    min_track_length: int | None = None
    min_tri_angle: float = MIN_TRI_ANGLE
    max_reprojection_error: float | None = None

    @classmethod
    def none(cls) -> PointFilter:
        """Every point of the model."""
        return cls(0, 0.0, None)

    def check(self) -> None:
        """One-line UsageErrors for values that are not numbers in range."""
        from depthkit.errors import UsageError

        n = self.min_track_length
        if n is not None and (isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0):
            raise UsageError(f"--min-track-length: expected an integer >= 0 (images), got {n!r}")
        a = self.min_tri_angle
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not 0 <= a < 180:
            raise UsageError(f"--min-tri-angle: expected degrees in [0, 180), got {a!r}")
        e = self.max_reprojection_error
        if e is not None and (isinstance(e, bool) or not isinstance(e, (int, float)) or not 0 < e < float("inf")):
            raise UsageError(f"--max-reprojection-error: expected a positive number of pixels, got {e!r}")

    def track_length(self, registered: int) -> int:
        """The minimum track length used for a model of `registered` images."""
        if self.min_track_length is not None:
            return int(self.min_track_length)
        return min(MIN_TRACK_LENGTH, max(2, registered // 2))

    def mask(self, model: ColmapModel) -> np.ndarray:
        """N bool: the model's points that pass."""
        registered = sum(im.registered for im in model.images)
        keep = model.track_length >= self.track_length(registered)
        keep &= model.tri_angle >= np.float32(self.min_tri_angle)
        if self.max_reprojection_error is not None:
            keep &= model.error <= self.max_reprojection_error
        return keep

    def record(self, registered: int) -> dict[str, Any]:
        """The filter as JSON data (the track length in effect for `registered` images)."""
        return {"min_track_length": self.track_length(registered), "min_tri_angle": float(self.min_tri_angle),
                "max_reprojection_error": self.max_reprojection_error}


def is_colmap(path: Path) -> bool:
    """True for a COLMAP layout (ROOT with sparse/0 or sparse/) or a model folder itself."""
    return path.is_dir() and model_folder(path) is not None


@dataclass(frozen=True)
class CameraSetup:
    """How a COLMAP camera becomes a pinhole frame: depthkit `intrinsics`, and the distorted camera (None: pinhole)."""

    intrinsics: Intrinsics
    distorted: CameraInfo | None = None
    undistorted: tuple[float, ...] = ()  # COLMAP PINHOLE params of the undistorted camera


@dataclass(frozen=True)
class ColmapRecord:
    name: str
    scene: str | None
    rgb: Path
    depth: Path | None
    points: Path
    camera_id: int
    pose: np.ndarray
    timestamp: float | None
    observed: np.ndarray  # K×4 float64: u, v (depthkit pixels), z (model units), row in the model's points


class ColmapLoader:
    """Reads a `ColmapRecord` into a `Sample` (picklable: arrays and camera parameters, no pycolmap object)."""

    def __init__(self, cameras: dict[int, CameraSetup], hints: dict[str, np.ndarray], depth_scale: float | None,
                 similarity: Similarity, points: np.ndarray | None = None, splat_radius: int = SPLAT_RADIUS,
                 tolerance: float = TOLERANCE, point_rows: np.ndarray | None = None):
        self.cameras = cameras
        self.hints = hints  # per model point (N float32 each): the `sparse_hints` keys
        self.depth_scale = depth_scale
        self.similarity = similarity
        self.points = points  # the kept model points in the output world: all_points mode
        self.point_rows = point_rows  # their rows in the model
        self.splat_radius = splat_radius
        self.tolerance = tolerance
        self._maps: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_maps"] = {}
        return state

    # -- undistortion -------------------------------------------------------------------------
    def _remap(self, camera_id: int) -> tuple[np.ndarray, np.ndarray] | None:
        setup = self.cameras[camera_id]
        if setup.distorted is None:
            return None
        if camera_id not in self._maps:
            self._maps[camera_id] = undistortion_maps(setup)
        return self._maps[camera_id]

    def _warp(self, image: np.ndarray, camera_id: int, nearest: bool) -> np.ndarray:
        import cv2

        maps = self._remap(camera_id)
        if maps is None:
            return image
        interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        return cv2.remap(image, maps[0], maps[1], interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def _size_check(self, path: Path, shape: tuple[int, ...], rec: ColmapRecord, what: str) -> None:
        setup = self.cameras[rec.camera_id]
        w, h = (setup.distorted.width, setup.distorted.height) if setup.distorted else (setup.intrinsics.width,
                                                                                          setup.intrinsics.height)
        if (shape[1], shape[0]) != (w, h):
            raise DataError(f"{path}: {what} is {shape[1]}x{shape[0]} but its COLMAP camera {rec.camera_id} is {w}x{h}")

    def read_gt(self, rec: ColmapRecord) -> np.ndarray:
        """H×W float32 metres of the frame's ground truth in the (undistorted) camera; zeros without one."""
        from depthkit.io.images import is_numpy_file, read_depth

        k = self.cameras[rec.camera_id].intrinsics
        if rec.depth is None:
            return np.zeros((k.height, k.width), np.float32)
        if self.depth_scale is None and not is_numpy_file(rec.depth):  # by its bytes, as read_depth reads it
            raise DataError(f"{rec.depth}: no depth PNG scale for the ground truth (stored value / scale = metres): "
                            f"give --gt-scale (1000 = mm, tum = 5000) or a depth_scale in {SFM_META}")
        gt = read_depth(rec.depth, self.depth_scale, what="ground-truth depth", scale_flag="--gt-scale")
        self._size_check(rec.depth, gt.shape, rec, "ground-truth depth")
        return self._warp(gt, rec.camera_id, nearest=True).astype(np.float32)

    def samples(self, rec: ColmapRecord) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(sparse H×W float32, hints) of a frame: its own observations, or every visible model point."""
        k = self.cameras[rec.camera_id].intrinsics
        shape = (k.height, k.width)
        if self.points is not None:
            u, v, z = project_world(self.points, rec.pose, k)
            lo, hi = scene_window()
            keep = visible(u, v, z, shape, self.splat_radius, self.tolerance) & (z >= lo) & (z <= hi)
            rows = np.flatnonzero(keep) if self.point_rows is None else self.point_rows[keep]
            u, v, z = u[keep], v[keep], z[keep]
        else:
            u, v = rec.observed[:, 0], rec.observed[:, 1]
            z = rec.observed[:, 2] * self.similarity.s
            rows = rec.observed[:, 3].astype(np.int64)
        return rasterize_samples(u, v, z, shape, {key: h[rows] for key, h in self.hints.items()})

    def __call__(self, rec: ColmapRecord) -> Sample:
        from depthkit.io.images import read_rgb
        from depthkit.io.paths import entry_problem

        problem = entry_problem(rec.rgb)  # a named pipe there was "not found on disk"
        if problem == "not found":
            raise DataError(f"{rec.rgb}: listed in the COLMAP model {rec.points.parent} but not found on disk")
        if problem is not None:
            raise DataError(f"{rec.rgb}: listed in the COLMAP model {rec.points.parent} but {problem}")
        rgb = read_rgb(rec.rgb)
        self._size_check(rec.rgb, rgb.shape, rec, "the image")
        rgb = self._warp(rgb, rec.camera_id, nearest=False)
        sparse, hints = self.samples(rec)
        return Sample(name=rec.name, rgb=rgb, gt=self.read_gt(rec), intrinsics=self.cameras[rec.camera_id].intrinsics,
                      scene=rec.scene, sparse=sparse, source=str(rec.rgb), pose=rec.pose.copy(),
                      timestamp=rec.timestamp, dataset="colmap", depth_png_scale=self.depth_scale,
                      sparse_hints=hints, scale=dict(self.similarity.record))


#: The largest image side a COLMAP camera may have (pixels); COLMAP stores sizes as uint64, so a negative or
#: garbage size reads as up to 1.8e19.
MAX_CAMERA_SIDE = 1 << 16


def camera_setup(camera: CameraInfo, model: Path) -> CameraSetup:
    """A PINHOLE / SIMPLE_PINHOLE camera as it is, any other perspective model undistorted (pycolmap); a one-line
    DataError naming the model's cameras file and the camera for a size or parameters no camera has."""
    cameras = model / f"cameras.{model_format(model)}"
    where = f"{cameras}: camera {camera.id} ({camera.model} {camera.width}x{camera.height})"
    if not (1 <= camera.width <= MAX_CAMERA_SIDE and 1 <= camera.height <= MAX_CAMERA_SIDE):
        raise DataError(f"{where}: image size {camera.width}x{camera.height} pixels; expected 1 to {MAX_CAMERA_SIDE} "
                        f"pixels per side")
    if not all(np.isfinite(camera.params)):
        raise DataError(f"{where}: parameters {list(camera.params)} hold NaN or infinite values")
    _check_principal_point(camera, where)
    try:
        return _camera_setup(camera, model)
    except DataError as err:
        text = str(err)
        raise DataError(text if text.startswith(str(model)) else f"{where}: {text}") from None


def _check_principal_point(camera: CameraInfo, where: str) -> None:
    """A DataError for a principal point outside the camera's own image (checked before undistortion, whose
    pinhole camera is another size: the message named that one)."""
    from depthkit.colmap_binary import CAMERA_MODELS

    names = CAMERA_MODELS.get(camera.model, (0, ()))[1]
    if "cx" not in names or len(camera.params) != len(names):
        return
    cx, cy = camera.params[names.index("cx")], camera.params[names.index("cy")]
    if not (0.0 <= cx <= camera.width and 0.0 <= cy <= camera.height):
        raise DataError(f"{where}: principal point (cx, cy) = ({cx:g}, {cy:g}) lies outside the "
                        f"{camera.width}x{camera.height} image; expected it inside, near the image centre")


def _camera_setup(camera: CameraInfo, model: Path) -> CameraSetup:
    if camera.is_pinhole:
        return CameraSetup(pinhole_intrinsics(camera))
    from depthkit.colmap_model import require_pycolmap

    pycolmap = require_pycolmap(f"undistorting COLMAP camera {camera.id} ({camera.model})")
    try:
        cam = _pycolmap_camera(pycolmap, camera)
        out = pycolmap.undistort_camera(pycolmap.UndistortCameraOptions(), cam)
        if str(out.model_name) != "PINHOLE":
            raise ValueError(f"undistorted to {out.model_name}")
    except Exception as err:  # noqa: BLE001 - pycolmap's checks raise ValueError/RuntimeError with a C++ line
        text = str(err).strip().splitlines()[-1] if str(err).strip() else type(err).__name__
        raise DataError(f"{model}: camera {camera.id} ({camera.model}) cannot be undistorted to a pinhole camera "
                        f"({text[:160]}); depthkit needs a perspective camera") from None
    params = tuple(float(p) for p in out.params)
    info = CameraInfo(camera.id, "PINHOLE", int(out.width), int(out.height), params)
    setup = CameraSetup(pinhole_intrinsics(info), camera, params)
    check_distortion(setup)
    return setup


def _pycolmap_camera(pycolmap: Any, camera: CameraInfo) -> Any:
    cam = pycolmap.Camera.create_from_model_name(camera.id, camera.model, 1.0, camera.width, camera.height)
    cam.params = list(camera.params)
    return cam


def _distorted_pixels(setup: CameraSetup, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """N×2 float64 distorted-image pixels (depthkit's convention) of the undistorted camera's pixels (u, v) (N each,
    depthkit's convention); -1e6 where the camera model has no image point."""
    from depthkit.colmap_model import require_pycolmap

    pycolmap = require_pycolmap("undistorting a COLMAP camera")
    assert setup.distorted is not None
    cam = _pycolmap_camera(pycolmap, setup.distorted)
    fx, fy, cx, cy = setup.undistorted[:4]
    rays = np.stack([(u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, np.ones(u.size)], axis=1)
    xy = np.asarray(cam.img_from_cam(rays), dtype=np.float64) - 0.5  # COLMAP pixel centres at +0.5
    return np.where(np.isfinite(xy), xy, -1e6)


def undistortion_maps(setup: CameraSetup) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps (x, y, float32 H'×W') from the undistorted pinhole camera's pixels into the distorted image."""
    k = setup.intrinsics
    u, v = np.meshgrid(np.arange(k.width, dtype=np.float64), np.arange(k.height, dtype=np.float64))
    xy = _distorted_pixels(setup, u.ravel(), v.ravel())
    shape = (k.height, k.width)
    return xy[:, 0].reshape(shape).astype(np.float32), xy[:, 1].reshape(shape).astype(np.float32)


#: A distortion is refused when less than `MIN_DISTORTION_SHARE` of the undistorted camera's view lands inside the
#: distorted image, or when the undistortion warp runs backwards (the distortion folds over: not invertible) on more
#: than 1 − that share of it (checked on a grid of `DISTORTION_GRID`² pixels; the bounds an intrinsics file's
#: distortion gets too, `depthkit.distortion`). Real lenses stay near 1 on both: the published TUM fr1 distortion
#: 1.0 and 1.0, a SIMPLE_RADIAL k = −0.5 at f = 0.9 × width 1.0 and 0.70; parameters of 10^6 keep 0.5 % of the
#: view, k = −2 folds 77 % of it.


def check_distortion(setup: CameraSetup) -> None:
    """A one-line DataError for distortion parameters no lens has (see `MIN_DISTORTION_SHARE`)."""
    assert setup.distorted is not None
    k, d = setup.intrinsics, setup.distorted
    u, v = np.meshgrid(np.linspace(0, k.width - 1, DISTORTION_GRID), np.linspace(0, k.height - 1, DISTORTION_GRID))
    xy = _distorted_pixels(setup, u.ravel(), v.ravel())
    why = warp_failure(xy[:, 0].reshape(u.shape), xy[:, 1].reshape(u.shape), d.width, d.height)
    if why:
        raise DataError(f"parameters {list(d.params)} cannot be undistorted: {why}; check the camera's calibration")


# -- opening ------------------------------------------------------------------------------------------
def _read_sfm_meta(root: Path) -> dict[str, Any]:
    """`depthkit-sfm.json` beside images/ ({} without one), its `images` and `depth_scale` checked (DataError)."""
    import math

    from depthkit.io.paths import present

    path = root / SFM_META
    if not present(path, "depthkit sfm's metadata as a JSON file"):
        return {}
    from depthkit.datasets.layout import read_json_object

    meta = read_json_object(path, "depthkit sfm metadata", "images, depth_scale")
    images = meta.get("images", [])
    if not isinstance(images, list) or not all(isinstance(e, dict) for e in images):
        raise DataError(f"{path}: 'images' must be a list of {{\"name\": ..., \"timestamp\": ...}} objects, "
                        f"got {type(images).__name__}")
    for i, e in enumerate(images):
        t = e.get("timestamp")
        if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t)):
            raise DataError(f"{path}: images[{i}].timestamp must be a finite number of seconds or null, got {t!r}")
    scale = meta.get("depth_scale")
    if scale is not None and (isinstance(scale, bool) or not isinstance(scale, (int, float)) or
                              not (math.isfinite(scale) and scale > 0)):
        raise DataError(f"{path}: depth_scale must be a positive number (stored value / scale = metres) or null, "
                        f"got {scale!r}")
    return meta


def _inside_folder(name: str) -> bool:
    """True for an image name that stays inside the image folder (relative, no '..' above it)."""
    import posixpath

    norm = posixpath.normpath(name.replace("\\", "/"))
    return not (posixpath.isabs(norm) or norm == ".." or norm.startswith("../") or (len(norm) > 1 and norm[1] == ":"))


def frame_name(image_name: str) -> str:
    """A frame name from a COLMAP image name: the path without its suffix, sub-folders joined by '_'."""
    p = Path(image_name)
    return p.with_suffix("").as_posix().replace("/", "_")


def _gt_files(gt: Path | None) -> dict[str, Path]:
    if gt is None or not gt.is_dir():
        return {}
    return list_files(gt, DEPTH_SUFFIXES)


def _hidden(rel: Path) -> bool:
    """Whether a path inside images/ is hidden: macOS's AppleDouble `._x.png`, `.DS_Store`, a `.thumbnails/` folder
    (as the frame-folder reader skips them, `depthkit.datasets.layout.list_files`)."""
    return any(part.startswith(".") for part in rel.parts)


def _unregistered(images_dir: Path, model: ColmapModel) -> list[str]:
    """The images of the model that are not registered, and the images in images/ it does not list (hidden files
    aside: `_hidden`)."""
    registered = {im.name for im in model.images if im.registered}
    on_disk = sorted(rel.as_posix() for rel in (p.relative_to(images_dir) for p in images_dir.rglob("*"))
                     if rel.suffix.lower() in IMAGE_SUFFIXES and not _hidden(rel)
                     and ((images_dir / rel).is_file() or (images_dir / rel).is_symlink()))
    listed_only = [im.name for im in model.images if not im.registered]
    return sorted(set(listed_only) | {n for n in on_disk if n not in registered})


def open_colmap(path: str | Path, protocol: str = "auto", limit: int | None = None, gt: str | Path | None = None,
                gt_scale: float | str | None = None, scale: ScaleSpec | None = None, all_points: bool = False,
                splat_radius: int = SPLAT_RADIUS, points: PointFilter | None = None) -> Dataset:
    """Open a COLMAP model (see the module docstring); the model is read now, no image yet."""
    from depthkit.camera import project
    from depthkit.io.images import parse_scale
    from depthkit.poses import invert

    check_protocol(protocol)
    points = PointFilter() if points is None else points
    points.check()
    root = Path(path)
    if protocol in ("ma", "kitti"):
        raise UsageError(f"{root}: protocol {protocol!r} crops NYU/KITTI frames; a COLMAP model's images are used as "
                        f"stored (use auto or none)")
    folder = model_folder(root)
    if folder is None:
        raise DataError(f"{root}: not a COLMAP model (expected sparse/0/ or cameras, images, points3D .bin/.txt)")
    pts = points_file(folder)
    images_dir = image_folder(root, folder)
    if images_dir is None:
        raise DataError(f"{root}: no images/ folder beside the COLMAP model {folder} (COLMAP's layout: "
                        f"ROOT/images and ROOT/sparse/0)")
    base = images_dir.parent
    meta = _read_sfm_meta(base)
    model = read_model(folder)
    if len(model.xyz) == 0:
        raise DataError(f"{pts}: the COLMAP model holds no 3-D points, so no image has depth samples (expected "
                        f"a model after mapping, with points3D)")
    if not all_points and not any(im.point_ids.size for im in model.images if im.registered):
        raise DataError(f"{folder}: no registered image of the COLMAP model observes a 3-D point (their POINTS2D in "
                        f"images.{model_format(folder)} are empty or -1), so no frame has depth samples; expected a "
                        f"model after triangulation (or --all-points, to project every point into every frame)")
    cameras = {cid: camera_setup(cam, folder) for cid, cam in model.cameras.items()
               if any(im.camera_id == cid and im.registered for im in model.images)}
    gt_dir = Path(gt) if gt is not None else base / "depth"
    if gt is not None and not gt_dir.is_dir():
        raise DataError(f"{gt_dir}: ground-truth folder not found (--gt expects a folder of depth images named as "
                        f"the images)")
    depth_files = _gt_files(gt_dir)
    if gt is None and gt_scale is not None and not depth_files:  # was "--sampler random: ... no ground truth"
        raise UsageError(f"--gt-scale: sets the depth scale of the ground truth (--gt DIR, or the model's own "
                         f"{gt_dir}), and no --gt was given and {gt_dir} holds no depth image; add --gt DIR or drop "
                         f"--gt-scale")
    if gt_scale is not None and depth_files and all(is_float_npy(p) for p in depth_files.values()):
        raise UsageError(f"--gt-scale: only applies to depth PNGs or integer .npy; every ground-truth file in {gt_dir} "
                         f"is a float .npy, whose values are metres (drop --gt-scale), got --gt-scale {gt_scale}")
    depth_scale = parse_scale(gt_scale, option="--gt-scale") if gt_scale is not None else (
        float(meta["depth_scale"]) if meta.get("depth_scale") is not None else None)
    stamps = {e.get("name"): e.get("timestamp") for e in meta.get("images", []) if isinstance(e, dict)}
    kept = points.mask(model)
    escaping = [im for im in model.images if im.registered and not _inside_folder(im.name)]
    if escaping:
        im = escaping[0]
        raise DataError(f"{folder}: image {im.id} is named {im.name!r}, a path outside the image folder {images_dir} "
                        f"(COLMAP image names are relative to it); fix the names or the images/ folder")
    records = []
    for im in sorted((im for im in model.images if im.registered), key=lambda im: im.name):
        w2c = im.cam_from_world
        assert w2c is not None  # registered
        k = cameras[im.camera_id].intrinsics
        rows = model.rows(im.point_ids)
        rows = rows[kept[rows]]
        u, v, z = project(model.xyz[rows] @ w2c[:3, :3].T + w2c[:3, 3], k)
        observed = np.stack([u, v, z, rows.astype(np.float64)], axis=1)
        stamp = stamps.get(im.name)
        records.append(ColmapRecord(frame_name(im.name), None, images_dir / im.name,
                                    depth_files.get(Path(im.name).stem), pts, im.camera_id, invert(w2c),
                                    float(stamp) if stamp is not None else None, observed))
    if not records:
        raise DataError(f"{folder}: the COLMAP model has no registered image")
    first: dict[str, ColmapRecord] = {}
    for r in records:
        if r.name in first:
            a, b = first[r.name].rgb.relative_to(images_dir).as_posix(), r.rgb.relative_to(images_dir).as_posix()
            raise DataError(f"{folder}: two images give the frame name {r.name!r} ({a!r} and {b!r}); image names must "
                            f"differ by more than the suffix")
        first[r.name] = r
    skipped = _unregistered(images_dir, model)
    if skipped:
        shown = ", ".join(skipped[:5]) + (", ..." if len(skipped) > 5 else "")
        log.warning("%s: %d image(s) not registered in the COLMAP model are skipped: %s", folder, len(skipped), shown)
    hints = {"track_length": model.track_length.astype(np.float32),
             "reprojection_error": model.error.astype(np.float32),
             "triangulation_angle": model.tri_angle.astype(np.float32)}
    loader = ColmapLoader(cameras, hints, depth_scale, Similarity())
    sim = resolve_scale(scale or ScaleSpec(), records, loader, str(root))
    depths = np.concatenate([r.observed[:, 2] for r in records])
    depths = depths[depths > 0]
    check_scene_depth(float(np.median(depths)) if depths.size else 0.0, sim, str(folder))
    records = drop_unscenic(records, sim, str(folder))
    records = [_scaled(r, sim) for r in records]
    loader.similarity = sim
    if all_points:
        loader.point_rows = np.flatnonzero(kept)
        loader.points = sim.points(model.xyz[loader.point_rows])
        loader.splat_radius = int(splat_radius)
    n_reg = len(records)
    if len(model.xyz) and not kept.any():
        log.warning("%s: no point of the model passes the point filter %s; the frames have no samples", folder,
                    points.record(n_reg))
    ds_meta = {"model": str(folder), "registered": len(records), "unregistered": skipped,
               "sparse_source": f"all points, z-buffer splat {int(splat_radius)} px" if all_points else "observations",
               "scale": sim.record, "points": {**points.record(n_reg), "kept": int(kept.sum()), "of": int(len(kept))},
               "inputs": [str(p) for p in (gt, scale.trajectory if scale is not None else None) if p is not None]}
    return Dataset(base, "colmap", apply_limit(records, limit), loader, protocol, ds_meta)


def scene_window() -> tuple[float, float]:
    """The depths (metres) a sample may have: `depthkit.scale.MIN_SCENE_DEPTH` to `DEFAULT_MAX_DEPTH`."""
    from depthkit.io.images import DEFAULT_MAX_DEPTH
    from depthkit.scale import MIN_SCENE_DEPTH

    return MIN_SCENE_DEPTH, DEFAULT_MAX_DEPTH


def drop_unscenic(records: list[ColmapRecord], sim: Similarity, source: str) -> list[ColmapRecord]:
    """The records without observations whose depth at the scale `sim` lies outside `scene_window` (a point the
    model could not place: at the horizon, or on the camera), with one warning line saying how many went."""
    from dataclasses import replace

    lo, hi = scene_window()
    out, far, near = [], 0, 0
    for rec in records:
        z = rec.observed[:, 2] * sim.s
        front = z > 0  # behind the camera: never a sample (rasterize_samples drops it)
        far += int(np.count_nonzero(front & (z > hi)))
        near += int(np.count_nonzero(front & (z < lo)))
        keep = ~front | ((z >= lo) & (z <= hi))
        out.append(rec if keep.all() else replace(rec, observed=rec.observed[keep]))
    if far or near:
        what = " and ".join(part for part in (f"{far} sample(s) deeper than {hi:g} m" if far else "",
                                              f"{near} nearer than {lo * 1000:g} mm" if near else "") if part)
        log.warning("%s: %s (at the scale %s) are dropped: no scene lies there, the model could not place those "
                    "points (the point filter keeps most of them out)", source, what, f"{sim.s:.4g}")
    return out


def _scaled(rec: ColmapRecord, sim: Similarity) -> ColmapRecord:
    from dataclasses import replace

    return replace(rec, pose=sim.pose(rec.pose))


def resolve_scale(spec: ScaleSpec, records: list[ColmapRecord], loader: ColmapLoader, source: str) -> Similarity:
    """The `Similarity` a `ScaleSpec` asks for, measured on the model-unit records."""
    if spec.mode == "model":
        return Similarity()
    if spec.mode == "given":
        assert spec.factor is not None  # mode "given" (ScaleSpec.parse)
        return Similarity(float(spec.factor), record={"mode": "given", "factor": float(spec.factor)})
    if spec.mode == "gt":
        model_d, gt_d = [], []
        for rec in records:
            if rec.depth is None or not rec.depth.is_file():
                continue
            sparse, _ = loader.samples(rec)
            model_d.append(sparse)
            gt_d.append(loader.read_gt(rec))
        return scale_from_gt(model_d, gt_d, source)
    assert spec.trajectory is not None  # mode "poses" (ScaleSpec.parse)
    idx = match_poses([r.name for r in records], [r.timestamp for r in records], spec.trajectory,
                      one_each="registered image of the model, in name order")
    traj, _ = read_poses(spec.trajectory)
    ok = np.flatnonzero(idx >= 0)
    centres = np.array([records[i].pose[:3, 3] for i in ok])
    metric = traj.poses[idx[ok], :3, 3]
    depths = np.concatenate([r.observed[:, 2] for r in records]) if records else np.zeros(0)
    depth = float(np.median(depths)) if depths.size else 0.0
    rotations = (np.array([records[i].pose[:3, :3] for i in ok]), traj.poses[idx[ok], :3, :3])
    return fit_trajectory(centres, metric, depth, str(spec.trajectory), rotations)


def write_sfm_meta(root: Path, data: dict[str, Any]) -> Path:
    """Write `depthkit-sfm.json` (atomically)."""
    from depthkit.io.atomic import write_json

    return write_json(root / SFM_META, data, indent=1)
