"""Meshes back to depth maps: raycasting (Open3D) and vertex splatting, plus pixel look-ups.

Conventions: depths in metres (z along the optical axis), H×W maps, 0 = no value;
object ids as in `Frame.object_ids` (0 = none / background). Each mesh vertex that came
from a pixel knows it through a (V,) int64 flat pixel index array (`v·W + u`), kept in
`frame.aux["mesh_pixels"]` (for `frame.meshes`) and `frame.aux["deformed_mesh_pixels"]`
(for `frame.meshes_deformed`); `mesh_pixels` recovers it by projection when absent.
"""
from __future__ import annotations

import atexit
from dataclasses import dataclass

import numpy as np

from depthkit.camera import Intrinsics


def mesh_pixels(frame, oid: int, mesh, key: str = "mesh_pixels", reference=None) -> np.ndarray:
    """(V,) int64 flat pixel index of each vertex of `mesh` (object `oid`), −1 where unknown.

    Taken from `frame.aux[key][oid]` when its length matches; otherwise the vertices of
    `reference` (the undeformed mesh, same vertex order) or of `mesh` are projected.
    """
    from depthkit.meshing import cloud_pixel_index

    stored = frame.aux.get(key, {}).get(oid)
    n = len(mesh.vertices)
    if stored is not None and len(stored) == n:
        return np.asarray(stored, dtype=np.int64)
    src = reference if reference is not None and len(reference.vertices) == n else mesh
    return cloud_pixel_index(np.asarray(src.vertices), frame.intrinsics)


def raycast_depth(meshes: dict, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cast one ray per pixel centre into a `RaycastingScene` holding every mesh.

    Returns (H×W float32 z-depth, 0 on a miss; H×W int32 object id hit, 0 on a miss;
    H×W bool hit). Rays use `intrinsics.raycast_intrinsic_matrix()` (Open3D shoots through
    (u+0.5, v+0.5)) with an identity extrinsic, so `t_hit` is the z-depth directly.
    """
    hits = cast_meshes(meshes, intrinsics)
    return hits.depth, hits.ids, hits.hit


@dataclass
class RaycastHits:
    """What one cast of every pixel's ray returned (H×W maps; see `cast_meshes`)."""

    depth: np.ndarray
    ids: np.ndarray
    hit: np.ndarray
    flagged: np.ndarray
    ratio: np.ndarray | None = None


_RAYS: dict = {}
# Emptied before the interpreter tears down: a tensor still alive when Open3D's own memory statistics are
# destroyed was reported as a leak, and the process exited 1 after a successful run (a script calling
# depthkit.complete with the EDNet pipeline did).
atexit.register(_RAYS.clear)


def pixel_rays(intrinsics: Intrinsics):
    """Open3D (H, W, 6) float32 tensor of every pixel centre's ray (identity extrinsic), kept for the last 4 cameras.

    Consecutive frames of a dataset share their camera, so the rays are made once, not per frame.
    """
    import open3d as o3d

    k = intrinsics.raycast_intrinsic_matrix()
    key = (k.tobytes(), intrinsics.width, intrinsics.height)
    rays = _RAYS.get(key)
    if rays is None:
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(k), o3d.core.Tensor(np.eye(4)), intrinsics.width, intrinsics.height)
        while len(_RAYS) >= 4:
            _RAYS.pop(next(iter(_RAYS)))
        _RAYS[key] = rays
    return rays


def cast_meshes(meshes: dict, intrinsics: Intrinsics, vertex_flags: dict | None = None,
                reference: dict | None = None, packed=None) -> RaycastHits:
    """Cast every pixel's ray once into one merged mesh of all `meshes` (triangle → object id by index).

    Returns `RaycastHits`: H×W float32 z-depth (0 on a miss), int32 object id hit (0 on a
    miss), bool hit, bool `flagged` (the hit triangle's first corner is flagged in
    `vertex_flags` {object id: (V,) bool}) and, with `reference` ({object id: the undeformed
    mesh, same vertex order}), `ratio`: H×W float32 barycentric interpolation at the hit of
    the vertices' z / z_reference (0 where the reference is missing or does not match).
    One `RaycastingScene` geometry and one `cast_rays`, single-threaded (the runner
    parallelises across processes). `packed`: `pack_meshes(meshes)` when the caller has it.
    """
    import open3d as o3d

    from depthkit.meshing import pack_meshes

    h, w = intrinsics.height, intrinsics.width
    depth = np.zeros((h, w), dtype=np.float32)
    ids = np.zeros((h, w), dtype=np.int32)
    flagged = np.zeros((h, w), dtype=bool)
    ratio = None if reference is None else np.zeros((h, w), dtype=np.float32)
    packed = pack_meshes(meshes) if packed is None else packed
    if packed.triangles.size == 0:
        return RaycastHits(depth, ids, np.zeros((h, w), dtype=bool), flagged, ratio)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(packed.vertices.astype(np.float32)),
                        o3d.core.Tensor(packed.triangles.astype(np.uint32)))
    ans = scene.cast_rays(pixel_rays(intrinsics), nthreads=1)
    t = ans["t_hit"].numpy().ravel()
    hit = np.isfinite(t) & (t > 0)
    at = np.flatnonzero(hit)  # flat indices of the pixels whose ray hit (row gathers beat 2-D boolean masks)
    depth.ravel()[at] = t[at]
    prim = ans["primitive_ids"].numpy().ravel()[at].astype(np.int64)
    ids.ravel()[at] = packed.ids[packed.triangle_mesh[prim]].astype(np.int32)
    tri = packed.triangles
    if vertex_flags:
        flagged.ravel()[at] = packed.gather(vertex_flags, False, bool)[tri[:, 0]][prim]
    if reference is not None:
        z0 = packed.gather({oid: np.asarray(ref.vertices)[:, 2] for oid, ref in reference.items()
                            if oid in meshes and len(ref.vertices) == len(meshes[oid].vertices)}, 0.0, np.float64)
        z1 = packed.vertices[:, 2]
        r = np.where(z0 > 0, z1 / np.where(z0 > 0, z0, 1.0), 0.0)
        r0, r1, r2 = (r[tri[:, c]][prim] for c in range(3))  # the hit triangle's corner ratios (contiguous)
        uv = ans["primitive_uvs"].numpy().reshape(-1, 2)[at]
        a, b = uv[:, 0].copy(), uv[:, 1].copy()
        assert ratio is not None  # made above when reference is given
        ratio.ravel()[at] = (1 - a - b) * r0 + a * r1 + b * r2
    return RaycastHits(depth, ids, hit.reshape(h, w), flagged, ratio)


def raycast_flagged(meshes: dict, intrinsics: Intrinsics, vertex_flags: dict | None = None,
                    reference: dict | None = None):
    """`raycast_depth` plus an H×W bool map: the ray hit a triangle whose first corner is flagged.

    `vertex_flags` {object id: (V,) bool per vertex of that mesh}; objects absent are unflagged.
    With `reference` ({object id: the undeformed mesh, same vertex order}), the returned
    depth is not the ray's z but the barycentric interpolation, at the hit, of the vertices'
    ratio z_deformed / z_reference (multiply by the prediction to get depth; 0 where the
    reference is missing or does not match, so the caller can use the z instead).
    Returns (depth or ratio, ids, hit, flagged); `cast_meshes` gives all of it from one cast.
    """
    hits = cast_meshes(meshes, intrinsics, vertex_flags, reference)
    return (hits.depth if reference is None else hits.ratio), hits.ids, hits.hit, hits.flagged


def splat_vertices(meshes: dict, pixels: dict, shape: tuple[int, int],
                   vertex_flags: dict | None = None, packed=None,
                   only: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """Depth of each vertex written to its own pixel (the paper's regeneration).

    `pixels[oid]` is the (V,) flat pixel index of each vertex of `meshes[oid]`. Where
    several vertices share a pixel the nearest wins (equal depths: the lower object id).
    Returns (H×W float32 depth, 0 = none; H×W int32 object id, 0 = none), and with
    `vertex_flags` ({object id: (V,) bool}) a third H×W bool map: the winning vertex is flagged.
    `only` (H×W bool): splat just those pixels (the others stay 0); a pixel's winner is the same.
    """
    from depthkit.meshing import pack_meshes

    h, w = shape
    zbuf = np.zeros(h * w, dtype=np.float64)
    ids = np.zeros(h * w, dtype=np.int32)
    flagged = np.zeros(h * w, dtype=bool)
    packed = pack_meshes(meshes) if packed is None else packed
    pix = packed.gather(pixels, -1, np.int64)
    z = packed.vertices[:, 2]
    ok = np.flatnonzero((pix >= 0) & (pix < h * w) & np.isfinite(z) & (z > 0))
    if only is not None:
        ok = ok[np.asarray(only, dtype=bool).ravel()[pix[ok]]]
    if ok.size:
        vm = packed.vertex_mesh[ok]
        order = ok[np.lexsort((vm, z[ok], pix[ok]))]  # by pixel, then depth, then object
        first = np.ones(order.size, dtype=bool)
        first[1:] = pix[order[1:]] != pix[order[:-1]]
        win = order[first]
        zbuf[pix[win]] = z[win]
        ids[pix[win]] = packed.ids[packed.vertex_mesh[win]]
        if vertex_flags:
            flagged[pix[win]] = packed.gather(vertex_flags, False, bool)[win]
    depth = zbuf.astype(np.float32)
    if vertex_flags is None:
        return depth.reshape(h, w), ids.reshape(h, w)
    return depth.reshape(h, w), ids.reshape(h, w), flagged.reshape(h, w)


FALLBACKS = ("vertices", "prediction", "zero")


def deformed_pixels(frame) -> dict:
    """{object id: (V,) flat pixel per vertex} for every mesh of `frame.meshes_deformed`."""
    return {oid: mesh_pixels(frame, oid, m, key="deformed_mesh_pixels", reference=frame.meshes.get(oid))
            for oid, m in frame.meshes_deformed.items()}


def nearest_own(points: np.ndarray, point_group: np.ndarray, query: np.ndarray, query_group: np.ndarray,
                radius: float) -> tuple[np.ndarray, np.ndarray]:
    """For each query (pixels), the nearest point of its own group within `radius` px (one k-d tree for all).

    `points` N×2 and `query` Q×2 pixel coordinates, `point_group` (N,) / `query_group` (Q,)
    ints (e.g. mesh index). Equidistant points: the lowest point index (within 3 px a pixel
    lattice has at most 8 points at one distance, so the 8 nearest are asked for). Returns ((Q,) point index,
    (Q,) bool found).
    """
    from scipy.spatial import cKDTree

    q = len(query)
    if len(points) == 0 or q == 0:
        return np.zeros(q, dtype=np.int64), np.zeros(q, dtype=bool)
    points, query = np.asarray(points), np.asarray(query)
    if radius <= 16 and np.issubdtype(points.dtype, np.integer) and np.issubdtype(query.dtype, np.integer):
        # pixel lattices: a compiled search of the pixels within `radius` (the same answer as the tree below)
        from depthkit.kernels import nearest_on_lattice

        lo = np.minimum(points.min(0), query.min(0))
        hi = np.maximum(points.max(0), query.max(0)) - lo + 1
        p, qq = (points - lo).astype(np.int64), (query - lo).astype(np.int64)
        j = nearest_on_lattice(p[:, 0].copy(), p[:, 1].copy(), np.asarray(point_group, np.int64),
                               qq[:, 0].copy(), qq[:, 1].copy(), np.asarray(query_group, np.int64), float(radius),
                               int(hi[0]), int(hi[1]))
        if not (j.size and j[0] == -2):
            return np.maximum(j, 0), j >= 0
    apart = 2.0 * radius + 2.0  # groups this far apart in a third coordinate never meet within `radius`
    tree = cKDTree(np.column_stack([np.asarray(points, np.float64), np.asarray(point_group, np.float64) * apart]))
    k = min(8, len(points))
    d, j = tree.query(np.column_stack([np.asarray(query, np.float64), np.asarray(query_group, np.float64) * apart]),
                      k=k, distance_upper_bound=radius * (1 + 1e-9) + 1e-9)
    d, j = d.reshape(q, k), j.reshape(q, k)
    found = np.isfinite(d[:, 0]) & (d[:, 0] <= radius)
    tie = np.isfinite(d) & (d <= d[:, :1] * (1 + 1e-12) + 1e-12)
    best = np.where(tie, j, np.iinfo(np.int64).max).min(axis=1)
    return np.where(found, best, 0), found


def nearest_own_pixels(points: np.ndarray, point_group: np.ndarray, query: np.ndarray, query_group: np.ndarray,
                       radius: float, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """`nearest_own` for (N,) / (Q,) flat pixel indices (v·W + u) of an H×W frame: the same answer.

    The compiled lattice search gets the frame's columns and rows directly (no coordinate stacks or
    bounds); indices outside the frame go to `nearest_own`, which takes any coordinates.
    """
    h, w = shape
    points, query = np.asarray(points, dtype=np.int64), np.asarray(query, dtype=np.int64)
    inside = all(a.size == 0 or (int(a.min()) >= 0 and int(a.max()) < h * w) for a in (points, query))
    if len(points) and len(query) and radius <= 16 and inside:  # the compiled search indexes the frame's pixels
        from depthkit.kernels import nearest_on_lattice

        j = nearest_on_lattice(points % w, points // w, np.asarray(point_group, np.int64), query % w, query // w,
                               np.asarray(query_group, np.int64), float(radius), int(w), int(h))
        if not (j.size and j[0] == -2):
            return np.maximum(j, 0), j >= 0
    return nearest_own(np.stack([points % w, points // w], axis=1), point_group,
                       np.stack([query % w, query // w], axis=1), query_group, radius)


def nearest_vertex_fill(frame, missing: np.ndarray, kept: dict | None, radius: float = 3.0, packed=None):
    """Depth for `missing` pixels from the nearest deformed vertex of the object that owns the pixel.

    Each missing pixel owned by object o (`frame.aux["object_map"]`) takes depth_pred ×
    (z_deformed / z_input) of o's nearest vertex within `radius` px: on a coarse lattice or
    a mask border the pixel gets its own object's correction, not a neighbour's; on the
    vertex's own pixel that is the vertex's depth exactly. Needs `frame.meshes` (same vertex
    order as `meshes_deformed`) and depth_pred; returns None without them, else (H×W
    depth, 0 where none; H×W int32 object id; H×W bool "that vertex is in `kept`").
    Equidistant vertices: the first in mesh order (`nearest_own`).
    """
    from depthkit.meshing import pack_meshes

    owner = frame.aux.get("object_map")
    if owner is None or frame.depth_pred is None or np.shape(owner) != missing.shape:
        return None
    h, w = missing.shape
    owner = np.asarray(owner).ravel()
    pred = np.asarray(frame.depth_pred, dtype=np.float64).ravel()
    want = np.flatnonzero(missing.ravel() & (owner >= 0) & (pred > 0))
    depth = np.zeros(h * w)
    ids = np.zeros(h * w, dtype=np.int32)
    flagged = np.zeros(h * w, dtype=bool)
    packed = pack_meshes(frame.meshes_deformed) if packed is None else packed
    if want.size == 0 or packed.ids.size == 0:
        return depth.reshape(h, w).astype(np.float32), ids.reshape(h, w), flagged.reshape(h, w)
    refs = {oid: np.asarray(frame.meshes[oid].vertices)[:, 2] for oid, m in frame.meshes_deformed.items()
            if oid in frame.meshes and len(frame.meshes[oid].vertices) == len(m.vertices)}
    pix = packed.gather(deformed_pixels(frame), -1, np.int64)
    z0 = packed.gather(refs, 0.0, np.float64)
    z1 = packed.vertices[:, 2]
    with np.errstate(invalid="ignore"):
        ok = np.flatnonzero((pix >= 0) & (z0 > 0) & (z1 > 0) & np.isfinite(z1))
    if ok.size == 0:
        return depth.reshape(h, w).astype(np.float32), ids.reshape(h, w), flagged.reshape(h, w)
    m = np.clip(np.searchsorted(packed.ids, owner[want]), 0, packed.ids.size - 1)
    mine = (packed.ids[m] == owner[want]) & np.isin(packed.ids[m], np.fromiter(refs, np.int64, len(refs)))
    want, m = want[mine], m[mine]
    if want.size == 0:
        return depth.reshape(h, w).astype(np.float32), ids.reshape(h, w), flagged.reshape(h, w)
    j, near = nearest_own_pixels(pix[ok], packed.vertex_mesh[ok], want, m, radius, (h, w))
    q, j = want[near], ok[j[near]]
    depth[q] = pred[q] * z1[j] / z0[j]
    ids[q] = packed.ids[packed.vertex_mesh[j]]
    if kept:
        flagged[q] = packed.gather(kept, False, bool)[j]
    return depth.reshape(h, w).astype(np.float32), ids.reshape(h, w), flagged.reshape(h, w)


def kept_vertices(frame) -> dict | None:
    """The deform stage's `frame.aux["kept_vertices"]` when it also left a `correction_ratio`, else None."""
    kept = frame.aux.get("kept_vertices")
    ratio = frame.aux.get("correction_ratio")
    if not kept or ratio is None or np.shape(ratio) != tuple(frame.shape):
        return None
    return kept


def fill_missing(frame, depth: np.ndarray, ids: np.ndarray, have: np.ndarray, mode: str,
                 splat: tuple[np.ndarray, ...] | None = None, flagged: np.ndarray | None = None,
                 packed=None) -> dict:
    """Fill pixels where `have` is False, in place, and correct the pixels drawn from kept vertices.

    "vertices": the correction of the nearest vertex of the pixel's own object
    (`nearest_vertex_fill`), else the depth of the deformed vertex at that pixel, else depth_pred × the
    deform stage's `frame.aux["correction_ratio"]` (H×W, when it left one), else depth_pred;
    "prediction": depth_pred as is (the paper's fallback); "zero": 0. Without depth_pred,
    what is left stays 0. `flagged` (H×W bool) marks covered pixels drawn from vertices the
    deform stage kept as they were (`frame.aux["kept_vertices"]`, written by `deform.smd`
    with `sampleless` field/gmd): their depth is multiplied by the correction ratio, in every
    mode. Returns pixel counts.
    """
    counts = {"pixels": int(have.size), "covered": int(have.sum())}
    missing = ~have
    ratio = frame.aux.get("correction_ratio") if mode == "vertices" else None
    ratio = ratio if ratio is not None and np.shape(ratio) == depth.shape else None
    kept = kept_vertices(frame)
    corrected = np.zeros(depth.shape, dtype=bool) if flagged is None else flagged & have
    if mode == "vertices":
        owner = frame.aux.get("object_map")
        if owner is not None and np.shape(owner) == depth.shape:
            # a ray that hit another object's mesh (a coarse lattice's border triangles reach over
            # a neighbour's strip): the pixel takes its own object's correction when it can
            wrong = have & (owner >= 0) & (ids != owner)
            missing |= wrong
            corrected &= ~wrong
        if packed is None:
            from depthkit.meshing import pack_meshes

            packed = pack_meshes(frame.meshes_deformed)
        near = nearest_vertex_fill(frame, missing, kept, packed=packed)
        if near is not None:
            use = missing & (near[0] > 0)
            depth[use] = near[0][use]
            ids[use] = near[1][use]
            corrected |= use & near[2]
            counts["from_own_vertex"] = int(use.sum())
            missing &= ~use
        missing &= ~have  # re-filled hits that found no own vertex keep their hit
        if splat is None:
            splat = splat_vertices(frame.meshes_deformed, deformed_pixels(frame), frame.shape, kept, packed=packed,
                                   only=missing)  # only the pixels still missing read it
        sdepth, sids = splat[0], splat[1]
        use = missing & (sdepth > 0)
        depth[use] = sdepth[use]
        ids[use] = sids[use]
        if len(splat) > 2:
            corrected |= use & splat[2]
        counts["from_vertices"] = int(use.sum())
        missing &= ~use
    if ratio is not None and kept is not None:
        _ratio_at(ratio, corrected | missing)  # a lazy field computes both sets below in one pass
    if kept is not None and corrected.any():
        r = _ratio_at(frame.aux["correction_ratio"], corrected).astype(np.float64)
        depth[corrected] = (depth[corrected] * r).astype(depth.dtype)
        counts["kept_vertices_corrected"] = int(corrected.sum())
    if mode in ("vertices", "prediction") and frame.depth_pred is not None:
        if ratio is not None:
            depth[missing] = frame.depth_pred[missing] * _ratio_at(ratio, missing)
            counts["from_corrected_prediction"] = int(np.count_nonzero(missing & (frame.depth_pred > 0)))
        else:
            depth[missing] = frame.depth_pred[missing]
            counts["from_prediction"] = int(np.count_nonzero(missing & (frame.depth_pred > 0)))
    else:
        depth[missing] = 0.0
    counts["empty"] = int(np.count_nonzero(depth <= 0))
    return counts


def _ratio_at(ratio, mask: np.ndarray) -> np.ndarray:
    """The deform stage's correction ratio (H×W array or lazy `RatioField`) at the pixels of the H×W bool `mask`."""
    from depthkit.deformation import field_values

    return field_values(ratio, np.flatnonzero(mask.ravel()))


def store_depth(frame, depth: np.ndarray, ids: np.ndarray, have: np.ndarray, mode: str,
                splat: tuple[np.ndarray, ...] | None = None, flagged: np.ndarray | None = None,
                packed=None) -> None:
    """Fill the pixels `have` leaves out (`fill_missing`), then write `depth`, `object_ids` and the log.

    `packed`: `depthkit.meshing.pack_meshes(frame.meshes_deformed)` when the caller has it.
    """
    counts = fill_missing(frame, depth, ids, have, mode, splat, flagged, packed)
    frame.depth = depth
    frame.object_ids = ids
    frame.log["rasterize"] = counts
