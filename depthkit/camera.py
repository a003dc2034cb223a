"""Pinhole intrinsics and the projection maths every stage shares.

Convention: pixel (u, v) — column u, row v, 0-based — has its centre at image
coordinate (u, v). A point (X, Y, Z) in camera coordinates (metres, +Z forward)
projects to u = fx·X/Z + cx, v = fy·Y/Z + cy. This is OpenCV's convention and the
one `open3d.geometry.PointCloud.create_from_depth_image` uses. Open3D's
`RaycastingScene.create_rays_pinhole` shoots rays through (u+0.5, v+0.5)
instead, so `raycast_intrinsic_matrix` shifts the principal point by +0.5.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.camera_keys import missing_hint, warn_unknown_keys
from depthkit.errors import DataError, UsageError

#: Focal lengths must lie within 1/FOCAL_RATIO .. FOCAL_RATIO times the image's longer side (pixels).
FOCAL_RATIO = 1000
#: Largest image width or height (pixels) intrinsics may state: OpenCV decodes at most 2^30 pixels.
MAX_SIDE = 1 << 30
#: What an intrinsics file that is no JSON at all is told: the forms `Intrinsics.from_json` reads.
NOT_JSON_HINT = ("an intrinsics file is JSON: {fx, fy, cx, cy, width, height}, Open3D's PinholeCameraIntrinsic JSON, "
                 "or a K / camera_matrix with width and height; a COLMAP cameras.txt, KITTI calib or YAML file is not "
                 "read: write its fx, fy, cx, cy, width, height as JSON")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera: focal lengths and principal point in pixels, image size in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**300:
                raise DataError(f"intrinsics.{name}: expected a finite number of pixels, got an integer of about "
                                f"{int(abs(value).bit_length() * 0.30103)} digits")
            if (isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating))
                    or not math.isfinite(value)):
                raise DataError(f"intrinsics.{name}: expected a finite number, got {value!r}")
            if isinstance(value, np.generic):  # a numpy scalar (e.g. read from a K matrix) as a Python float
                object.__setattr__(self, name, float(value))
        for name in ("width", "height"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value <= 0:
                raise DataError(f"intrinsics.{name}: expected a positive integer, got {value!r}")
            if isinstance(value, np.integer):
                object.__setattr__(self, name, int(value))
            if value > MAX_SIDE:
                digits = int(int(value).bit_length() * 0.30103)
                shown = value if value < 10**15 else f"a number of about {digits} digits"
                raise DataError(f"intrinsics.{name}: expected at most {MAX_SIDE} pixels, got {shown}")
        if self.fx <= 0 or self.fy <= 0:
            raise DataError(f"intrinsics: focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        side = max(self.width, self.height)
        low, high = side / FOCAL_RATIO, side * FOCAL_RATIO
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if not low <= value <= high:
                raise DataError(f"intrinsics: focal length {name}={value:g} px is outside the sane range "
                                f"{low:.3g}..{high:.3g} px for a {self.width}x{self.height} image (1/{FOCAL_RATIO} to "
                                f"{FOCAL_RATIO} times its longer side: a field of view between 0.06 and 179.8 degrees)")
        # pixel centres at whole coordinates: the image spans -0.5 .. W - 0.5 (a crop at the principal point's
        # column has cx = -0.5, which [0, W] refused); up to W is kept for files written with pixel corners at 0
        if not (-0.5 <= self.cx <= self.width and -0.5 <= self.cy <= self.height):
            raise DataError(
                f"intrinsics: principal point ({self.cx}, {self.cy}) lies outside the "
                f"{self.width}x{self.height} image (expected cx in -0.5..{self.width}, cy in -0.5..{self.height})"
            )

    # -- matrices -------------------------------------------------------------
    @property
    def matrix(self) -> np.ndarray:
        """3×3 float64 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def raycast_intrinsic_matrix(self) -> np.ndarray:
        """K for `RaycastingScene.create_rays_pinhole`, whose rays pass through pixel corners +0.5."""
        k = self.matrix
        k[0, 2] += 0.5
        k[1, 2] += 0.5
        return k

    def scaled(self, factor: float) -> Intrinsics:
        """Intrinsics of the image resized by `factor` (pixel-centre convention kept)."""
        if isinstance(factor, (bool, np.bool_)) or not isinstance(factor, (int, float, np.integer, np.floating)) \
                or not math.isfinite(factor) or factor <= 0:
            raise UsageError(f"factor: expected a positive finite number, got {factor!r}")
        factor = float(factor)
        return Intrinsics(
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
            width=int(round(self.width * factor)),
            height=int(round(self.height * factor)),
        )

    def cropped(self, x0: int, y0: int, width: int, height: int) -> Intrinsics:
        """Intrinsics of the crop whose top-left pixel is (x0, y0)."""
        for name, value in (("x0", x0), ("y0", y0), ("width", width), ("height", height)):
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
                raise UsageError(f"{name}: expected a whole number of pixels, got {value!r}")
        return Intrinsics(self.fx, self.fy, self.cx - int(x0), self.cy - int(y0), int(width), int(height))

    # -- Open3D ---------------------------------------------------------------
    def to_open3d(self):
        """`open3d.camera.PinholeCameraIntrinsic` with the same values."""
        import open3d as o3d

        return o3d.camera.PinholeCameraIntrinsic(self.width, self.height, self.fx, self.fy, self.cx, self.cy)

    @classmethod
    def from_open3d(cls, intrinsic) -> Intrinsics:
        if not all(hasattr(intrinsic, a) for a in ("intrinsic_matrix", "width", "height")):
            raise UsageError(f"intrinsic: expected an open3d.camera.PinholeCameraIntrinsic, got "
                             f"{type(intrinsic).__name__}")
        k = np.asarray(intrinsic.intrinsic_matrix, dtype=float)
        return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), int(intrinsic.width),
                   int(intrinsic.height))

    # -- JSON -----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width, "height": self.height}

    def to_open3d_json(self) -> dict[str, Any]:
        """Open3D's intrinsic JSON: column-major `intrinsic_matrix`, `width`, `height`."""
        return {"width": self.width, "height": self.height, "intrinsic_matrix": self.matrix.T.reshape(-1).tolist()}

    @classmethod
    def from_dict(cls, data: Any, source: str = "intrinsics", distortion: list | None = None,
                  warn_unknown: bool = True) -> Intrinsics:
        """Read a plain {fx, fy, cx, cy, width, height} mapping or Open3D's intrinsic JSON.

        Lens distortion coefficients beside them (`depthkit.distortion.read_coefficients`; all zero is
        a pinhole camera) are a one-line DataError, unless `distortion` is a list: then (field,
        coefficients) is appended to it, for a caller that undistorts the frame. Keys it does not know
        (`KNOWN_KEYS`) are ignored with one warning line naming them (`warn_unknown=False`: the caller
        checked them already, as a dataset reader does once for its whole intrinsics.json).
        """
        from depthkit.distortion import check_agree, read_coefficients, refuse

        k = cls._pinhole_from_dict(data, source)
        if warn_unknown:
            warn_unknown_keys(data, source)
        _check_millimetres(k, data, source)
        found = read_coefficients(data, source)
        if isinstance(data.get("intrinsic"), dict):  # Open3D's PinholeCameraParameters may hold them inside
            inner = read_coefficients(data["intrinsic"], source)
            if found is not None and inner is not None:
                check_agree([(f"field '{found[0]}'", found), (f"field 'intrinsic.{inner[0]}'", inner)], source)
            found = found or inner
        if found is not None:
            if distortion is None:
                raise refuse(source, *found, reader="this input")
            distortion.append(found)
        return k

    @classmethod
    def _pinhole_from_dict(cls, data: Any, source: str) -> Intrinsics:
        if not isinstance(data, dict):
            raise DataError(f"{source}: expected a JSON object with fx, fy, cx, cy, width, height")
        if "intrinsic_matrix" not in data and "fx" not in data and isinstance(data.get("intrinsic"), dict):
            data = data["intrinsic"]  # Open3D's PinholeCameraParameters: {"intrinsic": {...}, "extrinsic": [...]}
        try:
            matrices = [key for key in ("intrinsic_matrix", "K", "camera_matrix") if key in data]
            if not matrices:
                missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in data]
                if missing:
                    raise DataError(f"{source}: missing field(s) {', '.join(missing)} (expected fx, fy, cx, cy, width, "
                                    f"height){missing_hint(data, missing)}")
            skew = data.get("skew", 0)
            if skew != 0:
                raise DataError(f"{source}: field 'skew' must be 0 (depthkit's pinhole camera has no skew), "
                                f"got {skew!r}")
            if not matrices:
                return cls(
                    _as_float(data["fx"], source, "fx"), _as_float(data["fy"], source, "fy"),
                    _as_float(data["cx"], source, "cx"), _as_float(data["cy"], source, "cy"),
                    _as_int(data["width"], source, "width"), _as_int(data["height"], source, "height"),
                )
            missing = [k for k in ("width", "height") if k not in data]
            if missing:
                holder = ("Open3D's intrinsics JSON holds width, height and intrinsic_matrix"
                          if matrices[0] == "intrinsic_matrix" else f"a {matrices[0]} camera matrix needs width and "
                          f"height beside it")
                hint = missing_hint(data, missing)
                raise DataError(f"{source}: missing field(s) {', '.join(missing)} ({holder}){hint}")
            given = [(key, _matrix_values(data[key], source, key)) for key in matrices]
            given += [(f"field '{name}'", {name: _as_float(data[name], source, name)})
                      for name in ("fx", "fy", "cx", "cy") if name in data]
            _check_agree(given, source)
            k = given[0][1]
            return cls(k["fx"], k["fy"], k["cx"], k["cy"],
                       _as_int(data.get("width"), source, "width"), _as_int(data.get("height"), source, "height"))
        except DataError as err:
            msg = str(err)
            if not msg.startswith(source):
                msg = f"{source}: {msg}"
            raise DataError(msg) from None

    @classmethod
    def from_json(cls, path: str | Path, distortion: list | None = None) -> Intrinsics:
        """`from_dict` of a JSON file (`distortion`: see there)."""
        from depthkit.io.text import read_text

        if isinstance(path, bytes):
            path = os.fsdecode(path)
        if not isinstance(path, (str, os.PathLike)):
            raise UsageError(f"path: expected an intrinsics JSON file path (str or Path), got {type(path).__name__}")
        path = Path(path)
        text = read_text(path, "intrinsics")
        from depthkit.io.configfile import unique_keys

        try:
            data = json.loads(text, object_pairs_hook=unique_keys(str(path), DataError))
        except json.JSONDecodeError as err:
            hint = "" if text.lstrip()[:1] in ("{", "[") else f" ({NOT_JSON_HINT})"
            raise DataError(f"{path}: not valid JSON ({err.msg} at line {err.lineno}){hint}") from None
        except ValueError:  # an integer of more than sys.get_int_max_str_digits() (4300) digits
            raise DataError(f"{path}: holds a number too long to read (over 4300 digits)") from None
        except RecursionError:
            raise DataError(f"{path}: JSON nested too deeply") from None
        return cls.from_dict(data, source=str(path), distortion=distortion)


#: Fields that give the focal length and the sensor size in millimetres (a camera database's, EXIF's).
MM_FOCAL = ("focal_length_mm", "focal_mm", "f_mm")
MM_SENSOR = (("fx", "width", ("sensor_width_mm", "sensor_width")),
             ("fy", "height", ("sensor_height_mm", "sensor_height")))


def _check_millimetres(k: Intrinsics, data: dict, source: str) -> None:
    """DataError when a focal length and sensor size in mm beside fx / fy say another number of pixels (fx given in mm).

    fx = focal_mm · width / sensor_width_mm. Within a factor of 2 they agree: a calibrated fx differs from the
    nominal focal length by a few %, a sensor size is rounded and a cropped image keeps its fx; millimetres read as
    pixels are off by the pixels per millimetre (~100×)."""
    name = next((key for key in MM_FOCAL if _finite(data.get(key))), None)
    if name is None:
        return
    focal = data[name]
    for axis, side, keys in MM_SENSOR:
        sensor = next((key for key in keys if _finite(data.get(key)) and data[key] > 0), None)
        if sensor is None:
            continue
        want = focal * getattr(k, side) / data[sensor]
        if not 0.5 <= getattr(k, axis) / want <= 2.0:
            raise DataError(f"{source}: {axis}={getattr(k, axis):g} px disagrees with {name}={focal:g} and "
                            f"{sensor}={data[sensor]:g} ({want:.6g} px on a {getattr(k, side)} px {side}); fx, fy, cx, "
                            f"cy are read in pixels, not millimetres")


def _finite(x: Any) -> bool:
    """Whether `x` is a finite JSON number (an integer too large for a float is not)."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    try:
        return math.isfinite(x)
    except OverflowError:
        return False


#: Two statements of one intrinsic (a camera matrix and fx/fy/cx/cy beside it) agree when within this many pixels
#: (or this share of the value): JSON rounding, not a different camera.
AGREE_PX, AGREE_REL = 1e-3, 1e-6


def _matrix_values(m: Any, source: str, key: str) -> dict[str, float]:
    """fx, fy, cx, cy of a camera matrix under `key`: Open3D's flat column-major `intrinsic_matrix`, else row-major."""
    nested = isinstance(m, list) and len(m) == 3 and all(isinstance(r, list) for r in m)
    k = _open3d_matrix(m, source) if key == "intrinsic_matrix" and not nested else _row_matrix(m, source, key)
    return {"fx": float(k[0, 0]), "fy": float(k[1, 1]), "cx": float(k[0, 2]), "cy": float(k[1, 2])}


def _check_agree(given: list[tuple[str, dict[str, float]]], source: str) -> None:
    """DataError naming both values when two statements of fx, fy, cx or cy (`given`: (where, values)) differ."""
    first, values = given[0]
    for where, other in given[1:]:
        for name, value in other.items():
            if not math.isclose(value, values[name], rel_tol=AGREE_REL, abs_tol=AGREE_PX):
                raise DataError(f"{source}: {first} gives {name}={values[name]:.10g} but {where} gives "
                                f"{name}={value:.10g}; keep one of them, or make them agree")


def _check_camera_matrix(k: np.ndarray, source: str, key: str, skew_entries: str) -> None:
    """DataError unless row-major 3×3 `k` is a pinhole camera matrix: last row (0, 0, 1), no skew."""
    if k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1:
        raise DataError(f"{source}: {key} must have the last row (0, 0, 1) of a camera matrix, "
                        f"got ({k[2, 0]:g}, {k[2, 1]:g}, {k[2, 2]:g})")
    if k[1, 0] != 0 or k[0, 1] != 0:
        raise DataError(f"{source}: {key} entries {skew_entries} (skew) must be 0, got {k[0, 1]:g} and {k[1, 0]:g}")


def _row_matrix(m: Any, source: str, key: str) -> np.ndarray:
    """K from a row-major camera matrix: 3 rows of 3 numbers, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (or 9 numbers)."""
    rows = m if isinstance(m, list) and len(m) == 3 and all(isinstance(r, list) for r in m) else None
    flat = [x for r in rows for x in r] if rows is not None and all(len(r) == 3 for r in rows) else m
    if not isinstance(flat, list) or len(flat) != 9:
        raise DataError(f"{source}: {key} must be a 3x3 camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
    for i, x in enumerate(flat):
        if not _finite(x):
            raise DataError(f"{source}: {key}[{i // 3}][{i % 3}] must be a finite number, got "
                            f"{x!r}{_number_text_hint(x)}")
    k = np.asarray(flat, dtype=float).reshape(3, 3)
    _check_camera_matrix(k, source, key, "[0][1] and [1][0]")
    return k


def _open3d_matrix(m: Any, source: str) -> np.ndarray:
    """K from Open3D's column-major `intrinsic_matrix` [fx, 0, 0, 0, fy, 0, cx, cy, 1], checked entry by entry."""
    if not isinstance(m, list) or len(m) != 9:
        raise DataError(f"{source}: intrinsic_matrix must be a list of 9 numbers (column-major), got "
                        f"{type(m).__name__ if not isinstance(m, list) else f'{len(m)} entries'}")
    for i, x in enumerate(m):
        if not _finite(x):
            raise DataError(f"{source}: intrinsic_matrix[{i}] must be a finite number, got {x!r}{_number_text_hint(x)}")
    k = np.asarray(m, dtype=float).reshape(3, 3).T
    if k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1:
        if k[0, 2] == 0 and k[1, 2] == 0 and k[2, 2] == 1:
            raise DataError(f"{source}: intrinsic_matrix looks row-major (cx, cy in entries 2 and 5); Open3D's "
                            f"is column-major: [fx, 0, 0, 0, fy, 0, cx, cy, 1]")
        raise DataError(f"{source}: intrinsic_matrix must end with the row (0, 0, 1) of a camera matrix "
                        f"(column-major entries 2, 5, 8), got ({k[2, 0]:g}, {k[2, 1]:g}, {k[2, 2]:g})")
    if k[1, 0] != 0 or k[0, 1] != 0:
        raise DataError(f"{source}: intrinsic_matrix entries 1 and 3 (skew) must be 0, got {k[1, 0]:g} and {k[0, 1]:g}")
    return k


def _number_text_hint(value: Any) -> str:
    """" (a number in quotes: write it without them)" for text such as "525.0", else ""."""
    if not isinstance(value, str):
        return ""
    try:
        float(value)
    except ValueError:
        return ""
    return " (a number in quotes: write it without them)"


def _scalar(value: Any) -> Any:
    """A numpy scalar, a 0-d numpy array or a 0-d torch tensor (a dict built in Python from computed values) as
    the Python number it holds; anything else as it is."""
    if isinstance(value, (np.integer, np.floating)) or (
            hasattr(value, "item") and getattr(value, "shape", None) is not None and tuple(value.shape) == ()):
        return value.item()
    return value


def _as_float(value: Any, source: str, field: str) -> float:
    value = _scalar(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DataError(f"{source}: field '{field}' must be a number, got {value!r}{_number_text_hint(value)}")
    try:
        return float(value)
    except OverflowError:
        digits = int(int(value).bit_length() * 0.30103)
        raise DataError(f"{source}: field '{field}' is a number too large for pixels (about 10^{digits})") from None


def _as_int(value: Any, source: str, field: str) -> int:
    value = _scalar(value)
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise DataError(f"{source}: field '{field}' must be an integer, got {value!r}{_number_text_hint(value)}")
    return value


# -- projection ---------------------------------------------------------------
def pixel_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Integer pixel coordinates (u, v), each H×W int64."""
    v, u = np.mgrid[0:height, 0:width]
    return u, v


def backproject(depth: np.ndarray, intrinsics: Intrinsics, u: np.ndarray | None = None,
                v: np.ndarray | None = None) -> np.ndarray:
    """Camera-frame points (metres) of pixels with z-depth `depth`.

    With `u`, `v` given (same shape as `depth`), those pixel coordinates are used;
    otherwise `depth` must be H×W and the full pixel grid is used. Returns
    `depth.shape + (3,)` float64.

    >>> k = Intrinsics(100.0, 100.0, 1.0, 1.0, 3, 3)
    >>> backproject(np.full((3, 3), 2.0), k)[2, 2].tolist()
    [0.02, 0.02, 2.0]
    """
    z = np.asarray(depth, dtype=np.float64)
    if u is None or v is None:
        if z.shape != (intrinsics.height, intrinsics.width):
            raise DataError(f"depth: shape {z.shape} does not match intrinsics {intrinsics.height}x{intrinsics.width}")
        u, v = pixel_grid(*z.shape)
    x = (np.asarray(u, dtype=np.float64) - intrinsics.cx) / intrinsics.fx * z
    y = (np.asarray(v, dtype=np.float64) - intrinsics.cy) / intrinsics.fy * z
    return np.stack([x, y, z], axis=-1)


def backproject_pixels(depth: np.ndarray, intrinsics: Intrinsics, flat: np.ndarray) -> np.ndarray:
    """`backproject` of the pixels at (N,) flat indices `flat` (v·W + u) with z-depths `depth` (N,): N×3 float64.

    The same bits as `backproject(depth, intrinsics, flat % W, flat // W)`, from per-column and
    per-row factors (u − cx) / fx and (v − cy) / fy looked up instead of recomputed per pixel.

    >>> k = Intrinsics(100.0, 100.0, 1.0, 1.0, 3, 3)
    >>> backproject_pixels(np.array([2.0]), k, np.array([8])).tolist()
    [[0.02, 0.02, 2.0]]
    """
    z = np.asarray(depth, dtype=np.float64)
    flat = np.asarray(flat, dtype=np.int64)
    cols = (np.arange(intrinsics.width, dtype=np.float64) - intrinsics.cx) / intrinsics.fx
    rows = (np.arange(intrinsics.height, dtype=np.float64) - intrinsics.cy) / intrinsics.fy
    out = np.empty(z.shape + (3,))
    v, u = np.divmod(flat, intrinsics.width)
    np.multiply(cols[u], z, out=out[..., 0])
    np.multiply(rows[v], z, out=out[..., 1])
    out[..., 2] = z
    return out


def project(points: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project N×3 camera-frame points to continuous pixel coordinates (u, v) and depth z.

    >>> k = Intrinsics(100.0, 100.0, 1.0, 1.0, 3, 3)
    >>> [float(a[0]) for a in project(np.array([[0.02, 0.02, 2.0]]), k)]
    [2.0, 2.0, 2.0]
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.fx * p[:, 0] / z + intrinsics.cx
        v = intrinsics.fy * p[:, 1] / z + intrinsics.cy
    return u, v, z
