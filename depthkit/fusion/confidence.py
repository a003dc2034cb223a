"""Which pixels of a completed depth map are fused: depth range and viewing angle.

A completed depth map is dense everywhere, also where it only bridges a gap:
across an occlusion boundary an interpolator draws a steep "rubber sheet"
from the foreground to the background. Such a sheet is seen almost edge-on,
and so is any real surface a depth sensor measures badly. Dropping pixels
whose surface normal is more than `max_angle_deg` away from the viewing ray
removes both (KinectFusion-style fusion weights by the same angle). The normal
comes from central differences of the back-projected depth (3 × 3 support).
"""
from __future__ import annotations

import numpy as np

from depthkit.camera import Intrinsics, backproject

#: Default largest angle (degrees) between the surface normal and the viewing ray of a fused pixel.
MAX_ANGLE_DEG = 75.0


def check_max_angle(value: float | None) -> float | None:
    """`value` if it is None (no filter) or an angle in degrees, 0 < value ≤ 90 (90 = every pixel); else UsageError.

    0 would fuse no pixel at all, and an angle between a normal and a ray is never above 90.
    """
    from depthkit.errors import UsageError

    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not (np.isfinite(value) and 0 < value <= 90):
        raise UsageError(f"--max-angle: expected an angle in degrees above 0 and at most 90 (90 = every pixel), "
                         f"got {value!r}")
    return float(value)


def view_angle_cosine(depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """H×W |cos| of the angle between the depth map's surface normal and the viewing ray (0 where undefined)."""
    p = backproject(depth, intrinsics)
    dx = np.zeros_like(p)
    dy = np.zeros_like(p)
    dx[:, 1:-1] = p[:, 2:] - p[:, :-2]
    dy[1:-1] = p[2:] - p[:-2]
    valid = depth > 0
    support = np.zeros_like(valid)
    support[1:-1, 1:-1] = (valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1] & valid[:-2, 1:-1])
    n = np.cross(dx, dy)
    norm_n = np.linalg.norm(n, axis=-1)
    norm_p = np.linalg.norm(p, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.abs(np.sum(n * p, axis=-1)) / (norm_n * norm_p)
    return np.where(support & valid & (norm_n > 0), np.nan_to_num(cos), 0.0)


#: Integration weight levels: a pixel as sure as a sample is integrated this many times (see `integration_weights`).
WEIGHT_LEVELS = 3
#: The weight of a view of typical confidence: the unit in which `--min-views` counts weighted views.
VIEW_WEIGHT = 2


def integration_weights(expected_error: np.ndarray, truncation: float, levels: int = WEIGHT_LEVELS) -> np.ndarray:
    """H×W uint8 TSDF integration weight 1..`levels` of each pixel from its expected absolute error (metres).

    w = 1 + round((levels − 1) · s² / (s² + e²)) with s half the TSDF truncation distance: a
    pixel known to well within the truncation band counts `levels` times in the running average
    of signed distances and colours, one off by about s half as much more, one far off once.
    Every fused pixel counts at least once (the view-angle filter decides what is fused); the
    extraction threshold counts views of `VIEW_WEIGHT` (measured on TUM fr1/rpy, 25 frames:
    F@5cm 0.914 → 0.921 with exact samples, 0.908 → 0.915 with 5 % outliers, against no weights).
    """
    e = np.asarray(expected_error, dtype=np.float64)
    s2 = (0.5 * float(truncation)) ** 2
    w = 1 + np.rint((levels - 1) * s2 / (s2 + e * e))
    return np.where(np.isfinite(w), w, 1).astype(np.uint8)


def fusion_depth(depth: np.ndarray, intrinsics: Intrinsics, depth_max: float,
                 max_angle_deg: float | None = MAX_ANGLE_DEG) -> np.ndarray:
    """H×W float32 depth with 0 wherever the pixel is not fused: beyond `depth_max` or seen too edge-on."""
    # a depth_max past float32's range (1e300) is no limit: compared as given, numpy warned of an overflow per frame
    limit = np.float32(min(float(depth_max), float(np.finfo(np.float32).max)))
    d = np.where((depth > 0) & (depth <= limit), depth, 0.0).astype(np.float32)
    if max_angle_deg is None or max_angle_deg >= 90:
        return d
    keep = view_angle_cosine(d, intrinsics) >= np.cos(np.radians(max_angle_deg))
    return np.where(keep, d, 0.0).astype(np.float32)
