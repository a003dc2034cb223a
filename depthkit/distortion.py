"""Lens distortion given beside pinhole intrinsics: read, checked, and undone with OpenCV.

An intrinsics file may give OpenCV's distortion coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, τx, τy]]]],
the radial-tangential "plumb_bob" / "rational_polynomial" model) as a list under one of `LIST_KEYS` or as
separate `k1` … `k6`, `p1`, `p2` fields; given in more than one of these spellings, they must agree (else a
one-line DataError names both). All-zero coefficients are a pinhole camera. Otherwise the frame is
undistorted onto the pinhole camera of the SAME fx, fy, cx, cy and size (OpenCV's `undistort` with
newCameraMatrix = K): the RGB image is resampled bilinearly (`cv2.initUndistortRectifyMap` + `cv2.remap`),
ground truth and labels by nearest neighbour (0 where the undistorted view leaves the image), and every
sparse sample moves to its undistorted pixel (`cv2.undistortPoints`, its z-depth unchanged: the 3-D point
is the same; a point list's samples from their sub-pixel position, rounded only then); samples that land
outside the image are dropped. Every output (depth, meshes, the written
intrinsics.json) is in that pinhole camera. The COLMAP dataset undistorts its cameras the same way
through pycolmap (`depthkit.datasets.colmap`), with the same sanity check `MIN_DISTORTION_SHARE`.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from depthkit.errors import DataError

if TYPE_CHECKING:
    from depthkit.camera import Intrinsics

#: Fields that hold the coefficients as one list (OpenCV, ROS camera_info `D`, RealSense `coeffs`, …).
LIST_KEYS = ("dist_coeffs", "distortion_coefficients", "distortion_coeffs", "distortion", "D", "coeffs")
#: Fields that hold one coefficient each, in OpenCV's order.
NAMED_KEYS = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
#: The numbers of coefficients OpenCV's distortion model takes.
LENGTHS = (4, 5, 8, 12, 14)
#: Names of OpenCV's radial-tangential model (ROS, Kalibr, RealSense, COLMAP spellings), or of no distortion.
OPENCV_MODELS = frozenset({"plumb_bob", "rational_polynomial", "radtan", "radial-tangential", "opencv", "full_opencv",
                           "brown", "brown_conrady", "brown conrady", "modified brown conrady", "none", "pinhole",
                           "simple_pinhole"})
#: Fields that may name the camera or distortion model.
MODEL_KEYS = ("distortion_model", "camera_model", "model")
#: Words of models that are no pinhole camera even with zero coefficients.
NOT_PINHOLE = ("fisheye", "equidistant", "kannala", "fov", "omni", "spherical", "equirect", "thin_prism", "division")
#: A distortion is refused when less than this share of the undistorted view lands inside the distorted image,
#: or when the undistortion warp runs backwards (folds over) on more than 1 − this share of it (checked on a
#: grid of `DISTORTION_GRID`² pixels); the COLMAP dataset uses the same bounds.
MIN_DISTORTION_SHARE = 0.5
DISTORTION_GRID = 64


def read_coefficients(data: dict[str, Any], source: str) -> tuple[str, np.ndarray] | None:
    """(field, float64 coefficients in OpenCV's order) of a camera mapping; None without any or all zero.

    One-line DataErrors name `source` and the field for a non-number, a wrong count, or a model
    other than OpenCV's radial-tangential one.
    """
    key = next((k for k in LIST_KEYS if k in data), None)
    has_coefficients = key is not None or any(k in data for k in NAMED_KEYS)
    for model_key in MODEL_KEYS:
        model = data.get(model_key)
        if model is None or (isinstance(model, str) and model.strip().lower() in OPENCV_MODELS):
            continue
        name = model.strip().lower() if isinstance(model, str) else ""
        if model_key == "distortion_model" or has_coefficients or any(word in name for word in NOT_PINHOLE):
            raise DataError(f"{source}: field '{model_key}' is {model!r}; depthkit undoes OpenCV's radial-tangential "
                            f"distortion (plumb_bob, rational_polynomial) only: undistort the images first")
    spellings = [k for k in LIST_KEYS if k in data]
    if len(spellings) > 1 or (spellings and any(k in data for k in NAMED_KEYS)):
        _check_one_spelling(data, source, spellings)  # the first was used, the others ignored
    if key is not None:
        values = data[key]
        if isinstance(values, dict) and isinstance(values.get("data"), list):  # OpenCV FileStorage's matrix
            values = values["data"]
        if not isinstance(values, list) or len(values) not in LENGTHS:
            got = f"{len(values)} numbers" if isinstance(values, list) else repr(values)[:40]
            raise DataError(f"{source}: field '{key}' must be a list of 4, 5, 8, 12 or 14 distortion coefficients "
                            f"(OpenCV's order k1, k2, p1, p2, k3, ...), got {got}")
        names = [f"{key}[{i}]" for i in range(len(values))]
    else:
        present = [k for k in NAMED_KEYS if k in data]
        if not present:
            return None
        count = 8 if any(k in data for k in ("k4", "k5", "k6")) else 5
        names = list(NAMED_KEYS[:count])
        values = [data.get(k, 0.0) for k in names]
        key = present[0]
    for name, x in zip(names, values, strict=True):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not _finite(x):
            raise DataError(f"{source}: field '{name}' must be a finite distortion coefficient, got {x!r}")
    coeffs = np.asarray(values, dtype=np.float64)
    return None if not np.any(coeffs) else (key, coeffs)


def _check_one_spelling(data: dict[str, Any], source: str, spellings: list[str]) -> None:
    """DataError when the coefficients are given twice (two lists, or a list and `k1` … fields) and differ."""
    given = [(f"field '{k}'", read_coefficients({k: data[k]}, source)) for k in spellings]
    named = {k: data[k] for k in NAMED_KEYS if k in data}
    if named:
        where = f"field '{next(iter(named))}'" if len(named) == 1 else f"fields {', '.join(map(repr, named))}"
        given.append((where, read_coefficients(named, source)))
    check_agree(given, source)


def check_agree(given: list[tuple[str, tuple[str, np.ndarray] | None]], source: str) -> None:
    """DataError naming both when two statements (where, `read_coefficients` result) of one lens differ."""
    def padded(found: tuple[str, np.ndarray] | None) -> np.ndarray:
        return np.zeros(max(LENGTHS)) if found is None else np.pad(found[1], (0, max(LENGTHS) - found[1].size))

    def shown(found: tuple[str, np.ndarray] | None) -> str:
        return "all zero" if found is None else ", ".join(f"{c:g}" for c in found[1])

    first, values = given[0]
    for where, other in given[1:]:
        if not np.array_equal(padded(values), padded(other)):
            verb = "give" if where.startswith("fields ") else "gives"
            raise DataError(f"{source}: {first} gives distortion ({shown(values)}) but {where} {verb} "
                            f"({shown(other)}); keep one of them, or make them agree")


def _finite(x: int | float) -> bool:
    try:
        return math.isfinite(x)
    except OverflowError:  # an integer beyond a float
        return False


def refuse(source: str, field: str, coeffs: np.ndarray, reader: str) -> DataError:
    """The one line for a reader (`reader`: e.g. 'a dataset folder') that takes undistorted images only."""
    shown = ", ".join(f"{c:g}" for c in coeffs)
    return DataError(f"{source}: field '{field}' gives lens distortion ({shown}), but {reader} takes undistorted "
                     f"(pinhole) images only: undistort them first (cv2.undistort), or run the frame with "
                     f"`depthkit run`, which undistorts")


def undistortion_maps(k: Intrinsics, coeffs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps (x, y: float32 H×W): for each pixel of the undistorted camera (same K), its distorted pixel."""
    import cv2

    m = k.matrix
    return cv2.initUndistortRectifyMap(m, coeffs, None, m, (k.width, k.height), cv2.CV_32FC1)


def check_coefficients(k: Intrinsics, coeffs: np.ndarray, source: str, field: str) -> None:
    """A one-line DataError for coefficients no lens has (see `MIN_DISTORTION_SHARE`)."""
    import cv2

    u, v = np.meshgrid(np.linspace(0, k.width - 1, DISTORTION_GRID), np.linspace(0, k.height - 1, DISTORTION_GRID))
    rays = np.stack([(u.ravel() - k.cx) / k.fx, (v.ravel() - k.cy) / k.fy, np.ones(u.size)], axis=1)
    with np.errstate(all="ignore"):
        xy, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), k.matrix, coeffs)
    xy = xy.reshape(-1, 2)
    xy = np.where(np.isfinite(xy), xy, -1e6)
    why = warp_failure(xy[:, 0].reshape(u.shape), xy[:, 1].reshape(u.shape), k.width, k.height)
    if why:
        raise DataError(f"{source}: field '{field}' ({', '.join(f'{c:g}' for c in coeffs)}) cannot be undistorted: "
                        f"{why}; check the calibration")


def warp_failure(x: np.ndarray, y: np.ndarray, width: int, height: int) -> str | None:
    """Why a distortion no lens has fails, or None: x, y (G×G) are the distorted pixels of a grid of undistorted ones.

    Less than `MIN_DISTORTION_SHARE` of them inside the width × height image, or the warp running backwards
    (folding over) on more than 1 − that share of the grid.
    """
    inside = float(np.mean((x >= -0.5) & (x <= width - 0.5) & (y >= -0.5) & (y <= height - 0.5)))
    forward = min(float(np.mean(np.diff(x, axis=1) > 0)), float(np.mean(np.diff(y, axis=0) > 0)))
    if inside < MIN_DISTORTION_SHARE:
        return f"only {inside:.1%} of the undistorted view lands inside the image"
    if forward < MIN_DISTORTION_SHARE:
        return f"the distortion folds over {1 - forward:.0%} of the view (not invertible)"
    return None


def undistort_image(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray], nearest: bool) -> np.ndarray:
    """`image` (H×W or H×W×C) resampled onto the undistorted camera; 0 where it leaves the distorted image."""
    import cv2

    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    src = image.astype(np.float32) if image.dtype == np.int32 else image  # remap takes no int32
    out = cv2.remap(src, maps[0], maps[1], interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.astype(image.dtype)


def undistort_pixels(uv: np.ndarray, k: Intrinsics, coeffs: np.ndarray) -> np.ndarray:
    """N×2 float64 undistorted pixels (same K) of N×2 distorted pixels (`cv2.undistortPoints`, iterated to 1e-10)."""
    import cv2

    pts = np.asarray(uv, np.float64).reshape(-1, 1, 2)
    if pts.shape[0] == 0:
        return np.zeros((0, 2))
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    m = k.matrix
    return cv2.undistortPoints(pts, m, coeffs, R=None, P=m, criteria=criteria).reshape(-1, 2).astype(np.float64)


def undistort_sparse(sparse: np.ndarray, k: Intrinsics, coeffs: np.ndarray,
                     points: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """(H×W float32 samples at their undistorted pixels, how many landed outside the image and were dropped).

    Each sample keeps its z-depth; two that land on one pixel keep the nearer one. With `points` (N×3
    u, v, depth of a point list, whose rounded pixels `sparse` holds), each point is undistorted from its
    sub-pixel (u, v) and only then rounded to the nearest undistorted pixel; points that land on one pixel are
    averaged, as a point list's are without a lens (`depthkit.io.points.points_to_sparse`).
    """
    from depthkit.pointmap import rasterize_samples

    shape = sparse.shape
    if points is not None:
        from depthkit.io.points import points_to_sparse

        pts = np.asarray(points, np.float64).reshape(-1, 3)
        moved = undistort_pixels(pts[:, :2], k, coeffs)
        mu, mv = moved[:, 0], moved[:, 1]  # the image spans -0.5..W-0.5, borders included, as `points_to_sparse`
        inside = (mu >= -0.5) & (mu <= shape[1] - 0.5) & (mv >= -0.5) & (mv <= shape[0] - 0.5)
        if not inside.any():
            return np.zeros(shape, np.float32), int(inside.size)
        kept = np.column_stack([moved[inside], pts[inside, 2]])
        return points_to_sparse(kept, shape, warn=False), int(np.count_nonzero(~inside))
    v, u = np.nonzero(sparse > 0)
    moved = undistort_pixels(np.stack([u, v], axis=1), k, coeffs)
    z = sparse[v, u].astype(np.float64)
    ui, vi = np.rint(moved[:, 0]), np.rint(moved[:, 1])
    inside = (ui >= 0) & (ui < shape[1]) & (vi >= 0) & (vi < shape[0])
    out, _ = rasterize_samples(moved[:, 0], moved[:, 1], z, shape)
    return out, int(np.count_nonzero(~inside))
