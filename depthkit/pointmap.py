"""World points -> a frame's sparse samples: projection, a splatted z-buffer visibility test, one sample per pixel.

A SLAM map or an SfM model's points hold points that a camera cannot see: behind walls,
behind furniture. Projected naively they land on the surface in front with the depth of the
surface behind. `visible` drops them with a z-buffer: every point in front of the camera splats
a disc of `splat_radius` pixels at its depth, each pixel keeps the nearest depth, and a point is
visible when its depth is at most `(1 + tolerance)` times the buffer at its own pixel. Between
sparse points a surface has holes; the splat radius closes holes up to about twice its size
(choose it near the typical spacing of the projected points: larger drops more hidden points
and, on steep surfaces, some visible ones).

    u, v, z = project_world(xyz, pose, intrinsics)
    keep = visible(u, v, z, (h, w), splat_radius=4)
    sparse, hints = rasterize_samples(u[keep], v[keep], z[keep], (h, w), {"track_length": t[keep]})

Pixel convention: depthkit's (`depthkit.camera`): pixel (u, v) has its centre at (u, v).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.errors import DataError
from depthkit.io.geomfiles import (
    TEXT_POINT_COLUMNS,
    check_header,
    ply_header,
    read_ply_xyz_in_any_order,
    read_text_points,
)
from depthkit.io.native import Captured, native_stderr

#: Default splat radius (pixels) and relative depth tolerance of the visibility test.
SPLAT_RADIUS = 4
TOLERANCE = 0.1


Arrays = tuple[np.ndarray, np.ndarray, np.ndarray]


def project_world(xyz: np.ndarray, cam_to_world: np.ndarray, intrinsics: Intrinsics) -> Arrays:
    """(u, v, z): continuous pixel coordinates and camera z-depth of N×3 world points seen from a camera-to-world
    pose (4×4)."""
    from depthkit.camera import project

    pose = np.asarray(cam_to_world, dtype=np.float64)
    r, t = pose[:3, :3], pose[:3, 3]
    cam = (np.asarray(xyz, dtype=np.float64).reshape(-1, 3) - t) @ r  # Rᵀ(x − t), row-wise
    return project(cam, intrinsics)


def _inside(u: np.ndarray, v: np.ndarray, z: np.ndarray, shape: tuple[int, int]) -> Arrays:
    h, w = shape
    ui = np.rint(np.nan_to_num(u, nan=-1.0, posinf=-1.0, neginf=-1.0)).astype(np.int64)
    vi = np.rint(np.nan_to_num(v, nan=-1.0, posinf=-1.0, neginf=-1.0)).astype(np.int64)
    ok = (z > 0) & np.isfinite(z) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    return ok, ui, vi


def zbuffer(u: np.ndarray, v: np.ndarray, z: np.ndarray, shape: tuple[int, int],
            splat_radius: int = SPLAT_RADIUS) -> np.ndarray:
    """H×W float64 nearest depth of the points' discs of `splat_radius` pixels (inf where none).

    The disc is the usual rasterised circle, offsets with dx² + dy² ≤ r² + r. Many points or a
    large radius take another route with the same result: the nearest depth per pixel first, then
    per row offset dy a 1-D running minimum of the disc's half-width there (time ~ (2r+1)·H·W, not
    N·(2r+1)², which at r = 64 took seconds per frame).
    """
    h, w = shape
    ok, ui, vi = _inside(u, v, z, shape)
    ui, vi, zz = ui[ok], vi[ok], np.asarray(z, np.float64)[ok]
    buf = np.full(h * w, np.inf)
    r = int(splat_radius)
    offsets = [(dx, dy) for dy in range(-r, r + 1) for dx in range(-r, r + 1) if dx * dx + dy * dy <= r * r + r]
    if len(zz) * len(offsets) > 4 * (2 * r + 1) * h * w:
        from scipy.ndimage import minimum_filter1d

        np.minimum.at(buf, vi * w + ui, zz)
        nearest = buf.reshape(h, w)
        out = np.full((h, w), np.inf)
        for dy in range(-r, r + 1):
            half = int(np.floor(np.sqrt(r * r + r - dy * dy)))
            lo, hi = max(0, -dy), min(h, h - dy)  # rows y of the output whose source row y + dy is inside
            if lo >= hi:
                continue
            rows = minimum_filter1d(nearest[lo + dy:hi + dy], 2 * half + 1, axis=1, mode="constant", cval=np.inf)
            np.minimum(out[lo:hi], rows, out=out[lo:hi])
        return out
    for dx, dy in offsets:
        x, y = ui + dx, vi + dy
        m = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        np.minimum.at(buf, y[m] * w + x[m], zz[m])
    return buf.reshape(h, w)


def visible(u: np.ndarray, v: np.ndarray, z: np.ndarray, shape: tuple[int, int], splat_radius: int = SPLAT_RADIUS,
            tolerance: float = TOLERANCE) -> np.ndarray:
    """Boolean mask of the points inside the image, in front of the camera and not behind a nearer splat."""
    if splat_radius < 0 or not tolerance >= 0:
        raise DataError(f"visibility: splat radius and tolerance must be >= 0, got {splat_radius}, {tolerance}")
    ok, ui, vi = _inside(u, v, z, shape)
    buf = zbuffer(u, v, z, shape, splat_radius)
    out = np.zeros(len(ok), bool)
    idx = np.flatnonzero(ok)
    out[idx] = np.asarray(z, np.float64)[idx] <= buf[vi[idx], ui[idx]] * (1.0 + tolerance)
    return out


def rasterize_samples(u: np.ndarray, v: np.ndarray, z: np.ndarray, shape: tuple[int, int],
                      values: dict[str, np.ndarray] | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(sparse H×W float32 metres, {key: H×W float32}) with one sample per pixel: the nearest point there.

    Points outside the image or behind the camera are dropped. `values` are per-point
    attributes (e.g. track length) rasterised at the same pixels (0 where there is no sample).
    """
    h, w = shape
    ok, ui, vi = _inside(u, v, z, shape)
    idx = np.flatnonzero(ok)
    flat = vi[idx] * w + ui[idx]
    zz = np.asarray(z, np.float64)[idx]
    order = np.lexsort((zz, flat))  # by pixel, nearest first
    flat_sorted = flat[order]
    first = np.ones(len(order), bool)
    first[1:] = flat_sorted[1:] != flat_sorted[:-1]
    pick = idx[order[first]]
    pix = flat_sorted[first]
    sparse = np.zeros(h * w, np.float32)
    sparse[pix] = np.asarray(z, np.float64)[pick].astype(np.float32)
    hints = {}
    for key, arr in (values or {}).items():
        m = np.zeros(h * w, np.float32)
        m[pix] = np.asarray(arr, np.float64)[pick].astype(np.float32)
        hints[key] = m.reshape(h, w)
    return sparse.reshape(h, w), hints


#: Point-cloud formats depthkit reads, by suffix (the text ones with `depthkit.io.geomfiles.read_text_points`, the
#: others with Open3D).
POINT_CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts")


def read_point_map(path: str | Path) -> np.ndarray:
    """N×3 float64 world points of a point-cloud file (`POINT_CLOUD_SUFFIXES`); one-line errors."""
    import open3d as o3d

    p = Path(path)
    if p.is_dir():
        raise DataError(f"{p}: the point map is a folder, not a file (expected a PLY point cloud of world points)")
    if not p.is_file():
        raise DataError(f"{p}: point map not found (expected a PLY point cloud of world points)")
    try:
        with p.open("rb") as fh:
            head = fh.read(4096)
    except OSError as err:
        raise DataError(f"{p}: cannot read the point map ({err.__class__.__name__})") from None
    if p.suffix.lower() not in POINT_CLOUD_SUFFIXES:
        raise DataError(f"{p}: not a point-cloud file depthkit reads (expected {', '.join(POINT_CLOUD_SUFFIXES)})")
    is_ply = p.suffix.lower() == ".ply"
    if is_ply and head[:3] != b"ply":
        raise DataError(f"{p}: not a PLY file (it does not start with 'ply')")
    declared, props = ply_header(p) if is_ply else (None, set())
    text = p.suffix.lower() in TEXT_POINT_COLUMNS  # parsed here: Open3D skips the lines it cannot parse, silently
    if not text:
        check_header(p)  # .pcd: the counts its header declares against the bytes that follow
    if declared == 0:
        raise DataError(f"{p}: the point map holds no points (its PLY header declares 0 vertices)")
    missing = [c for c in "xyz" if c not in props]
    if declared is not None and missing:
        raise DataError(f"{p}: its PLY vertices have no {', '.join(missing)} coordinate (properties: "
                        f"{', '.join(sorted(props)) or 'none'}); expected world points with x, y, z")
    reordered = read_ply_xyz_in_any_order(p) if is_ply else None  # z before x or y: Open3D misreads them
    if text or reordered is not None:
        chatter = Captured()  # nothing native runs: nothing to replay
        xyz = read_text_points(p) if reordered is None else reordered
    else:
        with native_stderr() as chatter, o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            cloud = o3d.io.read_point_cloud(str(p))
        xyz = np.asarray(cloud.points, dtype=np.float64)
    # RPly stops at the first value it cannot parse (a truncated file, a word, 'inf') and says so on stderr
    if declared is not None and ("RPly" in chatter.text or len(xyz) != declared):
        raise DataError(f"{p}: truncated or malformed PLY: its header declares {declared} vertices, "
                        f"{chatter.first_line() or f'{len(xyz)} could be read'}")
    if len(xyz) == 0:
        expected = {".ply": "a PLY point cloud with vertices", ".pcd": "a PCD point cloud with points"}.get(
            p.suffix.lower(), "lines of 'x y z' numbers")
        raise DataError(f"{p}: the point map holds no points (expected {expected})")
    finite = np.all(np.isfinite(xyz), axis=1)
    if not np.any(finite):
        raise DataError(f"{p}: all {len(xyz)} point(s) have NaN or infinite coordinates")
    chatter.replay()  # only on success: an error is our one line, without Open3D's
    if not np.all(finite):  # a map's invalid points (an organised cloud's NaN pixels) carry nothing: dropped
        import logging

        logging.getLogger("depthkit").warning("%s: %d of %d point(s) with NaN or infinite coordinates dropped", p,
                                              int((~finite).sum()), len(xyz))
        xyz = xyz[finite]
    return xyz
