"""The paper's (and Ma et al.'s) training augmentation, applied consistently to every array.

One random draw per frame: scale s ∈ [1, 1.5] (the image is enlarged by s and every
depth is divided by s, so the scene looks s times closer), rotation θ ∈ [−5°, 5°],
colour jitter (brightness, contrast, saturation factors in [1 − 0.4, 1 + 0.4]), and a
horizontal flip with p = 0.5. Geometry is one affine map about the image centre,
followed by a centre crop to the output size: RGB is resampled bilinearly, ground
truth and edges by nearest neighbour, and given sparse samples are moved point by
point (so no sample is duplicated or blurred).

>>> rng = np.random.default_rng(0)
>>> out = augment(np.zeros((24, 32, 3), np.uint8), np.ones((24, 32), np.float32), (16, 12), rng)
>>> out.rgb.shape, out.gt.shape, bool(np.all(out.gt[out.gt > 0] == np.float32(1 / out.scale)))
((12, 16, 3), (12, 16), True)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AugmentConfig:
    """Ranges of the random augmentation; `enabled=False` gives a plain centre crop."""

    enabled: bool = True
    scale: tuple[float, float] = (1.0, 1.5)
    rotation_deg: float = 5.0
    brightness: float = 0.4
    contrast: float = 0.4
    saturation: float = 0.4
    flip_p: float = 0.5


@dataclass
class Augmented:
    """Arrays after augmentation (all out_h×out_w) and the parameters that were drawn."""

    rgb: np.ndarray
    gt: np.ndarray
    edges: np.ndarray | None
    sparse: np.ndarray | None
    scale: float
    angle_deg: float
    flip: bool
    matrix: np.ndarray  # 2×3 affine: destination pixel = matrix @ [u, v, 1]


def affine_matrix(src_size: tuple[int, int], dst_size: tuple[int, int], scale: float, angle_deg: float,
                  flip: bool) -> np.ndarray:
    """2×3 map of source pixel (u, v) to output pixel: scale and rotate about the centre, crop, flip.

    >>> bool(np.allclose(affine_matrix((10, 8), (10, 8), 1.0, 0.0, False), [[1, 0, 0], [0, 1, 0]]))
    True
    """
    (sw, sh), (dw, dh) = src_size, dst_size
    a = np.deg2rad(angle_deg)
    rot = scale * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    c_src = np.array([(sw - 1) / 2.0, (sh - 1) / 2.0])
    c_dst = np.array([(dw - 1) / 2.0, (dh - 1) / 2.0])
    m = np.zeros((2, 3))
    m[:, :2] = rot
    m[:, 2] = c_dst - rot @ c_src
    if flip:
        m[0] = -m[0]
        m[0, 2] += dw - 1
    return m


def colour_jitter(rgb: np.ndarray, brightness: float, contrast: float, saturation: float) -> np.ndarray:
    """uint8 H×W×3 with brightness, contrast and saturation multiplied by the given factors."""
    x = rgb.astype(np.float32)
    x *= brightness
    grey = x @ np.array([0.299, 0.587, 0.114], np.float32)
    x = (x - grey.mean()) * contrast + grey.mean()
    grey = (x @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
    x = grey + (x - grey) * saturation
    return np.clip(x + 0.5, 0, 255).astype(np.uint8)


def move_samples(sparse: np.ndarray, m: np.ndarray, dst_size: tuple[int, int], scale: float) -> np.ndarray:
    """Sparse map moved sample by sample through `m` (rounded to the nearest pixel), depths / scale."""
    dw, dh = dst_size
    v, u = np.nonzero(sparse > 0)
    z = sparse[v, u] / scale
    dst = m @ np.stack([u, v, np.ones_like(u)]).astype(np.float64)
    du, dv = np.rint(dst[0]).astype(int), np.rint(dst[1]).astype(int)
    keep = (du >= 0) & (du < dw) & (dv >= 0) & (dv < dh)
    out = np.zeros((dh, dw), np.float32)
    out[dv[keep], du[keep]] = z[keep]
    return out


@dataclass(frozen=True)
class Draw:
    """One augmentation draw: scale s, rotation (degrees), horizontal flip, colour factors (b, c, s)."""

    scale: float = 1.0
    angle_deg: float = 0.0
    flip: bool = False
    jitter: tuple[float, float, float] = (1.0, 1.0, 1.0)


def draw_augmentation(rng: np.random.Generator, config: AugmentConfig = AugmentConfig()) -> Draw:
    """Draw scale, rotation, flip and colour factors from `rng` (in that order); the identity when disabled."""
    if not config.enabled:
        return Draw()
    s = float(rng.uniform(*config.scale))
    angle = float(rng.uniform(-config.rotation_deg, config.rotation_deg))
    flip = bool(rng.random() < config.flip_p)
    jitter = tuple(float(rng.uniform(1 - r, 1 + r)) for r in (config.brightness, config.contrast, config.saturation))
    return Draw(s, angle, flip, jitter)  # type: ignore[arg-type]


def apply_augmentation(rgb: np.ndarray, gt: np.ndarray, out_size: tuple[int, int], draw: Draw,
                       edges: np.ndarray | None = None, sparse: np.ndarray | None = None) -> Augmented:
    """Apply one draw; `out_size` is (width, height) in pixels."""
    import cv2

    h, w = gt.shape
    s = draw.scale
    m = affine_matrix((w, h), out_size, s, draw.angle_deg, draw.flip)
    warp = lambda a, interp: cv2.warpAffine(a, m, out_size, flags=interp,  # noqa: E731
                                            borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    out_rgb = warp(np.ascontiguousarray(rgb), cv2.INTER_LINEAR)
    if tuple(draw.jitter) != (1.0, 1.0, 1.0):
        out_rgb = colour_jitter(out_rgb, *draw.jitter)
    out_gt = warp(np.ascontiguousarray(gt, np.float32), cv2.INTER_NEAREST) / np.float32(s)
    out_edges = None if edges is None else warp(edges.astype(np.uint8), cv2.INTER_NEAREST).astype(bool)
    out_sparse = None if sparse is None else move_samples(sparse, m, out_size, s)
    return Augmented(out_rgb, out_gt.astype(np.float32), out_edges, out_sparse, s, draw.angle_deg, draw.flip, m)


def augment(rgb: np.ndarray, gt: np.ndarray, out_size: tuple[int, int], rng: np.random.Generator,
            config: AugmentConfig = AugmentConfig(), edges: np.ndarray | None = None,
            sparse: np.ndarray | None = None) -> Augmented:
    """Draw one augmentation from `rng` and apply it; `out_size` is (width, height) in pixels."""
    return apply_augmentation(rgb, gt, out_size, draw_augmentation(rng, config), edges, sparse)
