"""A software renderer for previews: a numpy z-buffer of coloured triangle meshes seen from a turned viewpoint.

Open3D's `OffscreenRenderer` needs EGL or Vulkan, which machines without a GPU lack
("Failed to load vulkan library"), so `preview.png` is drawn here: the meshes are
turned about a vertical axis through their median point (`yaw`, degrees, + = the
camera moves right) and tilted (`pitch`, + = seen from above), projected with a
pinhole camera fitted to the panel, and the vertices and triangle centroids are
splatted as small squares (sized from the projected edge length) into a z-buffer:
about 10x cheaper in numpy than scan-converting every triangle, and alike at preview
size; triangles larger than a splat get a barycentric lattice of samples. Colour is the vertex colour
under a head light (Lambert, 35 % ambient).

`render_meshes(meshes, width, height)` → H×W×3 uint8; `grid_mesh(depth, rgb, intrinsics)`
turns a depth map into a mesh for outputs that have no meshes; `preview_image` lays
out the panels that `depthkit view` and `depthkit run` write.
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from depthkit.camera import Intrinsics, backproject


def _gather(meshes: Iterable[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N×3 vertices, M×3 triangles, N×3 colours in 0..1) of several Open3D meshes, concatenated."""
    verts, tris, cols, base = [], [], [], 0
    for mesh in meshes:
        v = np.asarray(mesh.vertices, dtype=np.float64)
        t = np.asarray(mesh.triangles, dtype=np.int64)
        if v.size == 0 or t.size == 0:
            continue
        c = np.asarray(mesh.vertex_colors, dtype=np.float64) if mesh.has_vertex_colors() else np.full_like(v, 0.7)
        verts.append(v)
        tris.append(t + base)
        cols.append(c)
        base += v.shape[0]
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3))
    return np.concatenate(verts), np.concatenate(tris), np.concatenate(cols)


def turn(points: np.ndarray, yaw: float, pitch: float, pivot: np.ndarray) -> np.ndarray:
    """Camera-frame points (N×3, metres) as seen after moving the camera `yaw` degrees around `pivot` and `pitch` up."""
    a, b = math.radians(yaw), -math.radians(pitch)
    ry = np.array([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]])
    rx = np.array([[1, 0, 0], [0, math.cos(b), math.sin(b)], [0, -math.sin(b), math.cos(b)]])
    return (points - pivot) @ (rx @ ry).T + pivot


def splat(xy: np.ndarray, z: np.ndarray, colors: np.ndarray, size: int, width: int, height: int,
          background: int = 255) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer points (N×2 pixel coordinates, depths N, N×3 colours 0..1) as `size`×`size` squares.

    Returns (H×W×3 uint8 image, H×W depth, inf where empty); the nearest point wins each pixel.
    """
    img = np.full((height, width, 3), background, np.uint8)
    zbuf = np.full(height * width, np.inf)
    front = (z > 0) & np.all(np.isfinite(xy), axis=1)
    xy, z, colors = xy[front], z[front], colors[front]
    if z.size == 0:
        return img, zbuf.reshape(height, width)
    base = np.floor(xy - (size - 1) / 2.0 + 0.5).astype(np.int64)
    off = np.arange(size)
    px = (base[:, 0][:, None, None] + off[None, None, :]).repeat(size, axis=1).reshape(-1)
    py = (base[:, 1][:, None, None] + off[None, :, None]).repeat(size, axis=2).reshape(-1)
    zz = np.repeat(z, size * size)
    idx = np.repeat(np.arange(z.size), size * size)
    ok = (px >= 0) & (px < width) & (py >= 0) & (py < height)
    pix, zz, idx = py[ok] * width + px[ok], zz[ok], idx[ok]
    np.minimum.at(zbuf, pix, zz)
    win = zz == zbuf[pix]                                # the nearest candidate of each pixel
    img.reshape(-1, 3)[pix[win]] = np.clip(colors[idx[win]] * 255.0, 0, 255).astype(np.uint8)
    return img, zbuf.reshape(height, width)


class Scene:
    """Coloured meshes gathered once (vertices N×3 metres, triangles M×3, colours N×3) for several views."""

    def __init__(self, meshes: Iterable[Any]):
        self.verts, self.tris, self.cols = _gather(meshes)
        self.pivot = np.median(self.verts, axis=0) if self.verts.size else np.zeros(3)

    def render(self, width: int = 400, height: int = 300, yaw: float = 35.0, pitch: float = 20.0,
               focal: float | None = None, background: int = 255) -> np.ndarray:
        """H×W×3 uint8 picture from the view turned by `yaw`/`pitch` degrees (see the module docstring).

        The view is fitted to the panel (5 % margin each side); `focal` (pixels, the
        capturing camera's fx) only sets the perspective, default a 60° wide view.
        """
        blank = np.full((height, width, 3), background, np.uint8)
        if self.tris.shape[0] == 0:
            return blank
        v = turn(self.verts, yaw, pitch, self.pivot)
        front = v[:, 2] > 1e-3
        tris = self.tris[front[self.tris].all(1)]
        if tris.shape[0] == 0:
            return blank
        f = focal if focal is not None else 0.5 * width / math.tan(math.radians(30))
        z = np.where(front, v[:, 2], 1.0)
        u, w_ = f * v[:, 0] / z, f * v[:, 1] / z
        lo_u, hi_u, lo_v, hi_v = u[front].min(), u[front].max(), w_[front].min(), w_[front].max()
        s = 0.9 * min(width / max(hi_u - lo_u, 1e-9), height / max(hi_v - lo_v, 1e-9))
        xy = np.stack([(u - (lo_u + hi_u) / 2) * s + width / 2 - 0.5, (w_ - (lo_v + hi_v) / 2) * s + height / 2 - 0.5],
                      axis=1)
        # samples: the vertices and the triangle centroids, shaded by their triangle's Lambert term (head light)
        a, b, c = v[tris[:, 0]], v[tris[:, 1]], v[tris[:, 2]]
        n = np.cross(b - a, c - a)
        centre = (a + b + c) / 3.0
        lam = 0.35 + 0.65 * np.abs(np.einsum("ij,ij->i", n, centre)) / np.maximum(
            np.linalg.norm(n, axis=1) * np.linalg.norm(centre, axis=1), 1e-12)
        vert_shade = np.zeros(v.shape[0])
        np.maximum.at(vert_shade, tris.reshape(-1), np.repeat(lam, 3))
        t2 = xy[tris]                                       # M×3×2
        pa, pb, pc = t2[:, 0], t2[:, 1], t2[:, 2]
        longest = np.maximum(np.maximum(np.abs(pa - pb).sum(1), np.abs(pb - pc).sum(1)), np.abs(pc - pa).sum(1))
        size = int(np.clip(np.ceil(np.median(longest) * 0.5), 1, 4))
        cols = self.cols
        tri_col = (cols[tris[:, 0]] + cols[tris[:, 1]] + cols[tris[:, 2]]) / 3.0
        parts = [(xy[front], v[front, 2], cols[front] * vert_shade[front, None]),
                 ((pa + pb + pc) / 3.0, centre[:, 2], tri_col * lam[:, None])]
        # triangles larger than the splats (coarse or decimated meshes): a barycentric lattice of samples
        steps = np.ceil(longest / (2.0 * size)).astype(np.int64)  # vertex + centroid splats cover up to 2 splats
        big = np.flatnonzero(steps > 1)
        if big.size:
            level = np.minimum(2 ** np.ceil(np.log2(steps[big])).astype(np.int64), 512)
            for k in np.unique(level).tolist():
                sel = big[level == k]
                i, j = np.mgrid[0:k + 1, 0:k + 1]
                keep = (i + j) <= k
                w = np.stack([i[keep], j[keep], k - i[keep] - j[keep]], axis=1).astype(np.float64) / k  # P×3
                parts.append((np.einsum("pk,mkd->mpd", w, t2[sel]).reshape(-1, 2),
                              np.einsum("pk,mk->mp", w, v[tris[sel], 2]).reshape(-1),
                              (np.einsum("pk,mkd->mpd", w, self.cols[tris[sel]]) * lam[sel, None, None])
                               .reshape(-1, 3)))
        img, _ = splat(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                       np.concatenate([p[2] for p in parts]), size, width, height, background)
        return img


def render_meshes(meshes: Iterable[Any], width: int = 400, height: int = 300, yaw: float = 35.0, pitch: float = 20.0,
                  intrinsics: Intrinsics | None = None, background: int = 255) -> np.ndarray:
    """H×W×3 uint8 picture of coloured Open3D meshes (camera frame, metres) from a turned viewpoint (`Scene.render`)."""
    return Scene(meshes).render(width, height, yaw, pitch, None if intrinsics is None else intrinsics.fx, background)


def grid_mesh(depth: np.ndarray, rgb: np.ndarray, intrinsics: Intrinsics, step: int = 2, max_jump: float = 0.05):
    """An Open3D TriangleMesh of a depth map on a `step`-pixel lattice (vertex colours from `rgb`).

    Triangles whose corner depths differ by more than `max_jump` (relative) are left
    out, so depth discontinuities are not bridged.
    """
    import open3d as o3d

    d = np.asarray(depth, np.float64)[::step, ::step]
    h, w = d.shape
    v_idx, u_idx = np.mgrid[0:h, 0:w]
    pts = backproject(d, intrinsics, u_idx * step, v_idx * step).reshape(-1, 3)
    col = np.asarray(rgb, np.float64)[::step, ::step].reshape(-1, 3) / 255.0
    ok = (np.isfinite(d) & (d > 0)).reshape(-1)
    i = (v_idx[:-1, :-1] * w + u_idx[:-1, :-1]).reshape(-1)
    quads = [(i, i + 1, i + w), (i + 1, i + w + 1, i + w)]
    tris = np.concatenate([np.stack(q, axis=1) for q in quads])
    zt = d.reshape(-1)[tris]
    good = ok[tris].all(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        good &= (zt.max(1) / zt.min(1)) < 1.0 + max_jump
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(pts),
                                     o3d.utility.Vector3iVector(tris[good].astype(np.int32)))
    mesh.vertex_colors = o3d.utility.Vector3dVector(col)
    return mesh


#: The default preview: one view turned 30° to the left and 20° down onto the scene.
PREVIEW_VIEWS: tuple[tuple[float, float], ...] = ((-30.0, 20.0),)


def preview_image(meshes: Iterable[Any], intrinsics: Intrinsics | None = None, width: int = 400, height: int = 300,
                  views: tuple[tuple[float, float], ...] = PREVIEW_VIEWS) -> np.ndarray:
    """The meshes from each (yaw, pitch) in `views`, side by side with a 4 px white gutter (one view by default)."""
    scene = Scene(meshes)
    focal = None if intrinsics is None else intrinsics.fx
    panels = [scene.render(width, height, yaw, pitch, focal) for yaw, pitch in views]
    gutter = np.full((height, 4, 3), 255, np.uint8)
    out = [panels[0]]
    for p in panels[1:]:
        out += [gutter, p]
    return np.concatenate(out, axis=1)
