"""Gravity and the room's layout planes (floor, ceiling, walls) from a depth map.

Indoor scenes are built of horizontal surfaces (floor, ceiling, table tops) and
vertical ones (walls, cupboard fronts). `estimate_gravity` finds the direction most
parallel to the normals of the first kind and most perpendicular to those of the
second (Gupta, Arbeláez & Malik, CVPR 2013, "Perceptual organization and recognition
of indoor scenes from RGB-D images", §3.1): starting from the camera's own "down"
(+y in the OpenCV frame), the normals within `angles[k]` degrees of ±g are N∥ and
those within `angles[k]` of the plane ⊥ g are N⊥; g is the eigenvector of the
smallest eigenvalue of Σ_N⊥ nnᵀ − Σ_N∥ nnᵀ, repeated with shrinking angles.

`find_layout` then looks for the structural planes, all aligned with gravity:
- the floor: the lowest horizontal plane that is large (`structure_area` of the image)
  with at most `outside_fraction` of the image below it (nothing stands under a floor);
- the ceiling: likewise the highest, with nothing above it;
- walls: vertical planes found one after another by seeded RANSAC over the pixels with
  horizontal normals, each large, reaching above the camera (walls are taller than the
  camera height, or leave the view at the top), with at most `wall_outside_fraction`
  of the image behind them (only doors and windows open a wall), counted through the
  wall's own lateral extent (a wall that ends leaves the room beyond its end in view),
  holding `min_samples` of the measured samples, and without measured points just behind
  it (within `front_depth`) beyond `front_samples` of its own: those mark the front of a
  cupboard or shelf standing before a wall.

Heights are measured along g: metres below the camera centre (positive = below).
Distances to a plane count as "on it" within max(`plane_margin`, `plane_tolerance`·z).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Camera "down" in the OpenCV camera frame (x right, y down, z forward).
CAMERA_DOWN = np.array([0.0, 1.0, 0.0])
#: Metres within which a floor or ceiling is flat (rugs, steps, light fittings).
FLAT_BAND = 0.3


def pixel_normals(points: np.ndarray, jump: float, radius: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """(H×W×3 unit normals facing the camera, H×W bool valid) of H×W×3 `points` (metres).

    Central differences over ±`radius` pixels; a normal is invalid where the depth steps
    by more than `jump` (relative) between any two neighbours of its stencil or at the border.
    """
    p = np.asarray(points, dtype=np.float64)
    h, w = p.shape[:2]
    r = radius
    z = p[..., 2]
    du = np.zeros_like(p)
    dv = np.zeros_like(p)
    du[:, r:-r] = p[:, 2 * r:] - p[:, :-2 * r]
    dv[r:-r] = p[2 * r:] - p[:-2 * r]
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1)
    n /= np.maximum(norm, 1e-12)[..., None]
    flip = (n * p).sum(-1) > 0
    n[flip] *= -1
    step_h = np.abs(np.diff(z, axis=1)) > jump * np.minimum(z[:, 1:], z[:, :-1])
    step_v = np.abs(np.diff(z, axis=0)) > jump * np.minimum(z[1:], z[:-1])
    bad = np.zeros((h, w), dtype=bool)
    bad[:, 1:] |= step_h
    bad[:, :-1] |= step_h
    bad[1:] |= step_v
    bad[:-1] |= step_v
    from scipy import ndimage

    bad = ndimage.binary_dilation(bad, iterations=r)
    valid = ~bad & (norm > 0) & (z > 0)
    valid[:r] = valid[-r:] = False
    valid[:, :r] = valid[:, -r:] = False
    return n, valid


def estimate_gravity(normals: np.ndarray, weights: np.ndarray | None = None, prior: np.ndarray = CAMERA_DOWN,
                     angles: tuple[float, ...] = (45.0, 45.0, 30.0, 20.0, 15.0, 15.0),
                     prior_weight: float = 0.01) -> tuple[np.ndarray, float]:
    """(unit down vector, weight of the agreeing normals) from N×3 unit `normals` and N `weights`.

    The result's sign is chosen so that it points within 90° of `prior`. `prior_weight`
    (a fraction of the total weight) pulls each step towards the previous estimate, so a
    scene with a single plane keeps the start's component along that plane instead of
    an arbitrary one; a fixed point of the iteration is not moved by it.
    """
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    w = np.ones(len(n)) if weights is None else np.asarray(weights, dtype=np.float64).ravel()
    g = np.asarray(prior, dtype=np.float64) / np.linalg.norm(prior)
    total = float(w.sum())
    support = 0.0
    for ang in angles:
        cos = np.abs(n @ g)
        par = cos > np.cos(np.radians(ang))
        perp = cos < np.sin(np.radians(ang))
        wp, wq = w * perp, w * par
        m = (n * wp[:, None]).T @ n - (n * wq[:, None]).T @ n
        m -= prior_weight * total * np.outer(g, g)
        _, vecs = np.linalg.eigh(m)
        g_new = vecs[:, 0]
        if g_new @ prior < 0:
            g_new = -g_new
        g = g_new
        support = float(w[par | perp].sum())
    return g, support


@dataclass
class Plane:
    """A structural plane: unit `normal` facing the camera, a point `origin` on it (metres), its name."""

    name: str
    normal: np.ndarray
    origin: np.ndarray
    pixels: int = 0

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (metres) of ...×3 points; positive on the camera's side."""
        return (np.asarray(points) - self.origin) @ self.normal


@dataclass
class Layout:
    """Gravity and the structural planes of one frame (`down` None: no estimate, `reason` says why)."""

    down: np.ndarray | None
    planes: list[Plane] = field(default_factory=list)
    reason: str = ""
    info: dict = field(default_factory=dict)


def _tolerance(z: np.ndarray, criteria) -> np.ndarray:
    return np.maximum(criteria.plane_margin, criteria.plane_tolerance * z)


def _beyond(points: np.ndarray, plane: Plane, criteria, span: tuple[float, float] | None = None,
            down: np.ndarray | None = None, within: float = np.inf) -> float:
    """Fraction of `points` (N×3) more than twice the tolerance (and less than `within` metres) behind `plane`.

    Twice: depth interpolated across a junction strays a little beyond the true surface;
    what really lies behind a floor, ceiling or wall lies far beyond it. With `span` (a
    vertical plane's lateral extent along normal × `down`, metres, see `_lateral_span`),
    only points whose ray crosses the plane inside that extent count: a wall that ends
    leaves the room beyond its end in view, which is not "behind" it.
    """
    d = plane.distance(points)
    behind = (d < -2.0 * _tolerance(points[:, 2], criteria)) & (d > -within)
    if span is not None and down is not None and behind.any():
        q = points[behind]
        offset = float(plane.normal @ plane.origin)
        # where each ray meets the plane (the camera is on the plane's front side: q·n < offset < 0)
        cross = q * (offset / np.minimum(q @ plane.normal, -1e-9))[:, None]
        t = cross @ np.cross(plane.normal, down)
        behind[np.flatnonzero(behind)[(t < span[0]) | (t > span[1])]] = False
    return float(np.count_nonzero(behind)) / max(len(points), 1)


def _lateral_span(inliers: np.ndarray, normal: np.ndarray, down: np.ndarray) -> tuple[float, float]:
    """(2nd, 98th) percentile of the N×3 `inliers`' coordinate along normal × down (metres): a wall's extent."""
    t = inliers @ np.cross(normal, down)
    return float(np.percentile(t, 2)), float(np.percentile(t, 98))


def find_layout(points: np.ndarray, normals: np.ndarray, valid: np.ndarray, n_samples: int, criteria,
                seed: int = 0, samples: np.ndarray | None = None) -> Layout:
    """Gravity and structural planes (see the module docstring) of H×W×3 `points` with pixel `normals`.

    `valid` H×W marks pixels whose normal counts; `criteria` is a `depthkit.objects.ObjectCriteria`;
    `samples` (M×3 metres, optional) are the measured points, which walls must agree with.
    """
    c = criteria
    h, w = valid.shape
    area = float(h * w)
    if n_samples < c.min_gravity_samples:
        return Layout(None, reason=f"{n_samples} depth samples (< {c.min_gravity_samples}) are too few to "
                      "estimate gravity")
    step = max(1, int(round(np.sqrt(area / 20000.0))))  # ~20k pixels are plenty for plane statistics
    sel = np.zeros((h, w), dtype=bool)
    sel[::step, ::step] = True
    scale = area / float(sel.sum())
    pts_all = points[sel]
    use = valid[sel]
    pts, nrm = pts_all[use], normals[sel][use]
    vv, uu = np.nonzero(sel)
    # pixels at the image border (a surface cut there continues out of view); normals are
    # measured from 3 pixels in, see pixel_normals
    band = step + 3
    border = ((vv < band) | (vv >= h - band) | (uu < band) | (uu >= w - band))[use]
    if len(pts) * scale < 2 * c.structure_area * area:
        return Layout(None, reason="too few pixels with a measurable surface normal to estimate gravity")
    down, support = estimate_gravity(nrm)
    info = {"gravity": [round(float(x), 4) for x in down], "gravity_support": round(support * scale / area, 3),
            "tilt_deg": round(float(np.degrees(np.arccos(np.clip(down @ CAMERA_DOWN, -1.0, 1.0)))), 1)}
    if support * scale < 2 * c.structure_area * area:
        return Layout(None, reason="too little horizontal or vertical surface to estimate gravity", info=info)
    planes: list[Plane] = []
    height = pts @ down
    up_cos = nrm @ -down
    cos_h = np.cos(np.radians(c.horizontal_deg))
    min_px = c.structure_area * area / scale
    bin_m = c.plane_margin
    for name, mask, sign in (("floor", up_cos >= cos_h, 1.0), ("ceiling", up_cos <= -cos_h, -1.0)):
        hh = height[mask] * sign  # larger = further out (lower for the floor, higher for the ceiling)
        hh = hh[hh > (c.min_camera_height if name == "floor" else 0.0)]
        if hh.size < min_px:
            continue
        edges = np.arange(0.0, hh.max() + 2 * bin_m, bin_m)
        counts, _ = np.histogram(hh, edges)
        window = np.convolve(counts, np.ones(3), mode="same")  # a plane spreads over about ±1 bin
        normal = -down * sign  # facing the camera
        for k in np.argsort(-edges[:-1]):  # outermost first
            if window[k] < min_px:
                continue
            # the dominant level within FLAT_BAND of the outermost one (a few outliers beyond the
            # floor, a light below the ceiling, do not set the level)
            span = np.flatnonzero((edges[:-1] <= edges[k]) & (edges[:-1] >= edges[k] - FLAT_BAND))
            k = int(span[np.argmax(window[span])])
            level = 0.5 * (edges[k] + edges[k + 1])
            near = np.abs(hh - level) <= 1.5 * bin_m
            level = float(np.median(hh[near]))
            plane = Plane(name, normal, down * sign * level)
            frac = _beyond(pts_all, plane, c)
            info[f"{name}_beyond"] = round(frac, 4)
            if frac <= c.outside_fraction:
                info[f"{name}_height_m"] = round(level, 3)
                planes.append(plane)
            break
    planes += _find_walls(pts, nrm, pts_all, border, down, min_px, c, seed, info,
                          samples=None if samples is None else np.asarray(samples, dtype=np.float64).reshape(-1, 3))
    return Layout(down, planes, "", info)


def _find_walls(pts: np.ndarray, nrm: np.ndarray, pts_all: np.ndarray, border: np.ndarray, down: np.ndarray,
                min_px: float, c, seed: int, info: dict, hypotheses: int = 128,
                max_walls: int = 6, max_rejected: int = 6, samples: np.ndarray | None = None) -> list[Plane]:
    """Vertical planes by sequential seeded RANSAC over pixels with horizontal normals.

    A plane is kept as a wall when it is tall (it reaches above the camera, or its highest
    point lies on the image border: the wall continues out of view), at most
    `wall_outside_fraction` of the image lies behind it within its lateral extent, and, with
    `samples` (M×3 measured points) given, it holds `min_samples` of them and the samples
    just behind it (within `front_depth`, inside its extent) number at most `front_samples`
    times those on it. The search stops after `max_rejected` rejected planes.
    """
    rng = np.random.default_rng(seed)
    sin_v = np.sin(np.radians(c.vertical_deg))
    cand = np.abs(nrm @ down) <= sin_v
    p, n, on_border = pts[cand], nrm[cand], border[cand]
    n = n - np.outer(n @ down, down)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    tol = _tolerance(p[:, 2], c)
    cos_a = np.cos(np.radians(c.vertical_deg))
    alive = np.ones(len(p), dtype=bool)
    height = p @ down
    p32, n32, tol32 = p.astype(np.float32), n.astype(np.float32), tol.astype(np.float32)
    walls: list[Plane] = []
    rejected = 0
    while alive.sum() >= min_px and len(walls) < max_walls and rejected < max_rejected:
        idx = np.flatnonzero(alive)
        picks = rng.choice(idx, size=min(hypotheses, idx.size), replace=False)
        hn = n[picks].astype(np.float32)               # K×3 candidate normals
        hd = (hn * p[picks]).sum(1)                     # K offsets
        dist = np.abs(p32[idx] @ hn.T - hd)             # M×K
        agree = (n32[idx] @ hn.T) >= cos_a
        score = ((dist <= tol32[idx, None]) & agree).sum(0)
        best = int(np.argmax(score))
        inl = idx[(dist[:, best] <= tol[idx]) & agree[:, best]]
        if inl.size < min_px:
            break
        # refine: the mean normal of the inliers (kept horizontal) through their centroid
        normal = n[inl].mean(0)
        normal -= (normal @ down) * down
        normal /= np.linalg.norm(normal)
        origin = p[inl].mean(0)
        plane = Plane("wall", normal if normal @ origin < 0 else -normal, origin, int(inl.size))
        d = np.abs(plane.distance(p))
        inl_mask = alive & (d <= tol) & ((n @ plane.normal) >= cos_a)
        inl_mask[inl] = True
        alive &= ~inl_mask
        span = _lateral_span(p[inl_mask], plane.normal, down)
        frac = _beyond(pts_all, plane, c, span, down)
        top = np.flatnonzero(inl_mask)[np.argmin(height[inl_mask])]
        tall = bool(height[top] < 0 or on_border[top])
        measured = True
        if samples is not None:
            on = np.count_nonzero(np.abs(plane.distance(samples)) <= _tolerance(samples[:, 2], c))
            front = _beyond(samples, plane, c, span, down, within=c.front_depth) * len(samples)
            measured = on >= c.min_samples and front <= c.front_samples * on
        if frac <= c.wall_outside_fraction and tall and measured:
            walls.append(plane)
        else:
            rejected += 1
    info["walls"] = len(walls)
    return walls
