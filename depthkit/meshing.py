"""Triangulating per-object depth: image-lattice and Delaunay triangles, Open3D meshes.

Vocabulary: an *object map* is an H×W int array holding, per pixel, the id of the
object whose mesh gets a vertex there, or -1 for "no vertex" (no object or invalid
depth). Vertices are the back-projections of pixel centres (see
`depthkit.camera.backproject`); a mesh is described in numpy as

- `pixels`: V-long int64 flat pixel indices (row-major, `v * W + u`), one per vertex;
- `triangles`: T×3 int64 indices into `pixels`.

Every triangle built here joins three distinct pixels of one object, so (with
positive depth, the rays being linearly independent) no triangle is degenerate,
and only referenced pixels become vertices: the meshes are clean by construction,
which Open3D's ARAP solver needs ("Failed to build solver" otherwise).
Triangles are wound so that their normals face the camera (−z).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from depthkit.kernels import stable_order


@dataclass
class MeshArrays:
    """One object's mesh as arrays: vertex pixels (V,) int64 and triangles (T, 3) int64."""

    pixels: np.ndarray
    triangles: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(self.pixels.size)


@dataclass
class PackedMeshes:
    """Many meshes as one set of arrays (ids ascending, each mesh's vertices and triangles in a run).

    `ids` (M,) int64 object ids; `vstart`/`tstart` (M+1,) int64 offsets of each mesh's first
    vertex / triangle; `vertices` V×3 float64 metres; `triangles` T×3 int64 indices into
    `vertices` (global). Mesh m owns vertices vstart[m]:vstart[m+1].
    """

    ids: np.ndarray
    vstart: np.ndarray
    tstart: np.ndarray
    vertices: np.ndarray
    triangles: np.ndarray

    @cached_property
    def vertex_mesh(self) -> np.ndarray:
        """(V,) int64 mesh index (into `ids`) of every vertex."""
        return np.repeat(np.arange(self.ids.size), np.diff(self.vstart))

    @cached_property
    def triangle_mesh(self) -> np.ndarray:
        """(T,) int64 mesh index (into `ids`) of every triangle."""
        return np.repeat(np.arange(self.ids.size), np.diff(self.tstart))

    def gather(self, values: dict | None, default, dtype) -> np.ndarray:
        """(V,) array of per-vertex `values` ({object id: (V_m,) array}); meshes absent or of another length:
        default."""
        out = np.full(int(self.vstart[-1]), default, dtype=dtype)
        for m, oid in enumerate(self.ids.tolist()):
            val = None if values is None else values.get(oid)
            a, b = int(self.vstart[m]), int(self.vstart[m + 1])
            if val is not None and len(val) == b - a:
                out[a:b] = np.asarray(val)
        return out

    def split(self, values: np.ndarray) -> dict:
        """{object id: the run of the (V, ...) per-vertex `values` that belongs to that mesh}."""
        return {oid: values[int(self.vstart[m]):int(self.vstart[m + 1])] for m, oid in enumerate(self.ids.tolist())}


def pack_meshes(meshes: dict) -> PackedMeshes:
    """`PackedMeshes` of {object id: Open3D TriangleMesh} (ids in ascending order)."""
    ids = np.array(sorted(meshes), dtype=np.int64)
    verts = [np.asarray(meshes[oid].vertices, dtype=np.float64).reshape(-1, 3) for oid in ids.tolist()]
    tris = [np.asarray(meshes[oid].triangles, dtype=np.int64).reshape(-1, 3) for oid in ids.tolist()]
    vstart = np.zeros(ids.size + 1, dtype=np.int64)
    tstart = np.zeros(ids.size + 1, dtype=np.int64)
    vstart[1:] = np.cumsum([len(v) for v in verts])
    tstart[1:] = np.cumsum([len(t) for t in tris])
    vertices = np.concatenate(verts) if verts else np.zeros((0, 3))
    triangles = (np.concatenate([t + vstart[m] for m, t in enumerate(tris)]) if tris
                 else np.zeros((0, 3), dtype=np.int64))
    return PackedMeshes(ids, vstart, tstart, vertices, triangles)


def _orient(tri: np.ndarray, width: int) -> np.ndarray:
    """Swap two corners where needed so that every triangle faces the camera (−z normal)."""
    u = tri % width
    v = tri // width
    cross = (u[:, 1] - u[:, 0]) * (v[:, 2] - v[:, 0]) - (v[:, 1] - v[:, 0]) * (u[:, 2] - u[:, 0])
    flip = cross > 0
    tri = tri.copy()
    tri[flip, 1], tri[flip, 2] = tri[flip, 2], tri[flip, 1].copy()
    return tri


def _jump_ok(tri: np.ndarray, depth_flat: np.ndarray, max_jump: float) -> np.ndarray:
    """Boolean per triangle: max/min corner depth ≤ 1 + max_jump (always True when max_jump ≤ 0)."""
    if max_jump <= 0 or tri.size == 0:
        return np.ones(len(tri), dtype=bool)
    z = depth_flat[tri]
    return z.max(axis=1) <= (1.0 + max_jump) * z.min(axis=1)


def _split_by_object(tri: np.ndarray, owner: np.ndarray) -> dict[int, MeshArrays]:
    """Group global-pixel triangles by owning object and re-index them locally.

    Each object's vertices are its triangles' pixels in ascending order. When every pixel
    belongs to one object only (grid and Delaunay meshes) that takes one pass over the
    triangles and a sort of the vertices; pixels shared by objects (`cut_by_labels`) take
    one `np.unique` per object.
    """
    out: dict[int, MeshArrays] = {}
    if tri.size == 0:
        return out
    order = stable_order(owner)
    tri, owner = tri[order], owner[order]
    ids, starts = np.unique(owner, return_index=True)
    flat = tri.ravel()
    corner_owner = np.repeat(owner, 3)
    n = int(flat.max()) + 1
    pix_owner = np.full(n, -1, dtype=np.int64)
    pix_owner[flat] = corner_owner
    if np.array_equal(pix_owner[flat], corner_owner):
        vp = np.flatnonzero(pix_owner >= 0)
        vp = vp[stable_order(pix_owner[vp])]  # by object, ascending pixel within each
        vstart = np.searchsorted(pix_owner[vp], ids)
        lut = np.zeros(n, dtype=np.int64)
        lut[vp] = np.arange(vp.size) - np.repeat(vstart, np.diff(np.append(vstart, vp.size)))
        local = lut[tri]
        vb, tb = np.append(vstart, vp.size), np.append(starts, len(tri))
        for m, oid in enumerate(ids.tolist()):
            out[int(oid)] = MeshArrays(vp[vb[m]:vb[m + 1]].astype(np.int64), local[tb[m]:tb[m + 1]])
        return out
    for oid, part in zip(ids.tolist(), np.split(tri, starts[1:]), strict=True):
        pixels, local = np.unique(part.ravel(), return_inverse=True)
        out[int(oid)] = MeshArrays(pixels.astype(np.int64), local.reshape(-1, 3).astype(np.int64))
    return out


def grid_triangles(objects: np.ndarray, depth: np.ndarray, max_jump: float = 0.0,
                   step: int = 1) -> dict[int, MeshArrays]:
    """Image-lattice triangulation of every object of `objects` (H×W ids, −1 = no vertex) at once.

    With `step` > 1 the lattice keeps every `step`-th pixel in u and v (rows and columns
    0, step, 2·step, ...): about step² times fewer vertices; a strip of up to step − 1
    pixels along each mask border is then left without triangles.

    Each 2×2 pixel block whose four pixels belong to one object gives two triangles
    (split along the diagonal with the smaller depth difference); a block with exactly
    three pixels of one object gives one triangle. With `max_jump` > 0, triangles whose
    corner depths differ by more than that fraction (max/min − 1) are dropped.
    Returns {object id: MeshArrays}; objects without any triangle are absent.

    >>> m = grid_triangles(np.zeros((2, 3), int), np.ones((2, 3)))
    >>> m[0].n_vertices, len(m[0].triangles)
    (6, 4)
    """
    objects = np.asarray(objects)
    if step > 1:
        h, w = objects.shape
        tri, owner = _lattice_triangles(objects[::step, ::step], np.asarray(depth)[::step, ::step], max_jump)
        wc = (w + step - 1) // step
        # coarse pixel index -> full-frame pixel index (increasing, so each mesh's vertex order is kept)
        return _split_by_object((tri // wc) * (step * w) + (tri % wc) * step, owner)
    return _split_by_object(*_lattice_triangles(objects, depth, max_jump))


def _lattice_triangles(objects: np.ndarray, depth: np.ndarray, max_jump: float) -> tuple[np.ndarray, np.ndarray]:
    """`grid_triangles` at step 1 before the split: (T×3 int64 flat pixel triangles facing the camera, (T,) owner)."""
    h, w = objects.shape
    if h < 2 or w < 2:
        return np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)
    z = np.asarray(depth, dtype=np.float64).ravel()
    idx = np.arange(h * w, dtype=np.int64).reshape(h, w)
    a, b, c, d = objects[:-1, :-1], objects[:-1, 1:], objects[1:, :-1], objects[1:, 1:]
    ia, ib, ic, id_ = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    tris, owners = [], []

    full = (a >= 0) & (a == b) & (a == c) & (a == d)
    if full.any():
        pa, pb, pc, pd = ia[full], ib[full], ic[full], id_[full]
        use_ad = np.abs(z[pa] - z[pd]) <= np.abs(z[pb] - z[pc])
        # corners listed so that the normal faces the camera (−z): u right, v down, counter-clockwise in the image
        t1 = np.where(use_ad[:, None], np.stack([pa, pd, pb], 1), np.stack([pa, pc, pb], 1))
        t2 = np.where(use_ad[:, None], np.stack([pa, pc, pd], 1), np.stack([pb, pc, pd], 1))
        tris += [t1, t2]
        owners += [a[full], a[full]]
    # exactly three of the four corners in one object: one triangle (the odd corner left out)
    for keep, odd, corners in (
        ((b, c, d), a, (ib, ic, id_)),
        ((a, c, d), b, (ia, ic, id_)),
        ((a, b, d), c, (ia, id_, ib)),
        ((a, b, c), d, (ia, ic, ib)),
    ):
        k0, k1, k2 = keep
        sel = (k0 >= 0) & (k0 == k1) & (k0 == k2) & (odd != k0)
        if sel.any():
            tris.append(np.stack([corners[0][sel], corners[1][sel], corners[2][sel]], 1))
            owners.append(k0[sel])
    if not tris:
        return np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)
    tri = np.concatenate(tris).astype(np.int64)
    owner = np.concatenate(owners)
    ok = _jump_ok(tri, z, max_jump)
    return tri[ok], owner[ok]  # already facing the camera: no `_orient` pass


def delaunay_triangles(objects: np.ndarray, depth: np.ndarray, max_edge: float = 1.5,
                       max_jump: float = 0.0) -> dict[int, MeshArrays]:
    """Delaunay triangulation (scipy) of each object's pixel coordinates, as in the paper.

    Triangles are dropped when a 2-D edge is longer than `max_edge` pixels (they span
    holes or concavities of the mask), when their centroid's pixel is not in the
    object, when their depths jump by more than `max_jump` (fraction, ≤ 0 = off) or
    when they have (numerically) zero area. Objects with fewer than three pixels or
    collinear pixels get no triangles. Returns {object id: MeshArrays}.
    """
    from scipy.spatial import Delaunay, QhullError

    objects = np.asarray(objects)
    h, w = objects.shape
    z = np.asarray(depth, dtype=np.float64).ravel()
    flat = objects.ravel()
    valid = np.flatnonzero(flat >= 0)
    if valid.size == 0:  # no pixel of any object (np.split would give one empty run for no id)
        return {}
    order = np.argsort(flat[valid], kind="stable")
    valid = valid[order]
    ids, starts = np.unique(flat[valid], return_index=True)
    tris, owners = [], []
    for oid, pix in zip(ids.tolist(), np.split(valid, starts[1:]), strict=True):
        if pix.size < 3:
            continue
        pts = np.stack([pix % w, pix // w], axis=1).astype(np.float64)
        if np.ptp(pts[:, 0]) == 0 or np.ptp(pts[:, 1]) == 0:
            continue
        try:
            simplices = Delaunay(pts).simplices
        except (QhullError, ValueError):
            continue
        p = pts[simplices]  # T×3×2
        edges = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]], axis=1)
        longest = np.sqrt((edges**2).sum(-1)).max(axis=1)
        area2 = np.abs(edges[:, 0, 0] * edges[:, 2, 1] - edges[:, 0, 1] * edges[:, 2, 0])
        cen = np.rint(p.mean(axis=1)).astype(np.int64)
        inside = flat[cen[:, 1] * w + cen[:, 0]] == oid
        tri = pix[simplices]
        ok = (longest <= max_edge + 1e-9) & inside & (area2 > 1e-9) & _jump_ok(tri, z, max_jump)
        if ok.any():
            tris.append(tri[ok])
            owners.append(np.full(int(ok.sum()), oid))
    if not tris:
        return {}
    return _split_by_object(_orient(np.concatenate(tris).astype(np.int64), w), np.concatenate(owners))


def object_map(labels: np.ndarray | None, depth: np.ndarray, background: bool = True) -> np.ndarray:
    """H×W int64 object map: the label where depth > 0, −1 elsewhere.

    Label 0 pixels (no object) map to object 0 when `background` is True, else −1.
    With `labels` None the whole frame is object 0 (whatever `background` says).
    """
    depth = np.asarray(depth)
    lab = np.zeros(depth.shape, dtype=np.int64) if labels is None else np.asarray(labels, dtype=np.int64)
    out = np.where(depth > 0, lab, -1)
    if not background and labels is not None:
        out[lab == 0] = -1
    return out


def to_open3d_mesh(points: np.ndarray, triangles: np.ndarray, colors: np.ndarray | None = None):
    """`open3d.geometry.TriangleMesh` from V×3 points (metres), T×3 triangles, V×3 colours in [0, 1]."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh()
    mesh.vertices = o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64))
    mesh.triangles = o3d.utility.Vector3iVector(np.ascontiguousarray(triangles, dtype=np.int32))
    if colors is not None:
        mesh.vertex_colors = o3d.utility.Vector3dVector(np.ascontiguousarray(colors, dtype=np.float64))
    return mesh


def copy_mesh(mesh):
    """A deep copy of an Open3D TriangleMesh."""
    import open3d as o3d

    return o3d.geometry.TriangleMesh(mesh)


def cloud_pixel_index(points: np.ndarray, intrinsics) -> np.ndarray:
    """Flat pixel index (v·W + u) of each N×3 camera-frame point, −1 when it projects outside the image."""
    from depthkit.camera import project

    u, v, z = project(points, intrinsics)
    with np.errstate(invalid="ignore"):
        ui, vi = np.rint(u), np.rint(v)
        ok = (z > 0) & (ui >= 0) & (ui < intrinsics.width) & (vi >= 0) & (vi < intrinsics.height)
    out = np.full(len(z), -1, dtype=np.int64)
    out[ok] = vi[ok].astype(np.int64) * intrinsics.width + ui[ok].astype(np.int64)
    return out


def triangulate_clouds(clouds: dict, cloud_pixels: dict | None, intrinsics, method: str = "grid",
                       max_jump: float = 0.0, max_edge: float = 1.5, step: int = 1) -> tuple[dict, dict]:
    """Per-object Open3D meshes from per-object point clouds on the image lattice.

    `cloud_pixels` gives each cloud point's flat pixel index (as `project.pinhole` writes
    it); for a cloud without it, points are projected with `intrinsics` (a pixel claimed
    twice keeps the first point). `method` is "grid" (`grid_triangles`) or "delaunay"
    (`delaunay_triangles`); `step` is the grid's lattice spacing in pixels. Returns ({object id:
    TriangleMesh with the clouds' colours},
    {object id: (V,) int64 flat pixel index per vertex}); objects whose points make no
    triangle (one-pixel objects, lines) get no mesh.
    """
    h, w = intrinsics.height, intrinsics.width
    owner = np.full(h * w, -1, dtype=np.int64)
    point_of = np.full(h * w, -1, dtype=np.int64)
    depth = np.zeros(h * w, dtype=np.float64)
    points = {oid: np.asarray(cloud.points) for oid, cloud in clouds.items()}
    colors = {oid: np.asarray(cloud.colors) if cloud.has_colors() else None for oid, cloud in clouds.items()}
    if not _fill_lattice_maps(points, cloud_pixels, owner, point_of, depth):
        _fill_lattice_maps_per_cloud(points, cloud_pixels, intrinsics, owner, point_of, depth)
    objects = owner.reshape(h, w)
    z = depth.reshape(h, w)
    if method == "grid":
        arrays = grid_triangles(objects, z, max_jump=max_jump, step=step)
    elif method == "delaunay":
        arrays = delaunay_triangles(objects, z, max_edge=max_edge, max_jump=max_jump)
    else:
        raise ValueError(f"unknown triangulation method {method!r}")
    meshes, mesh_pixels = {}, {}
    for oid, arr in arrays.items():
        sel = point_of[arr.pixels]
        col = None if (c := colors[oid]) is None else c[sel]
        meshes[oid] = to_open3d_mesh(points[oid][sel], arr.triangles, col)
        mesh_pixels[oid] = arr.pixels
    return meshes, mesh_pixels


def _fill_lattice_maps(points: dict, cloud_pixels: dict | None, owner: np.ndarray, point_of: np.ndarray,
                       depth: np.ndarray) -> bool:
    """All clouds at once, when every point has its own pixel (as `project.pinhole` writes them); else False.

    Fills the flat (H·W,) maps `owner` (object id), `point_of` (index in its cloud) and `depth` (z, metres)
    in place, as `_fill_lattice_maps_per_cloud` would: each pixel valid, claimed once, every cloud's pixels
    ascending and every point in front of the camera and finite.
    """
    if cloud_pixels is None or not points:
        return False
    pix_list = [cloud_pixels.get(oid) for oid in points]
    if any(p is None or len(p) != len(pts) for p, pts in zip(pix_list, points.values(), strict=True)):
        return False
    pix = np.concatenate([np.asarray(p, dtype=np.int64) for p in pix_list])
    pts = np.concatenate([pts.reshape(-1, 3) for pts in points.values()]) if pix.size else np.zeros((0, 3))
    if pix.size == 0:
        return True
    counts = np.array([len(p) for p in pix_list if p is not None], dtype=np.int64)  # none is None (checked above)
    first = np.zeros(pix.size, dtype=bool)
    first[np.cumsum(counts)[:-1][counts[1:] > 0]] = True  # each cloud's first point (after the first cloud)
    rising = np.ones(pix.size, dtype=bool)
    rising[1:] = (pix[1:] > pix[:-1]) | first[1:]
    with np.errstate(invalid="ignore"):
        valid = (pix.min() >= 0 and pix.max() < owner.size and bool(np.isfinite(pts).all())
                 and bool((pts[:, 2] > 0).all()))
    if not (valid and rising.all()) or np.bincount(pix, minlength=owner.size).max() > 1:
        return False
    owner[pix] = np.repeat(np.fromiter(points, dtype=np.int64, count=len(points)), counts)
    point_of[pix] = np.arange(pix.size) - np.repeat(np.cumsum(counts) - counts, counts)
    depth[pix] = pts[:, 2]
    return True


def _fill_lattice_maps_per_cloud(points: dict, cloud_pixels: dict | None, intrinsics, owner: np.ndarray,
                                 point_of: np.ndarray, depth: np.ndarray) -> None:
    """`_fill_lattice_maps` cloud by cloud: points projected where their pixels are not given, a pixel claimed
    twice within a cloud keeps the first point, later clouds overwrite earlier ones."""
    for oid, pts in points.items():
        pix = None if cloud_pixels is None else cloud_pixels.get(oid)
        if pix is None or len(pix) != len(pts):
            pix = cloud_pixel_index(pts, intrinsics)
        pix = np.asarray(pix, dtype=np.int64)
        idx = np.arange(len(pts))
        ok = (pix >= 0) & (pts[:, 2] > 0) & np.isfinite(pts).all(axis=1)
        if not ok.all():
            pix, idx = pix[ok], idx[ok]
        if pix.size > 1 and not np.all(pix[1:] > pix[:-1]):  # project.pinhole's pixels are unique and ascending
            pix, first = np.unique(pix, return_index=True)
            idx = idx[first]
        owner[pix] = oid
        point_of[pix] = idx
        depth[pix] = pts[idx, 2]


def store_meshes(frame, meshes: dict, mesh_pixels: dict, method: str) -> None:
    """Write triangulated meshes, their vertex pixels and a log entry to the frame."""
    frame.meshes = meshes
    frame.aux["mesh_pixels"] = mesh_pixels
    points = sum(len(c.points) for c in frame.clouds.values())
    frame.log["triangulate"] = {
        "method": method,
        "objects": len(frame.clouds),
        "meshes": len(meshes),
        "vertices": int(sum(len(p) for p in mesh_pixels.values())),
        "points_without_vertex": int(points - sum(len(p) for p in mesh_pixels.values())),
        "triangles": int(sum(len(m.triangles) for m in meshes.values())),
    }
    if frame.clouds and not any(len(m.triangles) for m in meshes.values()):
        import logging

        h, w = frame.shape
        logging.getLogger("depthkit").warning(
            "%s: triangulate.%s made no triangle for any of the %d object(s) of this %dx%d frame (a frame shrunk "
            "too far by --max-side, or a lattice step too coarse for its objects); the outputs have no meshes",
            frame.name, method, len(frame.clouds), w, h)


def cut_by_labels(arrays: MeshArrays, labels: np.ndarray | None) -> dict[int, MeshArrays]:
    """Split one whole-frame mesh into per-object pieces that together hold every triangle.

    A triangle goes to the object (label, 0 = background) that at least two of its corners
    belong to, else to its first corner's; shared boundary vertices appear in each piece
    that uses them. Without `labels` the whole mesh is object 0.
    """
    if labels is None:
        return {0: arrays}
    lab = np.asarray(labels, dtype=np.int64).ravel()
    corner = lab[arrays.pixels[arrays.triangles]]  # T×3
    owner = np.where(corner[:, 1] == corner[:, 2], corner[:, 1], corner[:, 0])
    return _split_by_object(arrays.pixels[arrays.triangles], owner)
