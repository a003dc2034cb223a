"""Meshes back to depth maps: raycasting (Open3D) and vertex splatting, plus pixel look-ups.

Conventions: depths in metres (z along the optical axis), H×W maps, 0 = no value;
object ids as in `Frame.object_ids` (0 = none / background). Each mesh vertex that came
from a pixel knows it through a (V,) int64 flat pixel index array (`v·W + u`), kept in
`frame.aux["mesh_pixels"]` (for `frame.meshes`) and `frame.aux["deformed_mesh_pixels"]`
(for `frame.meshes_deformed`); `mesh_pixels` recovers it by projection when absent.
"""
from __future__ import annotations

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
    depth, ids, hit, _ = raycast_flagged(meshes, intrinsics)
    return depth, ids, hit


def raycast_flagged(meshes: dict, intrinsics: Intrinsics, vertex_flags: dict | None = None,
                    reference: dict | None = None):
    """`raycast_depth` plus an H×W bool map: the ray hit a triangle whose first corner is flagged.

    `vertex_flags` {object id: (V,) bool per vertex of that mesh}; objects absent are unflagged.
    With `reference` ({object id: the undeformed mesh, same vertex order}), the returned
    depth is not the ray's z but the barycentric interpolation, at the hit, of the vertices'
    ratio z_deformed / z_reference (multiply by the prediction to get depth; 0 where the
    reference is missing or does not match, so the caller can use the z instead).
    Returns (depth or ratio, ids, hit, flagged).
    """
    import open3d as o3d

    h, w = intrinsics.height, intrinsics.width
    depth = np.zeros((h, w), dtype=np.float32)
    ids = np.zeros((h, w), dtype=np.int32)
    flagged = np.zeros((h, w), dtype=bool)
    scene = o3d.t.geometry.RaycastingScene()
    geom_to_obj: dict[int, int] = {}
    for oid in sorted(meshes):
        mesh = meshes[oid]
        if len(mesh.triangles) == 0:
            continue
        verts = np.asarray(mesh.vertices, dtype=np.float32)
        tris = np.asarray(mesh.triangles, dtype=np.uint32)
        gid = scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
        geom_to_obj[int(gid)] = int(oid)
    if not geom_to_obj:
        return depth, ids, np.zeros((h, w), dtype=bool), flagged
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(intrinsics.raycast_intrinsic_matrix()), o3d.core.Tensor(np.eye(4)), w, h)
    ans = scene.cast_rays(rays)
    t = ans["t_hit"].numpy().reshape(h, w)
    gids = ans["geometry_ids"].numpy().reshape(h, w).astype(np.int64)
    hit = np.isfinite(t) & (t > 0)
    depth[hit] = t[hit]
    lut_keys = np.array(sorted(geom_to_obj), dtype=np.int64)
    lut_vals = np.array([geom_to_obj[k] for k in lut_keys], dtype=np.int32)
    pos = np.searchsorted(lut_keys, gids[hit])
    pos = np.clip(pos, 0, lut_keys.size - 1)
    ids[hit] = np.where(lut_keys[pos] == gids[hit], lut_vals[pos], 0)
    if vertex_flags or reference is not None:
        prim = ans["primitive_ids"].numpy().reshape(h, w).astype(np.int64)
        uv = ans["primitive_uvs"].numpy().reshape(h, w, 2)
        ratio = np.zeros((h, w), dtype=np.float32)
        for gid, oid in geom_to_obj.items():
            sel = hit & (gids == gid)
            tri = np.asarray(meshes[oid].triangles)[prim[sel]]
            flags = (vertex_flags or {}).get(oid)
            if flags is not None and np.any(flags):
                flagged[sel] = np.asarray(flags, dtype=bool)[tri[:, 0]]
            ref = None if reference is None else reference.get(oid)
            if ref is not None and len(ref.vertices) == len(meshes[oid].vertices):
                z0 = np.asarray(ref.vertices)[:, 2]
                z1 = np.asarray(meshes[oid].vertices)[:, 2]
                r = np.where(z0 > 0, z1 / np.where(z0 > 0, z0, 1.0), 0.0)
                a, b = uv[sel, 0], uv[sel, 1]
                ratio[sel] = (1 - a - b) * r[tri[:, 0]] + a * r[tri[:, 1]] + b * r[tri[:, 2]]
        if reference is not None:
            return ratio, ids, hit, flagged
    return depth, ids, hit, flagged


def splat_vertices(meshes: dict, pixels: dict, shape: tuple[int, int],
                   vertex_flags: dict | None = None) -> tuple[np.ndarray, ...]:
    """Depth of each vertex written to its own pixel (the paper's regeneration).

    `pixels[oid]` is the (V,) flat pixel index of each vertex of `meshes[oid]`. Where
    several vertices share a pixel the nearest wins. Returns (H×W float32 depth, 0 = none;
    H×W int32 object id, 0 = none), and with `vertex_flags` ({object id: (V,) bool}) a
    third H×W bool map: the winning vertex is flagged.
    """
    h, w = shape
    zbuf = np.full(h * w, np.inf)
    ids = np.zeros(h * w, dtype=np.int32)
    flagged = np.zeros(h * w, dtype=bool)
    for oid in sorted(meshes):
        pix = np.asarray(pixels[oid], dtype=np.int64)
        z = np.asarray(meshes[oid].vertices)[:, 2]
        flag = np.zeros(len(z), dtype=bool)
        if vertex_flags and vertex_flags.get(oid) is not None:
            flag = np.asarray(vertex_flags[oid], dtype=bool)
        ok = (pix >= 0) & (pix < h * w) & np.isfinite(z) & (z > 0)
        pix, z, flag = pix[ok], z[ok], flag[ok]
        if pix.size == 0:
            continue
        order = np.argsort(-z)  # write far first, near last: the nearest vertex wins
        pix, z, flag = pix[order], z[order], flag[order]
        closer = z < zbuf[pix]
        zbuf[pix[closer]] = z[closer]
        ids[pix[closer]] = oid
        flagged[pix[closer]] = flag[closer]
    depth = np.where(np.isfinite(zbuf), zbuf, 0.0).astype(np.float32)
    if vertex_flags is None:
        return depth.reshape(h, w), ids.reshape(h, w)
    return depth.reshape(h, w), ids.reshape(h, w), flagged.reshape(h, w)


FALLBACKS = ("vertices", "prediction", "zero")


def deformed_pixels(frame) -> dict:
    """{object id: (V,) flat pixel per vertex} for every mesh of `frame.meshes_deformed`."""
    return {oid: mesh_pixels(frame, oid, m, key="deformed_mesh_pixels", reference=frame.meshes.get(oid))
            for oid, m in frame.meshes_deformed.items()}


def nearest_vertex_fill(frame, missing: np.ndarray, kept: dict | None, radius: float = 3.0):
    """Depth for `missing` pixels from the nearest deformed vertex of the object that owns the pixel.

    Each missing pixel owned by object o (`frame.aux["object_map"]`) takes depth_pred ×
    (z_deformed / z_input) of o's nearest vertex within `radius` px: on a coarse lattice or
    a mask border the pixel gets its own object's correction, not a neighbour's; on the
    vertex's own pixel that is the vertex's depth exactly. Needs `frame.meshes` (same vertex
    order as `meshes_deformed`) and depth_pred; returns None without them, else (H×W
    depth, 0 where none; H×W int32 object id; H×W bool "that vertex is in `kept`").
    """
    from scipy.spatial import cKDTree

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
    pixels = deformed_pixels(frame)
    for oid, mesh in frame.meshes_deformed.items():
        ref = frame.meshes.get(oid)
        q = want[owner[want] == oid]
        if q.size == 0 or ref is None or len(ref.vertices) != len(mesh.vertices) or len(mesh.vertices) == 0:
            continue
        pix = np.asarray(pixels[oid], dtype=np.int64)
        z0, z1 = np.asarray(ref.vertices)[:, 2], np.asarray(mesh.vertices)[:, 2]
        ok = np.flatnonzero((pix >= 0) & (z0 > 0) & (z1 > 0) & np.isfinite(z1))
        if ok.size == 0:
            continue
        tree = cKDTree(np.stack([pix[ok] % w, pix[ok] // w], axis=1).astype(np.float64))
        d, j = tree.query(np.stack([q % w, q // w], axis=1).astype(np.float64))
        near = d <= radius
        q, j = q[near], ok[j[near]]
        depth[q] = pred[q] * z1[j] / z0[j]
        ids[q] = oid
        if kept and kept.get(oid) is not None:
            flagged[q] = np.asarray(kept[oid], dtype=bool)[j]
    return depth.reshape(h, w).astype(np.float32), ids.reshape(h, w), flagged.reshape(h, w)


def kept_vertices(frame) -> dict | None:
    """The deform stage's `frame.aux["kept_vertices"]` when it also left a `correction_ratio`, else None."""
    kept = frame.aux.get("kept_vertices")
    ratio = frame.aux.get("correction_ratio")
    if not kept or ratio is None or np.shape(ratio) != tuple(frame.shape):
        return None
    return kept


def fill_missing(frame, depth: np.ndarray, ids: np.ndarray, have: np.ndarray, mode: str,
                 splat: tuple[np.ndarray, ...] | None = None, flagged: np.ndarray | None = None) -> dict:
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
        near = nearest_vertex_fill(frame, missing, kept)
        if near is not None:
            use = missing & (near[0] > 0)
            depth[use] = near[0][use]
            ids[use] = near[1][use]
            corrected |= use & near[2]
            counts["from_own_vertex"] = int(use.sum())
            missing &= ~use
        missing &= ~have  # re-filled hits that found no own vertex keep their hit
        if splat is None:
            splat = splat_vertices(frame.meshes_deformed, deformed_pixels(frame), frame.shape, kept)
        sdepth, sids = splat[0], splat[1]
        use = missing & (sdepth > 0)
        depth[use] = sdepth[use]
        ids[use] = sids[use]
        if len(splat) > 2:
            corrected |= use & splat[2]
        counts["from_vertices"] = int(use.sum())
        missing &= ~use
    if kept is not None and corrected.any():
        r = np.asarray(frame.aux["correction_ratio"], dtype=np.float64)
        depth[corrected] = (depth[corrected] * r[corrected]).astype(depth.dtype)
        counts["kept_vertices_corrected"] = int(corrected.sum())
    if mode in ("vertices", "prediction") and frame.depth_pred is not None:
        if ratio is not None:
            depth[missing] = (frame.depth_pred * ratio)[missing]
            counts["from_corrected_prediction"] = int(np.count_nonzero(missing & (frame.depth_pred > 0)))
        else:
            depth[missing] = frame.depth_pred[missing]
            counts["from_prediction"] = int(np.count_nonzero(missing & (frame.depth_pred > 0)))
    else:
        depth[missing] = 0.0
    counts["empty"] = int(np.count_nonzero(depth <= 0))
    return counts


def store_depth(frame, depth: np.ndarray, ids: np.ndarray, have: np.ndarray, mode: str,
                splat: tuple[np.ndarray, ...] | None = None, flagged: np.ndarray | None = None) -> None:
    """Fill the pixels `have` leaves out (`fill_missing`), then write `depth`, `object_ids` and the log."""
    counts = fill_missing(frame, depth, ids, have, mode, splat, flagged)
    frame.depth = depth
    frame.object_ids = ids
    frame.log["rasterize"] = counts
