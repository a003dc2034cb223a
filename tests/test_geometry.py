"""Core geometry: lattice/Delaunay triangulation, guarded ARAP, raycasting and vertex splatting."""
from __future__ import annotations

import numpy as np
import pytest

from depthkit.camera import Intrinsics, backproject
from depthkit.deformation import (
    apply_alignment,
    arap_by_component,
    collapsed,
    fit_alignment,
    ratio_field,
    vertex_components,
)
from depthkit.geometry import raycast_depth, splat_vertices
from depthkit.meshing import delaunay_triangles, grid_triangles, object_map, to_open3d_mesh

K = Intrinsics(50.0, 50.0, 15.3, 11.7, 32, 24)


def plane_depth(k: Intrinsics = K) -> np.ndarray:
    v, u = np.mgrid[0:k.height, 0:k.width]
    return (2.0 + 0.05 * u + 0.03 * v).astype(np.float64)


def mesh_of(depth: np.ndarray, objects: np.ndarray, oid: int = 0, k: Intrinsics = K):
    arr = grid_triangles(objects, depth)[oid]
    pts = backproject(depth, k).reshape(-1, 3)[arr.pixels]
    return to_open3d_mesh(pts, arr.triangles), arr


def test_grid_full_mask_counts_orientation_and_clean():
    depth = plane_depth()
    arr = grid_triangles(np.zeros(depth.shape, int), depth)[0]
    h, w = depth.shape
    assert arr.n_vertices == h * w
    assert len(arr.triangles) == 2 * (h - 1) * (w - 1)
    mesh, _ = mesh_of(depth, np.zeros(depth.shape, int))
    mesh.compute_triangle_normals()
    assert np.all(np.asarray(mesh.triangle_normals)[:, 2] < 0)  # facing the camera
    n = len(mesh.vertices)
    mesh.remove_duplicated_vertices()
    mesh.remove_degenerate_triangles()
    mesh.remove_unreferenced_vertices()
    assert len(mesh.vertices) == n and len(mesh.triangles) == 2 * (h - 1) * (w - 1)


def test_grid_three_corner_blocks_and_isolated_pixels():
    objects = -np.ones((3, 3), int)
    objects[0, 0] = objects[0, 1] = objects[1, 0] = 4  # an L of three pixels: one triangle
    objects[2, 2] = 5  # isolated pixel: no triangle, no vertex
    out = grid_triangles(objects, np.ones((3, 3)))
    assert set(out) == {4}
    assert out[4].n_vertices == 3 and len(out[4].triangles) == 1


def test_grid_max_jump_drops_triangles_across_a_step():
    depth = np.ones((4, 6))
    depth[:, 3:] = 2.0
    objects = np.zeros((4, 6), int)
    kept = grid_triangles(objects, depth, max_jump=0.1)[0]
    assert len(kept.triangles) == 2 * 3 * 4  # the two 3-pixel-wide halves, nothing across the step
    assert len(grid_triangles(objects, depth)[0].triangles) == 2 * 3 * 5


def test_delaunay_matches_grid_on_a_full_mask_and_skips_holes_and_concavities():
    depth = plane_depth()
    h, w = depth.shape
    full = delaunay_triangles(np.zeros((h, w), int), depth)[0]
    assert len(full.triangles) == 2 * (h - 1) * (w - 1)
    objects = np.zeros((h, w), int)
    objects[8:14, 10:20] = -1  # a hole
    objects[:12, 25:] = -1  # a concavity at the top right
    tri = delaunay_triangles(objects, depth)[0]
    grid = grid_triangles(objects, depth)[0]
    assert len(tri.triangles) == len(grid.triangles)
    u = tri.pixels[tri.triangles] % w
    v = tri.pixels[tri.triangles] // w
    assert (np.ptp(u, axis=1).max(), np.ptp(v, axis=1).max()) == (1, 1)


def test_object_map_background_and_invalid_depth():
    labels = np.array([[0, 1], [2, 2]])
    depth = np.array([[1.0, 0.0], [1.0, 1.0]])
    assert object_map(labels, depth).tolist() == [[0, -1], [2, 2]]
    assert object_map(labels, depth, background=False).tolist() == [[-1, -1], [2, 2]]
    assert object_map(None, depth, background=False).tolist() == [[0, -1], [0, 0]]


def test_raycast_returns_the_depth_of_a_backprojected_plane_at_pixel_centres():
    depth = plane_depth()
    mesh, _ = mesh_of(depth, np.zeros(depth.shape, int))
    out, ids, hit = raycast_depth({7: mesh}, K)
    inner = np.s_[1:-1, 1:-1]
    assert hit[inner].all()
    assert np.abs(out[inner] - depth[inner]).max() < 1e-4
    assert set(np.unique(ids[hit])) == {7}
    # without the +0.5 principal-point shift the same rays are half a pixel off: a systematic error
    shifted = Intrinsics(K.fx, K.fy, K.cx - 0.5, K.cy - 0.5, K.width, K.height)
    off, _, hit2 = raycast_depth({7: mesh}, shifted)
    both = hit2 & hit
    assert np.abs(off[both] - depth[both]).mean() > 1e-3


def test_raycast_maps_geometry_ids_to_object_ids_and_misses_to_zero():
    depth = plane_depth()
    objects = -np.ones(depth.shape, int)
    objects[2:10, 2:12] = 3
    objects[12:20, 15:30] = 11
    meshes = {}
    for oid in (3, 11):
        meshes[oid], _ = mesh_of(depth, objects, oid)
    out, ids, hit = raycast_depth(meshes, K)
    assert np.all(ids[3:9, 3:11] == 3) and np.all(ids[13:19, 16:29] == 11)
    assert not hit[0, 0] and out[0, 0] == 0 and ids[0, 0] == 0
    empty_depth, empty_ids, empty_hit = raycast_depth({}, K)
    assert not empty_hit.any() and not empty_depth.any() and not empty_ids.any()


def test_splat_vertices_nearest_wins():
    depth = plane_depth()
    far, arr = mesh_of(depth + 1.0, np.zeros(depth.shape, int))
    near, _ = mesh_of(depth, np.zeros(depth.shape, int))
    out, ids = splat_vertices({1: far, 2: near}, {1: arr.pixels, 2: arr.pixels}, depth.shape)
    assert np.allclose(out, depth, atol=1e-6) and np.all(ids == 2)


def test_vertex_components_and_collapse_detection():
    tri = np.array([[0, 1, 2], [3, 4, 5]])
    assert vertex_components(7, tri).tolist() == [0, 0, 0, 1, 1, 1, 2]
    before = np.array([[0, 0, 2.0], [0, 0, 2.0], [0, 0, 2.0]])
    after = np.array([[0, 0, 2.1], [0, 0, 0.01], [np.nan, 0, 2.0]])
    assert collapsed(before, after).tolist() == [False, True, True]


def two_patches():
    depth = plane_depth()
    objects = -np.ones(depth.shape, int)
    objects[:, :12] = 0
    objects[:, 18:] = 0  # one object, two disconnected components
    mesh, arr = mesh_of(depth, objects)
    return np.asarray(mesh.vertices), arr.triangles, arr.pixels


def test_open3d_collapses_an_anchorless_component_and_the_guard_keeps_it():
    verts, tris, pix = two_patches()
    left = np.flatnonzero(pix % K.width < 12)
    anchors = left[:: max(1, left.size // 5)]
    targets = verts[anchors] * 1.1
    import open3d as o3d

    raw = to_open3d_mesh(verts, tris).deform_as_rigid_as_possible(
        o3d.utility.IntVector(anchors.tolist()), o3d.utility.Vector3dVector(targets), 5)
    right = np.flatnonzero(pix % K.width >= 18)
    assert collapsed(verts[right], np.asarray(raw.vertices)[right]).any()  # the silent failure exists
    out, moved = arap_by_component(verts, tris, anchors, targets, iterations=5)
    assert np.array_equal(out[right], verts[right]) and not moved[right].any()
    assert moved[left].all()
    assert np.abs(out[anchors] - targets).max() < 1e-6
    assert not collapsed(verts, out).any()


def test_anchors_met_within_float32_resolution_skip_arap():
    """Targets one float32 step off their vertex (a float32 depth map's own rounding) leave the component as it is;
    targets 0.1 % off are solved."""
    from depthkit.deformation import DeformStats

    verts, tris, pix = two_patches()
    left = np.flatnonzero(pix % K.width < 12)
    anchors = left[:: max(1, left.size // 5)]
    z = verts[anchors, 2]
    rounded = np.nextafter(z.astype(np.float32), np.float32(np.inf)).astype(np.float64)  # one float32 step up
    stats = DeformStats()
    out, moved = arap_by_component(verts, tris, anchors, verts[anchors] * (rounded / z)[:, None], iterations=5,
                                   stats=stats)
    assert np.array_equal(out, verts) and moved[left].all() and stats.arap_seconds == 0.0
    out, moved = arap_by_component(verts, tris, anchors, verts[anchors] * 1.001, iterations=5, stats=stats)
    assert np.abs(out[anchors] - verts[anchors] * 1.001).max() < 1e-6 and stats.arap_seconds > 0.0


def test_duplicate_anchor_last_target_wins():
    verts, tris, pix = two_patches()
    a = np.array([0, 0, 5])
    pos = np.stack([verts[0] * 1.5, verts[0] * 1.1, verts[5] * 1.1])
    out, _ = arap_by_component(verts, tris, a, pos, iterations=3)
    assert np.allclose(out[0], verts[0] * 1.1, atol=1e-6)


def test_alignment_fits_scale_and_offset():
    z = np.array([1.0, 2.0, 3.0, 4.0])
    s, t = fit_alignment(z, 1.05 * z + 0.2, "scale_offset")
    assert s == pytest.approx(1.05) and t == pytest.approx(0.2)
    assert fit_alignment(z[:2], 1.05 * z[:2] + 0.2, "scale_offset")[1] == 0.0  # too few anchors: scale only
    assert fit_alignment(z, 3 * z, "scale") == (2.0, 0.0)  # clipped
    assert fit_alignment(z, z, "none") == (1.0, 0.0)
    pts = backproject(np.array([2.0, 4.0]), K, np.array([3.0, 20.0]), np.array([5.0, 9.0]))
    moved = apply_alignment(pts, 1.05, 0.2)
    assert np.allclose(moved[:, 2], [2.3, 4.4])
    assert np.allclose(np.cross(moved, pts), 0)  # along the rays


def test_ratio_field_passes_near_samples_and_is_one_without_any():
    f = ratio_field(np.array([2, 20]), np.array([3, 10]), np.array([1.1, 0.9]), (24, 32))
    assert f[3, 2] == pytest.approx(1.1, abs=1e-3) and f[10, 20] == pytest.approx(0.9, abs=1e-3)
    assert f.min() >= 0.9 and f.max() <= 1.1
    assert np.all(ratio_field(np.array([]), np.array([]), np.array([]), (4, 4)) == 1)


@pytest.mark.parametrize("name", ["depthkit.meshing", "depthkit.deformation"])
def test_doctests_of_the_mesh_modules(name):
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_grid_step_keeps_every_other_pixel_and_their_flat_indices():
    depth = plane_depth()
    h, w = depth.shape
    arr = grid_triangles(np.zeros(depth.shape, int), depth, step=2)[0]
    u, v = arr.pixels % w, arr.pixels // w
    assert np.all(u % 2 == 0) and np.all(v % 2 == 0)
    assert arr.n_vertices == ((h + 1) // 2) * ((w + 1) // 2)
    assert len(arr.triangles) == 2 * ((h + 1) // 2 - 1) * ((w + 1) // 2 - 1)
    # the coarse mesh is the backprojection of those pixels: raycasting it returns the plane's depth
    mesh = to_open3d_mesh(backproject(depth, K).reshape(-1, 3)[arr.pixels], arr.triangles)
    out, _, hit = raycast_depth({0: mesh}, K)
    # rays through lattice pixels meet vertices and edges exactly: Open3D misses some (the rasterizers fill them)
    assert hit[: h - 2, : w - 2].mean() > 0.6
    # depth is linear in the pixel coordinates here, but the mesh interpolates 3-D points: close, not exact
    assert np.abs(out[hit] - depth[hit]).max() < 2e-3


def test_snap_samples_moves_a_sample_to_its_own_objects_nearest_vertex_at_its_ratio():
    from depthkit.deformation import snap_samples

    h, w = 6, 8
    pred = np.full((h, w), 2.0)
    owner = np.zeros((h, w), int)
    owner[:, 4:] = 1
    vertices = {0: np.array([0 * w + 0, 2 * w + 2]), 1: np.array([2 * w + 4, 2 * w + 6])}
    sparse = np.zeros((h, w))
    sparse[2, 2] = 2.2   # on a vertex of object 0: unchanged
    sparse[3, 3] = 2.4   # object 0, next to its vertex (2, 2) and to object 1's (2, 4): goes to its own
    sparse[2, 5] = 1.8   # object 1, between its two vertices: the first (equal distances) gets it
    out = snap_samples(sparse, pred, owner, vertices, radius=2.0).reshape(h, w)
    assert out[2, 2] == pytest.approx(2.0 * (1.1 + 1.2) / 2)  # two samples on one vertex: mean ratio
    assert out[2, 4] + out[2, 6] == pytest.approx(1.8)
    assert np.count_nonzero(out) == 2
    alone = np.zeros((h, w))
    alone[2, 2] = 2.2
    assert snap_samples(alone, pred, owner, vertices).reshape(h, w)[2, 2] == 2.2  # bit for bit
    far = np.zeros((h, w))
    far[5, 0] = 2.2  # 3 px from object 0's vertices: dropped with radius 2
    assert not snap_samples(far, pred, owner, vertices, radius=2.0).any()


def test_context_agrees_tells_an_object_misplaced_on_its_own():
    from depthkit.deformation import context_agrees

    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 60, size=(160, 2))
    owner = (pts[:, 0] > 30).astype(int) + 2 * (pts[:, 1] > 30)
    ratio = np.full(len(pts), 1.05)
    # object 0: its samples scatter by 3 % around its surroundings' ratio (e.g. blur at its borders)
    ratio[owner == 0] *= np.exp(0.03 * rng.standard_normal(int((owner == 0).sum())))
    # object 3: 10 % off on its own, with the same scatter
    ratio[owner == 3] *= 1.1 * np.exp(0.03 * rng.standard_normal(int((owner == 3).sum())))
    agree = context_agrees(pts, ratio, owner)
    assert agree[0] is True   # the surroundings predict its samples better than its own scatter does
    assert agree[3] is False  # the surroundings are 10 % off for it
    assert context_agrees(pts[:1], ratio[:1], owner[:1]) == {int(owner[0]): False}  # nothing around it


def per_object_raycast(meshes, k, flags=None, reference=None):
    """The reference: one RaycastingScene geometry per object (the way rasterize.raycast used to cast)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    gid = {}
    for oid in sorted(meshes):
        gid[scene.add_triangles(o3d.core.Tensor(np.asarray(meshes[oid].vertices, np.float32)),
                                o3d.core.Tensor(np.asarray(meshes[oid].triangles, np.uint32)))] = oid
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(k.raycast_intrinsic_matrix()), o3d.core.Tensor(np.eye(4)), k.width, k.height)
    ans = scene.cast_rays(rays)
    t = ans["t_hit"].numpy()
    hit = np.isfinite(t)
    ids = np.zeros(t.shape, np.int32)
    flagged = np.zeros(t.shape, bool)
    ratio = np.zeros(t.shape, np.float32)
    g, prim, uv = ans["geometry_ids"].numpy(), ans["primitive_ids"].numpy(), ans["primitive_uvs"].numpy()
    for y, x in zip(*np.nonzero(hit), strict=True):
        oid = gid[int(g[y, x])]
        tri = np.asarray(meshes[oid].triangles)[prim[y, x]]
        ids[y, x] = oid
        if flags and oid in flags:
            flagged[y, x] = flags[oid][tri[0]]
        if reference is not None:
            r = np.asarray(meshes[oid].vertices)[:, 2] / np.asarray(reference[oid].vertices)[:, 2]
            a, b = uv[y, x]
            ratio[y, x] = (1 - a - b) * r[tri[0]] + a * r[tri[1]] + b * r[tri[2]]
    return np.where(hit, t, 0).astype(np.float32), ids, hit, flagged, ratio


def test_one_merged_mesh_casts_what_one_geometry_per_object_cast():
    from depthkit.geometry import cast_meshes

    depth = plane_depth()
    objects = -np.ones(depth.shape, int)
    objects[1:11, 1:14] = 3
    objects[12:22, 10:30] = 11
    objects[2:9, 18:27] = 5
    meshes, refs, flags = {}, {}, {}
    for oid in (3, 5, 11):
        refs[oid], _ = mesh_of(depth, objects, oid)
        verts = np.asarray(refs[oid].vertices)
        meshes[oid] = to_open3d_mesh(verts * (1 + 0.02 * oid), np.asarray(refs[oid].triangles))
        flags[oid] = np.arange(len(verts)) % 3 == 0
    hits = cast_meshes(meshes, K, flags, refs)
    d, ids, hit, flagged, ratio = per_object_raycast(meshes, K, flags, refs)
    assert np.array_equal(hits.hit, hit) and np.array_equal(hits.ids, ids)
    assert np.array_equal(hits.depth, d) and np.array_equal(hits.flagged, flagged)
    assert np.allclose(hits.ratio, ratio, atol=1e-6) and hits.ratio[hit].min() > 1.0


def test_nearest_own_stays_in_its_group_and_breaks_ties_by_index():
    from depthkit.geometry import nearest_own

    pts = np.array([[0, 0], [2, 0], [1, 0], [4, 4], [1, 1]])
    group = np.array([0, 0, 1, 0, 0])
    query = np.array([[1, 0], [1, 0], [9, 9], [3, 3]])
    j, found = nearest_own(pts, group, query, np.array([0, 1, 0, 0]), radius=1.5)
    # (1, 0) in group 0: points 0, 1 and 4 are all 1 px away -> the lowest index, 0
    assert found.tolist() == [True, True, False, True] and j[[0, 1, 3]].tolist() == [0, 2, 3]


def lattice_mesh(h=60, w=80, step=2, k=K):
    """A tilted plane on a step-2 lattice with a smooth, seeded ±4 % misplacement to correct."""
    kk = Intrinsics(k.fx, k.fy, w / 2, h / 2, w, h)
    v, u = np.mgrid[0:h, 0:w]
    depth = 2.0 + 0.01 * u + 0.005 * v
    arr = grid_triangles(np.zeros((h, w), int), depth, step=step)[0]
    verts = backproject(depth, kk).reshape(-1, 3)[arr.pixels]
    rng = np.random.default_rng(3)
    anchors = rng.choice(len(verts), 30, replace=False)
    pu, pv = arr.pixels % w, arr.pixels // w
    field = 1 + 0.04 * np.sin(pu / 25.0) * np.cos(pv / 19.0)
    return verts, arr.triangles, arr.pixels, anchors, verts[anchors] * field[anchors, None], w


def test_coarse_arap_is_close_to_the_full_solve_and_meets_every_anchor():
    from depthkit.deformation import DeformStats

    verts, tris, pix, anchors, targets, w = lattice_mesh()
    full, moved_full = arap_by_component(verts, tris, anchors, targets, iterations=10)
    stats = DeformStats()
    coarse, moved = arap_by_component(verts, tris, anchors, targets, iterations=10, stats=stats, pixels=pix,
                                      width=w, coarse_pixels=4.0)
    assert stats.components_coarse == 1 and moved.all() and moved_full.all()
    assert np.abs(coarse[anchors] - targets).max() < 1e-12  # anchors met exactly
    rel = np.abs(coarse[:, 2] / full[:, 2] - 1)
    assert rel.max() < 0.01 and rel.mean() < 0.002  # the correction is smooth: a quarter of the unknowns suffice
    assert not collapsed(verts, coarse).any()


def test_coarse_arap_leaves_small_and_anchorless_components_to_the_usual_path():
    from depthkit.deformation import DeformStats

    verts, tris, pix, anchors, targets, w = lattice_mesh(h=12, w=12)  # 36 vertices: below the coarse size
    stats = DeformStats()
    out, moved = arap_by_component(verts, tris, anchors[:3] % len(verts), targets[:3], pixels=pix, width=w,
                                   coarse_pixels=4.0, stats=stats)
    assert stats.components_coarse == 0 and moved.all()
    ref, _ = arap_by_component(verts, tris, anchors[:3] % len(verts), targets[:3])
    assert np.array_equal(out, ref)
    # two patches, anchors on one: the other comes back exactly as it went in
    depth = plane_depth()
    objects = -np.ones(depth.shape, int)
    objects[:, :14] = 0
    objects[:, 18:] = 0
    arr = grid_triangles(objects, depth, step=2)[0]
    v2 = backproject(depth, K).reshape(-1, 3)[arr.pixels]
    left = np.flatnonzero(arr.pixels % K.width < 14)
    a = left[::7]
    out, moved = arap_by_component(v2, arr.triangles, a, v2[a] * 1.05, pixels=arr.pixels, width=K.width,
                                   coarse_pixels=4.0, stats=(st := DeformStats()))
    right = np.flatnonzero(arr.pixels % K.width >= 18)
    assert np.array_equal(out[right], v2[right]) and not moved[right].any() and moved[left].all()
    assert st.components_coarse == 1 and np.abs(out[a] - v2[a] * 1.05).max() < 1e-12


def test_deform_packed_equals_deform_vertices_mesh_by_mesh():
    from depthkit.deformation import deform_packed, deform_vertices
    from depthkit.meshing import pack_meshes

    depth = plane_depth()
    objects = -np.ones(depth.shape, int)
    objects[:, :10] = 1
    objects[:, 12:20] = 2
    objects[:, 22:] = 4
    meshes, pixels = {}, {}
    for oid in (1, 2, 4):
        meshes[oid], arr = mesh_of(depth, objects, oid)
        pixels[oid] = arr.pixels
    sparse = np.zeros(depth.size)
    rng = np.random.default_rng(5)
    sp = rng.choice(np.flatnonzero(objects.ravel() != 2), 25, replace=False)  # object 2 has no sample
    sparse[sp] = depth.ravel()[sp] * rng.uniform(0.95, 1.05, sp.size)
    ratio = np.exp(rng.normal(0, 0.02, depth.size))
    modes = {1: "field", 2: "field", 4: "own_field"}
    packed = pack_meshes(meshes)
    new, moved = deform_packed(packed, packed.gather(pixels, -1, np.int64), sparse, [modes[o] for o in (1, 2, 4)],
                               iterations=4, on_rays=True, align_ratio=ratio, width=K.width)
    for m, oid in enumerate((1, 2, 4)):
        ref, ref_moved = deform_vertices(np.asarray(meshes[oid].vertices), np.asarray(meshes[oid].triangles),
                                         pixels[oid], sparse, iterations=4, align=modes[oid], on_rays=True,
                                         align_ratio=ratio, width=K.width)
        a, b = packed.vstart[m], packed.vstart[m + 1]
        # equal up to rounding: small components of several objects share one ARAP call (block-diagonal system)
        assert np.abs(new[a:b] - ref).max() < 1e-9 and np.array_equal(moved[a:b], ref_moved)
    assert not moved[packed.vstart[1]:packed.vstart[2]].any()


def test_nearest_own_on_a_lattice_gives_the_k_d_tree_answer():
    from depthkit.geometry import nearest_own

    rng = np.random.default_rng(7)
    cells = rng.choice(40 * 30, 300, replace=False)
    pts = np.stack([cells % 40, cells // 40], axis=1)
    group = rng.integers(0, 3, len(pts))
    query = rng.integers(0, 40, (500, 2)) % [40, 30]
    qgroup = rng.integers(0, 3, len(query))
    for radius in (1.0, 2.0, 3.0, 8.0):
        fast = nearest_own(pts, group, query, qgroup, radius)
        tree = nearest_own(pts.astype(float), group, query.astype(float), qgroup, radius)
        assert np.array_equal(fast[1], tree[1]) and np.array_equal(fast[0][fast[1]], tree[0][tree[1]])


def test_small_components_solved_in_one_call_equal_one_by_one(monkeypatch):
    """Batched ARAP of disjoint components (one Open3D call) gives each component its own solution."""
    from depthkit import deformation

    verts, tris, pix = two_patches()
    rng = np.random.default_rng(0)
    anchors = np.sort(rng.choice(len(verts), 12, replace=False))
    targets = verts[anchors] * rng.uniform(0.95, 1.05, (12, 1))
    batched = arap_by_component(verts, tris, anchors, targets, iterations=5)
    monkeypatch.setattr(deformation, "BATCH_MAX_VERTICES", 0)  # every component on its own
    alone = arap_by_component(verts, tris, anchors, targets, iterations=5)
    assert np.array_equal(batched[1], alone[1]) and batched[1].all()
    assert np.abs(batched[0] - alone[0]).max() < 1e-9
    assert np.abs(batched[0][anchors] - targets).max() < 1e-6


def test_nearest_own_pixels_matches_nearest_own_and_takes_indices_outside_the_frame():
    from depthkit.geometry import nearest_own, nearest_own_pixels

    rng = np.random.default_rng(4)
    h, w = 30, 40
    pts = rng.choice(h * w, 200, replace=False)
    group = rng.integers(0, 3, pts.size)
    query = rng.integers(0, h * w, 150)
    qgroup = rng.integers(0, 3, query.size)
    xy = lambda f: np.stack([f % w, f // w], axis=1)  # noqa: E731
    ref = nearest_own(xy(pts), group, xy(query), qgroup, 3.0)
    got = nearest_own_pixels(pts, group, query, qgroup, 3.0, (h, w))
    assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
    far = np.append(pts, h * w + 5)  # a vertex index past the frame (e.g. stale pixels): no out-of-bounds read
    got = nearest_own_pixels(far, np.append(group, 99), query, qgroup, 3.0, (h, w))  # a group no query has
    assert np.array_equal(got[1], ref[1])


def test_context_agrees_short_list_gives_the_same_answers(monkeypatch):
    """Past CONTEXT_MAX_ENTRIES the one neighbour list is short and deep rows query trees of their own: same result."""
    import depthkit.deformation as deformation

    rng = np.random.default_rng(1)
    pts = rng.uniform(0, 200, size=(3000, 2))
    owner = (pts[:, 0] > 120).astype(int) + 2 * (pts[:, 1] > 150) + 4 * (np.hypot(*(pts - 60).T) < 15)
    ratio = np.exp(0.02 * rng.standard_normal(len(pts))) * np.where(owner == 4, 1.08, 1.0)
    full = deformation.context_agrees(pts, ratio, owner)
    monkeypatch.setattr(deformation, "CONTEXT_MAX_ENTRIES", 0)
    assert deformation.context_agrees(pts, ratio, owner) == full
    assert full[4] is False  # the disc, 8 % off its surroundings


def test_context_agrees_on_dense_samples_stays_small():
    """40,000 samples in two large objects (a dense sensor as the sparse input): the short list, not 40,000 × 20,009."""
    from depthkit.deformation import context_agrees

    rng = np.random.default_rng(2)
    pts = rng.uniform(0, 400, size=(40_000, 2))
    owner = (pts[:, 0] > 200).astype(int)
    ratio = np.exp(0.01 * rng.standard_normal(len(pts))) * np.where(owner == 1, 1.1, 1.0)
    assert context_agrees(pts, ratio, owner) == {0: False, 1: False}  # each is off from the other by 10 %
