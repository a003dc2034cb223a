"""Camera poses and trajectory files.

A pose is a **camera-to-world** 4×4 float64 matrix in metres (OpenCV camera
axes: x right, y down, z forward): a point p_c in camera coordinates sits at
`pose[:3, :3] @ p_c + pose[:3, 3]` in the world. A `Trajectory` is N poses with
optional timestamps (seconds).

File formats (read and written):

| format | suffix | content |
|---|---|---|
| TUM RGB-D | `.txt`, `.tum` | `timestamp tx ty tz qx qy qz qw` lines (camera-to-world, unit quaternion), `#` comments |
| Open3D log | `.log` | per pose `i i n` (i = 0, 1, 2, … in order), then the 4×4 camera-to-world matrix in 4 rows |
| Open3D JSON | `.json` | `PinholeCameraTrajectory`: `parameters[i].extrinsic` world-to-camera, 16 column-major |

`associate` pairs two timestamp lists as TUM's `associate.py` does (every pair
closer than `max_difference`, 20 ms by default, taken greedily from the closest,
each stamp used once). `ate` is the absolute trajectory error after a rigid
(Horn) alignment, as TUM's `evaluate_ate.py` reports it.

Every bad input is a `DataError` naming the file and line.
"""
from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.errors import DataError, UsageError
from depthkit.io.text import read_text

log = logging.getLogger("depthkit")

#: Largest |RᵀR − I| entry accepted as a rotation (matrices printed with 4–6 decimals pass).
RIGID_TOLERANCE = 1e-3
#: Largest |‖q‖ − 1| accepted for a quaternion before it counts as not a rotation.
QUATERNION_TOLERANCE = 1e-2
#: Largest camera distance from the world origin accepted (metres): 10,000 km holds any Earth-fixed frame (ECEF, UTM);
#: beyond it a pose is a wrong unit or garbage, and float precision breaks the fusion grid.
MAX_TRANSLATION = 1e7
#: TUM's associate.py default: 0.02 s.
MAX_TIME_DIFFERENCE = 0.02
#: Suffixes of each trajectory format.
FORMATS: dict[str, tuple[str, ...]] = {"tum": (".txt", ".tum", ".csv"), "log": (".log",), "json": (".json",)}


@dataclass
class Trajectory:
    """`poses` N×4×4 float64 camera-to-world (metres); `timestamps` N float64 seconds or None; `source` for messages."""

    poses: np.ndarray
    timestamps: np.ndarray | None = None
    source: str = "trajectory"

    def __post_init__(self) -> None:
        try:
            poses = np.asarray(self.poses, dtype=np.float64)
        except (TypeError, ValueError):
            raise DataError(f"{self.source}: poses must be 4x4 matrices of numbers, got {type(self.poses).__name__}") \
                from None
        if not (poses.shape == (16,) or poses.ndim == 2 and poses.shape[1] == 16 or poses.shape[-2:] == (4, 4)
                and poses.ndim in (2, 3)):
            raise DataError(f"{self.source}: poses must be N×4×4 (or one 4×4, or N×16) camera-to-world matrices, got "
                            f"shape {poses.shape}")
        self.poses = poses.reshape(-1, 4, 4)
        bad = ~np.isfinite(self.poses).all(axis=(1, 2))
        if bad.any():
            raise DataError(f"{self.source}: pose {int(np.argmax(bad))} holds NaN or infinite values")
        if self.timestamps is not None:
            try:
                self.timestamps = np.asarray(self.timestamps, dtype=np.float64).reshape(-1)
            except (TypeError, ValueError):
                raise DataError(f"{self.source}: timestamps must be numbers (seconds)") from None
            if not np.isfinite(self.timestamps).all():
                raise DataError(f"{self.source}: timestamps hold NaN or infinite values")
            if len(self.timestamps) != len(self.poses):
                raise DataError(f"{self.source}: {len(self.timestamps)} timestamps for {len(self.poses)} poses")

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def positions(self) -> np.ndarray:
        """N×3 camera centres in the world (metres)."""
        return self.poses[:, :3, 3].copy()


def _path(path: Any) -> Path:
    """A trajectory file's path from a str, a Path or bytes; any other kind is a UsageError."""
    import os

    if isinstance(path, bytes):
        path = os.fsdecode(path)
    if not isinstance(path, (str, os.PathLike)):
        raise UsageError(f"path: expected a trajectory file path (str or Path), got {type(path).__name__}")
    return Path(path)


def _writable(trajectory: Any) -> Trajectory:
    """`trajectory` when it is a `Trajectory` of rigid poses: a writer would turn any other matrix into a wrong
    rotation (a TUM quaternion of a non-rotation) without a word."""
    if not isinstance(trajectory, Trajectory):
        raise UsageError(f"trajectory: expected a depthkit.poses.Trajectory, got {type(trajectory).__name__} "
                         "(poses: Trajectory(poses, timestamps))")
    for i, pose in enumerate(trajectory.poses):
        check_rigid(pose, f"{trajectory.source}: pose {i}")
    return trajectory


# -- rigid transforms ------------------------------------------------------------
def check_rigid(matrix: Any, where: str = "pose", tolerance: float = RIGID_TOLERANCE) -> np.ndarray:
    """A 4×4 float64 rigid transform, or a DataError naming `where` ("file:line").

    The rotation block must be orthonormal with determinant +1 (within
    `tolerance`) and the last row [0, 0, 0, 1]; the values must be finite. The
    returned matrix has its rotation re-orthonormalised (nearest rotation, SVD),
    so products of many poses stay rigid.
    """
    try:
        m = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{where}: expected a 4x4 matrix of numbers, got {type(matrix).__name__}") from None
    if m.shape != (4, 4):
        raise DataError(f"{where}: expected a 4x4 matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise DataError(f"{where}: pose holds NaN or infinite values")
    if np.max(np.abs(m[3] - [0.0, 0.0, 0.0, 1.0])) > 1e-6:
        raise DataError(f"{where}: not a rigid transform: last row is {np.round(m[3], 6).tolist()}, "
                        "expected [0, 0, 0, 1]")
    r = m[:3, :3]
    dev = float(np.max(np.abs(r.T @ r - np.eye(3))))
    det = float(np.linalg.det(r))
    if dev <= tolerance and det < 0:  # orthonormal, but a mirror: "not orthonormal (max ... = 0)" said otherwise
        raise DataError(f"{where}: not a rigid transform: the rotation block is orthonormal but a reflection "
                        f"(det = {det:.4g}): one axis is mirrored (a left-handed frame), not a camera pose")
    if dev > tolerance or det < 0:
        raise DataError(f"{where}: not a rigid transform: the rotation is not orthonormal "
                        f"(max |RᵀR − I| = {dev:.3g}, det = {det:.4g})")
    check_translation(m[:3, 3], where)
    u, _, vt = np.linalg.svd(r)
    out = m.copy()
    out[:3, :3] = u @ vt
    out[3] = [0.0, 0.0, 0.0, 1.0]
    return out


def check_translation(t: Sequence[float] | np.ndarray, where: str = "pose") -> None:
    """DataError naming `where` when a translation (metres) lies farther than `MAX_TRANSLATION` from the origin."""
    t = np.asarray(t, dtype=np.float64)
    big = float(np.max(np.abs(t))) if t.size else 0.0
    dist = float(np.linalg.norm(t)) if big < 1e150 else big  # no overflow warning for 1e300
    if not dist <= MAX_TRANSLATION:
        raise DataError(f"{where}: translation {dist:.3g} m from the origin is beyond {MAX_TRANSLATION:.0e} m "
                        "(10,000 km, more than any Earth-fixed frame): a wrong unit or a corrupt pose")


def quaternion_to_matrix(q: Sequence[float] | np.ndarray, where: str = "quaternion") -> np.ndarray:
    """3×3 rotation of a quaternion (qx, qy, qz, qw); normalised; DataError if ‖q‖ is far from 1."""
    try:
        q = np.asarray(q, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{where}: expected 4 numbers (qx qy qz qw), got {type(q).__name__}") from None
    if q.shape != (4,):
        raise DataError(f"{where}: expected 4 numbers (qx qy qz qw), got shape {q.shape}")
    norm = float(np.linalg.norm(q))
    if not math.isfinite(norm) or abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise DataError(f"{where}: not a rotation: quaternion (qx qy qz qw) has norm {norm:.4g}, expected 1")
    x, y, z, w = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """(qx, qy, qz, qw) of a 3×3 rotation, with qw ≥ 0 (Shepperd's method).

    >>> np.round(matrix_to_quaternion(np.diag([1.0, -1.0, -1.0])), 6).tolist()
    [1.0, 0.0, 0.0, 0.0]
    """
    m = np.asarray(r, dtype=np.float64)
    tr = float(np.trace(m))
    q: list[float] | np.ndarray
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def read_w_first(pose: np.ndarray) -> np.ndarray:
    """The pose a TUM line stood for if its quaternion was written `qw qx qy qz` (w first) and read as TUM's
    `qx qy qz qw`: the same translation, the quaternion's components rotated back (for a hint, never applied).

    >>> read_w_first(pose_from_tum([0, 0, 0, 1, 0, 0, 0])).round(6).tolist()[0]  # "1 0 0 0": the identity
    [1.0, 0.0, 0.0, 0.0]
    """
    out = np.array(pose, dtype=np.float64)
    x, y, z, w = matrix_to_quaternion(out[:3, :3])
    out[:3, :3] = quaternion_to_matrix([y, z, w, x])
    return out


def pose_from_tum(values: Sequence[float], where: str = "pose") -> np.ndarray:
    """4×4 camera-to-world pose of TUM's `tx ty tz qx qy qz qw`."""
    m = np.eye(4)
    m[:3, :3] = quaternion_to_matrix(values[3:7], where)
    check_translation(values[:3], where)
    m[:3, 3] = values[:3]
    return m


def invert(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4×4 transform (Rᵀ, −Rᵀt)."""
    pose = _matrices(pose, "pose", (4, 4))
    r, t = pose[:3, :3], pose[:3, 3]
    out = np.eye(4)
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ t
    return out


# -- text parsing helpers ----------------------------------------------------------
def _numbers(line: str) -> list[str]:
    """Fields of a line split on spaces, tabs or commas (as TUM's tools do)."""
    return [f for f in re.split(r"[\s,]+", line.strip()) if f]


def _floats(fields: list[str], where: str, expected: str) -> list[float]:
    """The numbers `fields` spell; a DataError at `where` for one that is no decimal number as a trajectory writer
    spells it: Python's float() also reads '1_00.5' (as 100.5) and digits of other scripts, which no tool writes."""
    try:
        if not all(f.isascii() and "_" not in f for f in fields):
            raise ValueError
        values = [float(f) for f in fields]
    except ValueError:
        raise DataError(f"{where}: expected {expected}, got {' '.join(fields)[:60]!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise DataError(f"{where}: expected {expected}, got a NaN or infinite value")
    return values


# -- TUM ---------------------------------------------------------------------------------
def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory (`timestamp tx ty tz qx qy qz qw` per line); sorted by timestamp."""
    path = _path(path)
    text = read_text(path, "trajectory")
    stamps: list[float] = []
    poses: list[np.ndarray] = []
    lines: list[int] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        where = f"{path}:{lineno}"
        fields = _numbers(line)
        if len(fields) != 8:
            raise DataError(f"{where}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got {len(fields)}")
        v = _floats(fields, where, "8 numbers 'timestamp tx ty tz qx qy qz qw'")
        stamps.append(v[0])
        poses.append(pose_from_tum(v[1:], where))
        lines.append(lineno)
    if not poses:
        raise DataError(f"{path}: no poses found (expected lines 'timestamp tx ty tz qx qy qz qw')")
    order = np.argsort(np.asarray(stamps), kind="stable")
    t, m = np.asarray(stamps)[order], np.asarray(poses)[order]
    same = np.flatnonzero(t[1:] == t[:-1])
    differ = [k for k in same if np.max(np.abs(m[k + 1] - m[k])) > 1e-9]
    if differ:  # which of two poses at one time is the camera's? refuse rather than pick one
        k = differ[0]
        raise DataError(f"{path}:{lines[order[k + 1]]}: time stamp {t[k]:.6f} also on line {lines[order[k]]} with "
                        f"another pose; a trajectory needs one pose per time stamp")
    keep = np.ones(len(t), bool)
    keep[same + 1] = False  # exact repeats of a line: one is enough
    return Trajectory(m[keep], t[keep], str(path))


def tum_lines(trajectory: Trajectory) -> list[str]:
    """TUM lines (timestamp 6 decimals, translation 6, quaternion 9); missing timestamps become the index."""
    trajectory = _writable(trajectory)
    stamps = trajectory.timestamps if trajectory.timestamps is not None else np.arange(len(trajectory), dtype=float)
    lines = []
    for t, pose in zip(stamps, trajectory.poses, strict=True):
        q = matrix_to_quaternion(pose[:3, :3])
        x, y, z = pose[:3, 3]
        lines.append(f"{t:.6f} {x:.6f} {y:.6f} {z:.6f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}")
    return lines


def write_tum(path: str | Path, trajectory: Trajectory, comment: str | None = None, unit: str = "metres") -> Path:
    """Write `trajectory` in TUM format (atomically); `unit` is what its header says the positions are in."""
    from depthkit.io.atomic import write_text_atomic

    path = _path(path)
    head = [f"# timestamp tx ty tz qx qy qz qw (camera-to-world, {unit})"]
    if comment:
        head.insert(0, "# " + comment.replace("\n", " "))
    return write_text_atomic(path, "\n".join(head + tum_lines(trajectory)) + "\n")


# -- Open3D .log -------------------------------------------------------------------------
def read_log(path: str | Path) -> Trajectory:
    """Read an Open3D / Redwood `.log` trajectory: per pose a metadata line `i i n` and 4 matrix rows.

    The poses are matched to frames in order, so the ids must run 0, 1, 2, ...: one that skips (the poses of
    every K-th frame, numbered as frames) or a pair `i j n` (a registration log) is a DataError naming the
    line. Lines starting with `#` are comments, as Open3D's reader takes them.
    """
    path = _path(path)
    text = read_text(path, "trajectory")
    rows = [(n, _numbers(line)) for n, line in enumerate(text.splitlines(), 1)
            if line.strip() and not line.lstrip().startswith("#")]  # '#' comments, as Open3D's reader skips them
    if not rows:
        raise DataError(f"{path}: no poses found (expected a line 'id id frame' and 4 rows of 4 numbers per pose)")
    if len(rows) % 5:
        n, _ = rows[-1]
        raise DataError(f"{path}:{n}: incomplete pose: {len(rows) % 5} line(s) after the last full pose "
                        f"(expected a line 'id id frame' and 4 rows of 4 numbers per pose)")
    poses: list[np.ndarray] = []
    for i in range(0, len(rows), 5):
        n0, meta = rows[i]
        if len(meta) != 3:
            raise DataError(f"{path}:{n0}: expected a metadata line of 3 integers 'id id frame', got {len(meta)} "
                            "field(s)")
        ids = _floats(meta, f"{path}:{n0}", "3 integers 'id id frame'")
        if ids[0] != ids[1]:  # a registration log (odometry, loop closures) holds transforms between frame pairs
            raise DataError(f"{path}:{n0}: metadata '{' '.join(meta)}' relates two frames ({meta[0]} and {meta[1]}): "
                            f"a log of pairwise registrations, not a trajectory (expected 'i i n' per pose)")
        if ids[0] != len(poses):  # matched to the frames in order: an id that skips would shift every later pose
            raise DataError(f"{path}:{n0}: pose id {meta[0]} where id {len(poses)} was expected; the poses of a .log "
                            f"are matched to the frames in order, so their ids must run 0, 1, 2, ... (one pose per "
                            f"frame); give every frame its pose, or a TUM .txt with time stamps")
        m = []
        for n, fields in rows[i + 1:i + 5]:
            if len(fields) != 4:
                raise DataError(f"{path}:{n}: expected a matrix row of 4 numbers, got {len(fields)}")
            m.append(_floats(fields, f"{path}:{n}", "a matrix row of 4 numbers"))
        poses.append(check_rigid(m, f"{path}:{rows[i + 1][0]}"))
    return Trajectory(np.asarray(poses), None, str(path))


def write_log(path: str | Path, trajectory: Trajectory) -> Path:
    """Write an Open3D `.log` trajectory (camera-to-world, 10 significant digits)."""
    from depthkit.io.atomic import write_text_atomic

    path, trajectory = _path(path), _writable(trajectory)
    n = len(trajectory)
    lines = []
    for i, pose in enumerate(trajectory.poses):
        lines.append(f"{i} {i} {n}")
        lines.extend(" ".join(f"{v:.10g}" for v in row) for row in pose)
    return write_text_atomic(path, "\n".join(lines) + "\n")


# -- Open3D PinholeCameraTrajectory JSON ---------------------------------------------------
def read_o3d_json(path: str | Path) -> Trajectory:
    """Read Open3D's `PinholeCameraTrajectory` JSON (extrinsics world-to-camera, column-major)."""
    path = _path(path)
    text = read_text(path, "trajectory")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise DataError(f"{path}:{err.lineno}: not valid JSON ({err.msg})") from None
    except RecursionError:
        raise DataError(f"{path}: JSON nested too deeply") from None
    except ValueError:  # an integer of more than sys.get_int_max_str_digits() (4300) digits
        raise DataError(f"{path}: holds a number too long to read (over 4300 digits)") from None
    params = data.get("parameters") if isinstance(data, dict) else None
    if not isinstance(params, list) or not params:
        raise DataError(f"{path}: expected an Open3D PinholeCameraTrajectory with a non-empty 'parameters' list")
    poses = []
    for i, p in enumerate(params):
        where = f"{path}: parameters[{i}].extrinsic"
        ext = p.get("extrinsic") if isinstance(p, dict) else None
        if not isinstance(ext, list) or len(ext) != 16 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in ext):
            raise DataError(f"{where}: expected 16 numbers (4x4 column-major)")
        try:
            e = np.asarray(ext, dtype=np.float64).reshape(4, 4).T
        except OverflowError:
            raise DataError(f"{where}: holds a number too large for a pose") from None
        poses.append(invert(check_rigid(e, where)))
    return Trajectory(np.asarray(poses), None, str(path))


def write_o3d_json(path: str | Path, trajectory: Trajectory, intrinsics=None) -> Path:
    """Write Open3D's `PinholeCameraTrajectory` JSON; `intrinsics` (a `depthkit.camera.Intrinsics`) is stored per
    pose."""
    from depthkit.io.atomic import write_json

    path, trajectory = _path(path), _writable(trajectory)
    if intrinsics is not None:
        intr = intrinsics.to_open3d_json()
    else:  # Open3D requires an intrinsic block; a 1x1 placeholder camera marks "unknown"
        intr = {"width": -1, "height": -1, "intrinsic_matrix": [-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, -1.0, -1.0, 1.0]}
    params = [{"class_name": "PinholeCameraParameters", "extrinsic": invert(p).T.reshape(-1).tolist(),
               "intrinsic": intr, "version_major": 1, "version_minor": 0} for p in trajectory.poses]
    data = {"class_name": "PinholeCameraTrajectory", "parameters": params, "version_major": 1, "version_minor": 0}
    return write_json(path, data, indent=1)


# -- any format ----------------------------------------------------------------------------
def trajectory_format(path: str | Path) -> str:
    """'tum', 'log' or 'json' from the file suffix; DataError naming the file otherwise."""
    suffix = _path(path).suffix.lower()
    for fmt, suffixes in FORMATS.items():
        if suffix in suffixes:
            return fmt
    raise DataError(f"{path}: unknown trajectory format {suffix or '(no suffix)'!r}: expected .txt (TUM), "
                    f".log (Open3D) or .json (Open3D PinholeCameraTrajectory)")


def read_trajectory(path: str | Path) -> Trajectory:
    """Read a trajectory file of any supported format (chosen by suffix)."""
    fmt = trajectory_format(path)
    return {"tum": read_tum, "log": read_log, "json": read_o3d_json}[fmt](path)


def write_trajectory(path: str | Path, trajectory: Trajectory, intrinsics=None) -> Path:
    """Write a trajectory in the format its suffix names."""
    fmt = trajectory_format(path)
    if fmt == "tum":
        return write_tum(path, trajectory)
    if fmt == "log":
        return write_log(path, trajectory)
    return write_o3d_json(path, trajectory, intrinsics)


# -- timestamps ----------------------------------------------------------------------------
def associate(first: Iterable[float], second: Iterable[float], max_difference: float = MAX_TIME_DIFFERENCE,
              offset: float = 0.0) -> list[tuple[int, int]]:
    """Index pairs (i, j) with |first[i] − (second[j] + offset)| < max_difference, as TUM's associate.py.

    Candidate pairs are taken in order of increasing time difference, each
    index used at most once; the result is sorted by i.

    >>> associate([0.0, 0.1, 0.2], [0.005, 0.21, 0.5])
    [(0, 0), (2, 1)]
    """
    a = np.asarray(list(first), dtype=np.float64)
    b = np.asarray(list(second), dtype=np.float64) + offset
    if a.size == 0 or b.size == 0:
        return []
    order = np.argsort(b, kind="stable")
    bs = b[order]
    lo = np.searchsorted(bs, a - max_difference, side="left")
    hi = np.searchsorted(bs, a + max_difference, side="right")
    cand_i = np.repeat(np.arange(a.size), hi - lo)
    if cand_i.size == 0:
        return []
    starts = np.repeat(lo, hi - lo)
    within = np.arange(cand_i.size) - np.repeat(np.cumsum(hi - lo) - (hi - lo), hi - lo)
    cand_j = order[starts + within]
    diff = np.abs(a[cand_i] - b[cand_j])
    keep = diff < max_difference
    cand_i, cand_j, diff = cand_i[keep], cand_j[keep], diff[keep]
    used_a: set[int] = set()
    used_b: set[int] = set()
    pairs = []
    for k in np.lexsort((cand_j, cand_i, diff)):
        i, j = int(cand_i[k]), int(cand_j[k])
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def nearest(stamps: Iterable[float], reference: np.ndarray, max_difference: float = MAX_TIME_DIFFERENCE) -> np.ndarray:
    """For each stamp the index of the closest `reference` stamp (sorted), or −1 when none is within
    `max_difference`."""
    s = np.asarray(list(stamps), dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    if ref.size == 0:
        return np.full(s.shape, -1, dtype=np.int64)
    k = np.clip(np.searchsorted(ref, s), 1, max(ref.size - 1, 1))
    left = np.clip(k - 1, 0, ref.size - 1)
    right = np.clip(k, 0, ref.size - 1)
    pick = np.where(np.abs(ref[left] - s) <= np.abs(ref[right] - s), left, right)
    return np.where(np.abs(ref[pick] - s) < max_difference, pick, -1).astype(np.int64)


#: Time units a trajectory may be in besides seconds (ORB-SLAM3, EuRoC write nanoseconds): (power of ten, name).
TIME_UNITS: tuple[tuple[int, str], ...] = ((9, "nanoseconds"), (6, "microseconds"), (3, "milliseconds"))


def time_unit(stamps: Sequence[float], reference: np.ndarray,
              max_difference: float = MAX_TIME_DIFFERENCE) -> tuple[int, str] | None:
    """The unit of `reference` (a trajectory's time stamps) when they match none of the frames' `stamps` (seconds)
    as seconds but every one of them read in one of `TIME_UNITS`; else None.

    >>> time_unit([100.0, 100.5], np.array([100.0e9, 100.5e9]))
    (9, 'nanoseconds')
    >>> time_unit([100.0, 100.5], np.array([100.0, 100.5])) is None
    True
    """
    ref = np.asarray(reference, dtype=np.float64)
    if ref.size == 0 or len(stamps) == 0:
        return None
    for power, name in TIME_UNITS:
        if (nearest(stamps, ref / 10.0 ** power, max_difference) >= 0).all():
            return power, name
    return None


def match_stamps(stamps: Sequence[float], trajectory: Trajectory,
                 max_difference: float = MAX_TIME_DIFFERENCE) -> tuple[np.ndarray, np.ndarray]:
    """(index of each frame's pose in `trajectory` or −1, the trajectory's time stamps in seconds) for frames at
    `stamps` (seconds): `nearest`, with the trajectory's stamps read in another unit (`time_unit`, one warning
    line) when as seconds they match no frame."""
    assert trajectory.timestamps is not None
    ref = trajectory.timestamps
    idx = nearest(stamps, ref, max_difference)
    unit = time_unit(stamps, ref, max_difference) if (idx < 0).all() else None
    if unit is not None:
        ref = ref / 10.0 ** unit[0]
        idx = nearest(stamps, ref, max_difference)
        log.warning("%s: its time stamps are in %s (%.6g …), the frames' in seconds (%.6g …); read as %s",
                    trajectory.source, unit[1], trajectory.timestamps[0], stamps[0], unit[1])
    return idx, ref


def _stamp(t: float) -> str:
    """A time stamp for a message: microseconds for ordinary ones, 6 digits for absurd ones (1e300 s)."""
    return f"{t:.6f}" if abs(t) < 1e12 else f"{t:.6g}"


def poses_for_frames(trajectory: Trajectory, frame_names: Sequence[str], timestamps: Sequence[float | None] | None,
                     max_difference: float = MAX_TIME_DIFFERENCE) -> np.ndarray:
    """N×4×4 poses of `frame_names` from `trajectory`: by timestamp when both sides have them, else by order.

    A trajectory with fewer poses than frames (by order) or a frame with no pose
    within `max_difference` (by timestamp) is a DataError naming the file and
    the frame.
    """
    n = len(frame_names)
    have_stamps = timestamps is not None and all(t is not None for t in timestamps)
    if trajectory.timestamps is not None and timestamps is not None and have_stamps:
        stamps = [float(t) for t in timestamps if t is not None]  # all given (have_stamps)
        idx, ref = match_stamps(stamps, trajectory, max_difference)
        missing = np.flatnonzero(idx < 0)
        if missing.size:
            i = int(missing[0])
            raise DataError(f"{trajectory.source}: no pose within {max_difference * 1000:.0f} ms of frame "
                            f"{frame_names[i]} (t = {_stamp(stamps[i])}); {missing.size} of {n} frame(s) unmatched"
                            + (f" (the trajectory's time stamps run {_stamp(float(ref.min()))} … "
                               f"{_stamp(float(ref.max()))})" if missing.size == n and ref.size else ""))
        return trajectory.poses[idx]
    if len(trajectory) < n:
        raise DataError(f"{trajectory.source}: {len(trajectory)} pose(s) for {n} frames "
                        f"(frame {frame_names[len(trajectory)]} has none)")
    return trajectory.poses[:n]


# -- trajectory error ----------------------------------------------------------------------
def align_rigid(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """4×4 rigid transform T minimising Σ‖T·source_i − target_i‖² (Horn / Umeyama without scale); N×3 inputs."""
    s = np.asarray(source, dtype=np.float64)
    t = np.asarray(target, dtype=np.float64)
    ms, mt = s.mean(axis=0), t.mean(axis=0)
    h = (s - ms).T @ (t - mt)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = mt - r @ ms
    return out


def ate(estimate: np.ndarray, reference: np.ndarray) -> dict[str, float]:
    """Absolute trajectory error (metres) of N×4×4 `estimate` against `reference` after rigid alignment.

    Returns rmse, mean, median, max of the camera-centre distances (TUM's
    evaluate_ate.py statistics) and the frame count.
    """
    e = _matrices(estimate, "ate: estimate", (-1, 4, 4))[:, :3, 3]
    r = _matrices(reference, "ate: reference", (-1, 4, 4))[:, :3, 3]
    if len(e) != len(r) or len(e) == 0:
        raise DataError(f"ate: {len(e)} estimated and {len(r)} reference poses; need the same non-zero number")
    t = align_rigid(e, r) if len(e) >= 3 else np.eye(4)
    err = np.linalg.norm((e @ t[:3, :3].T + t[:3, 3]) - r, axis=1)
    return {"rmse": float(np.sqrt(np.mean(err ** 2))), "mean": float(err.mean()), "median": float(np.median(err)),
            "max": float(err.max()), "frames": int(len(err))}


def _matrices(value: Any, what: str, shape: tuple[int, ...]) -> np.ndarray:
    """`value` as float64 of `shape` (-1: any count), or one DataError naming `what`."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{what}: expected numbers, got {type(value).__name__}") from None
    if a.ndim != len(shape) or any(n not in (-1, m) for n, m in zip(shape, a.shape, strict=True)):
        want = "×".join("N" if n == -1 else str(n) for n in shape)
        raise DataError(f"{what}: expected {want} matrices, got shape {a.shape}")
    return a


def relative_to_first(poses: np.ndarray) -> np.ndarray:
    """Poses re-expressed so the first one is the identity (world = first camera)."""
    p = np.asarray(poses, dtype=np.float64)
    first_inv = invert(p[0])
    return np.einsum("ij,njk->nik", first_inv, p)


def align_poses(estimate: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """4×4 rigid T minimising Σ ‖T·estimate_i − reference_i‖² over whole poses (chordal rotation mean + mean offset).

    Unlike `align_rigid` on camera centres alone it is well defined for a camera that
    only rotates; it is how an estimated reconstruction is put into the reference's frame.
    """
    e = np.asarray(estimate, dtype=np.float64)
    r = np.asarray(reference, dtype=np.float64)
    m = np.einsum("nij,nkj->ik", r[:, :3, :3], e[:, :3, :3])  # Σ R_ref R_estᵀ
    u, _, vt = np.linalg.svd(m)
    rot = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0]) @ vt
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = np.mean(r[:, :3, 3] - e[:, :3, 3] @ rot.T, axis=0)
    return out
