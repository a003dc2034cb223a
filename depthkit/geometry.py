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
    import open3d as o3d

    h, w = intrinsics.height, intrinsics.width
    depth = np.zeros((h, w), dtype=np.float32)
    ids = np.zeros((h, w), dtype=np.int32)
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
        return depth, ids, np.zeros((h, w), dtype=bool)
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
    return depth, ids, hit


def splat_vertices(meshes: dict, pixels: dict, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Depth of each vertex written to its own pixel (the paper's regeneration).

    `pixels[oid]` is the (V,) flat pixel index of each vertex of `meshes[oid]`. Where
    several vertices share a pixel the nearest wins. Returns (H×W float32 depth, 0 = none;
    H×W int32 object id, 0 = none).
    """
    h, w = shape
    zbuf = np.full(h * w, np.inf)
    ids = np.zeros(h * w, dtype=np.int32)
    for oid in sorted(meshes):
        pix = np.asarray(pixels[oid], dtype=np.int64)
        z = np.asarray(meshes[oid].vertices)[:, 2]
        ok = (pix >= 0) & (pix < h * w) & np.isfinite(z) & (z > 0)
        pix, z = pix[ok], z[ok]
        if pix.size == 0:
            continue
        order = np.argsort(-z)  # write far first, near last: the nearest vertex wins
        pix, z = pix[order], z[order]
        closer = z < zbuf[pix]
        zbuf[pix[closer]] = z[closer]
        ids[pix[closer]] = oid
    depth = np.where(np.isfinite(zbuf), zbuf, 0.0).astype(np.float32)
    return depth.reshape(h, w), ids.reshape(h, w)


FALLBACKS = ("vertices", "prediction", "zero")


def deformed_pixels(frame) -> dict:
    """{object id: (V,) flat pixel per vertex} for every mesh of `frame.meshes_deformed`."""
    return {oid: mesh_pixels(frame, oid, m, key="deformed_mesh_pixels", reference=frame.meshes.get(oid))
            for oid, m in frame.meshes_deformed.items()}


def fill_missing(frame, depth: np.ndarray, ids: np.ndarray, have: np.ndarray, mode: str,
                 splat: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """Fill pixels where `have` is False, in place. Returns pixel counts for the log.

    "vertices": the depth of the deformed vertex at that pixel, else depth_pred × the
    deform stage's `frame.aux["correction_ratio"]` (H×W, when it left one), else depth_pred;
    "prediction": depth_pred as is (the paper's fallback); "zero": 0. Without depth_pred,
    what is left stays 0.
    """
    counts = {"pixels": int(have.size), "covered": int(have.sum())}
    missing = ~have
    if mode == "vertices":
        if splat is None:
            splat = splat_vertices(frame.meshes_deformed, deformed_pixels(frame), frame.shape)
        sdepth, sids = splat
        use = missing & (sdepth > 0)
        depth[use] = sdepth[use]
        ids[use] = sids[use]
        counts["from_vertices"] = int(use.sum())
        missing &= ~use
    if mode in ("vertices", "prediction") and frame.depth_pred is not None:
        ratio = frame.aux.get("correction_ratio") if mode == "vertices" else None
        if ratio is not None and np.shape(ratio) == depth.shape:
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
                splat: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """Fill the pixels `have` leaves out (`fill_missing`), then write `depth`, `object_ids` and the log."""
    counts = fill_missing(frame, depth, ids, have, mode, splat)
    frame.depth = depth
    frame.object_ids = ids
    frame.log["rasterize"] = counts
