"""As-rigid-as-possible deformation of depth meshes onto sparse samples (Open3D ARAP, guarded).

Open3D's `TriangleMesh.deform_as_rigid_as_possible` fails silently in two ways
(see `../shared/NOTES.md`): a connected component without an anchor collapses
towards the origin, and degenerate input makes the factorisation throw. So
`arap_by_component` splits a mesh into connected components, deforms only those
holding an anchor (each on its own), keeps the rest, checks every result for
NaN or collapsed vertices and reverts a component that has any.

Anchors are vertices whose pixel holds a sparse sample; the anchor target is the
vertex moved along its own camera ray to the sample depth (X · z_sample / z).

Optional steps, each measured in `benchmarks/smd.py`:
- `fit_alignment`: a per-object depth scale (and offset) fitted to the anchors and
  applied along the rays before ARAP (ARAP keeps local shape, so it cannot fix scale);
- a correction field (`ratio_field`: interpolated sample/prediction ratios, or a
  whole-frame GMD result) applied to vertices that no anchor can reach;
- `on_rays` (on by default in the plugins): each deformed vertex is put back on its own
  pixel's ray at its new depth. ARAP keeps metric size, so an object moved 6 % deeper
  keeps its old extent and slides sideways off its pixels; raycasting that mesh then
  reads neighbours' depths at the borders. On the NYU benchmark this cut GMD's MAE from
  0.073 to 0.054 m (6 frames) and SMD's from 0.070 to 0.063 m.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from depthkit.plugin import Param

ENERGIES = ("spokes", "smoothed")
ALIGN_MODES = ("none", "scale", "scale_offset")

#: Parameters every ARAP-based deform plugin shares (`deform.smd`, `deform.gmd`).
ARAP_PARAMS = (
    Param("iterations", int, 10, "ARAP iterations", minimum=1, maximum=1000),
    Param("energy", str, "spokes", "ARAP energy: spokes or smoothed", choices=ENERGIES),
    Param("smoothed_alpha", float, 0.01, "regularisation weight of the smoothed energy", minimum=0.0),
    Param("align", str, "none", "fit each mesh's depth to its anchors before ARAP: none, scale or scale_offset",
          choices=ALIGN_MODES),
    Param("on_rays", bool, True, "after ARAP, put every vertex back on its own pixel's ray at its new depth "
          "(the paper's re-projection; keeps image alignment); false keeps Open3D's output as is"),
)


def arap_options(plugin) -> dict:
    """The shared ARAP keyword arguments of a deform plugin's parameters."""
    return {k: plugin[k] for k in ("iterations", "energy", "smoothed_alpha", "align", "on_rays")}


@dataclass
class DeformStats:
    """Counters of one or many `deform_vertices` calls (summed with `add`)."""

    meshes: int = 0
    meshes_with_anchors: int = 0
    components: int = 0
    components_deformed: int = 0
    components_without_anchor: int = 0
    components_failed: int = 0
    collapsed_vertices: int = 0
    anchors: int = 0
    arap_seconds: float = 0.0
    notes: list[str] = field(default_factory=list)

    def add(self, other: "DeformStats") -> None:
        for name in ("meshes", "meshes_with_anchors", "components", "components_deformed",
                     "components_without_anchor", "components_failed", "collapsed_vertices", "anchors", "arap_seconds"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        self.notes.extend(other.notes)

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in ("meshes", "meshes_with_anchors", "components", "components_deformed",
                                              "components_without_anchor", "components_failed",
                                              "collapsed_vertices", "anchors")}
        out["arap_seconds"] = round(self.arap_seconds, 4)
        if self.notes:
            out["notes"] = self.notes[:10]
        return out


def vertex_components(n_vertices: int, triangles: np.ndarray) -> np.ndarray:
    """(V,) int component label of each vertex (connected through triangle edges; isolated vertices alone).

    >>> vertex_components(5, np.array([[0, 1, 2]])).tolist()
    [0, 0, 0, 1, 2]
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    rows = np.concatenate([t[:, 0], t[:, 1], t[:, 2]])
    cols = np.concatenate([t[:, 1], t[:, 2], t[:, 0]])
    graph = coo_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n_vertices, n_vertices))
    return connected_components(graph, directed=False)[1]


def collapsed(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """(V,) bool: vertices that are not finite or whose depth left [0.1, 10] × their depth before.

    That is how Open3D's silent collapse shows (vertices drifting to the origin).
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = after[:, 2] / before[:, 2]
        bad = ~np.isfinite(after).all(axis=1) | ~(ratio >= 0.1) | ~(ratio <= 10.0)
    return bad


def fit_alignment(z: np.ndarray, target: np.ndarray, mode: str = "scale") -> tuple[float, float]:
    """(s, t) with target ≈ s·z + t over the anchors, by least squares; (1, 0) for mode "none".

    "scale_offset" needs ≥ 3 anchors with depth spread, and a scale in [0.5, 2]; else
    it falls back to "scale". The scale is clipped to [0.5, 2] as well.

    >>> fit_alignment(np.array([1.0, 2.0, 3.0]), np.array([1.1, 2.2, 3.3]))
    (1.1, 0.0)
    """
    z = np.asarray(z, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if mode == "none" or z.size == 0:
        return 1.0, 0.0
    if mode == "scale_offset" and z.size >= 3 and np.std(z) > 1e-3 * np.mean(z):
        a = np.stack([z, np.ones_like(z)], axis=1)
        (s, t), *_ = np.linalg.lstsq(a, target, rcond=None)
        if 0.5 <= s <= 2.0 and np.all(s * z + t > 0):
            return float(s), float(t)
    s = float(np.dot(z, target) / np.dot(z, z))
    return round(float(np.clip(s, 0.5, 2.0)), 12), 0.0


def apply_alignment(points: np.ndarray, s: float, t: float) -> np.ndarray:
    """Move N×3 camera-frame points along their rays so that z becomes s·z + t (z stays > 0)."""
    z = points[:, 2]
    factor = s + t / np.where(z > 0, z, 1.0)
    factor = np.where(factor * z > 1e-3, factor, 1.0)
    return points * factor[:, None]


def ratio_field(u: np.ndarray, v: np.ndarray, ratio: np.ndarray, shape: tuple[int, int],
                neighbours: int = 8) -> np.ndarray:
    """H×W float64 smooth correction field: inverse-distance weighted mean of the sample ratios.

    `ratio` is sample depth / predicted depth at pixels (u, v). Interpolated in log space
    over the `neighbours` nearest samples (weights 1/d²), so it is 1 where nothing is known
    only when no sample exists at all.
    """
    from scipy.spatial import cKDTree

    h, w = shape
    ratio = np.asarray(ratio, dtype=np.float64)
    if ratio.size == 0:
        return np.ones(shape)
    k = min(neighbours, ratio.size)
    gv, gu = np.mgrid[0:h, 0:w]
    query = np.stack([gu.ravel(), gv.ravel()], axis=1).astype(np.float64)
    tree = cKDTree(np.stack([u, v], axis=1).astype(np.float64))
    d, i = tree.query(query, k=k)
    if k == 1:
        d, i = d[:, None], i[:, None]
    wgt = 1.0 / np.maximum(d, 0.5) ** 2
    logr = np.log(ratio)[i]
    return np.exp((wgt * logr).sum(1) / wgt.sum(1)).reshape(h, w)


def _energy(name: str):
    import open3d as o3d

    return {"spokes": o3d.geometry.DeformAsRigidAsPossibleEnergy.Spokes,
            "smoothed": o3d.geometry.DeformAsRigidAsPossibleEnergy.Smoothed}[name]


def arap_by_component(vertices: np.ndarray, triangles: np.ndarray, anchor_idx: np.ndarray, anchor_pos: np.ndarray,
                      iterations: int = 10, energy: str = "spokes", smoothed_alpha: float = 0.01,
                      stats: DeformStats | None = None) -> tuple[np.ndarray, np.ndarray]:
    """ARAP-deform each anchored connected component of a mesh on its own; keep the others.

    vertices V×3, triangles T×3, anchor_idx (K,) vertex indices, anchor_pos K×3 targets
    (a repeated index keeps its last target, as Open3D does). Returns (new V×3 vertices,
    (V,) bool "moved by ARAP"). A component whose solve fails or leaves a collapsed/NaN
    vertex is returned unchanged (counted in `stats`).
    """
    import open3d as o3d

    stats = stats if stats is not None else DeformStats()
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    out = vertices.copy()
    moved = np.zeros(len(vertices), dtype=bool)
    anchor_idx = np.asarray(anchor_idx, dtype=np.int64)
    anchor_pos = np.asarray(anchor_pos, dtype=np.float64).reshape(-1, 3)
    # last target wins for repeated indices
    rev_unique, rev_first = np.unique(anchor_idx[::-1], return_index=True)
    anchor_idx, anchor_pos = rev_unique, anchor_pos[::-1][rev_first]
    comp = vertex_components(len(vertices), triangles)
    n_comp = int(comp.max()) + 1 if comp.size else 0
    stats.components += n_comp
    anchored = np.unique(comp[anchor_idx]) if anchor_idx.size else np.array([], dtype=np.int64)
    stats.components_without_anchor += n_comp - anchored.size
    if anchored.size == 0:
        return out, moved
    tri_comp = comp[triangles[:, 0]] if triangles.size else np.array([], dtype=np.int64)
    anchor_comp = comp[anchor_idx]
    for c in anchored.tolist():
        vsel = np.flatnonzero(comp == c)
        tsel = triangles[tri_comp == c]
        local = np.full(len(vertices), -1, dtype=np.int64)
        local[vsel] = np.arange(vsel.size)
        a_sel = anchor_comp == c
        a_idx, a_pos = local[anchor_idx[a_sel]], anchor_pos[a_sel]
        if np.abs(a_pos - vertices[vsel[a_idx]]).max() <= 1e-7:
            # every anchor already met: ARAP's energy is zero at the input, which is the solution
            moved[vsel] = True
            stats.components_deformed += 1
            continue
        if tsel.size == 0:  # an isolated vertex: move it onto its anchor
            out[vsel[a_idx]] = a_pos
            moved[vsel[a_idx]] = True
            stats.components_deformed += 1
            continue
        mesh = o3d.geometry.TriangleMesh()
        mesh.vertices = o3d.utility.Vector3dVector(vertices[vsel])
        mesh.triangles = o3d.utility.Vector3iVector(local[tsel].astype(np.int32))
        t0 = time.perf_counter()
        try:
            result = mesh.deform_as_rigid_as_possible(o3d.utility.IntVector(a_idx.astype(np.int32).tolist()),
                                                      o3d.utility.Vector3dVector(a_pos), int(iterations),
                                                      energy=_energy(energy), smoothed_alpha=float(smoothed_alpha))
            new = np.asarray(result.vertices)
        except RuntimeError as err:
            stats.components_failed += 1
            stats.notes.append(f"ARAP failed on a {vsel.size}-vertex component: {str(err).splitlines()[0]}")
            continue
        finally:
            stats.arap_seconds += time.perf_counter() - t0
        bad = collapsed(vertices[vsel], new)
        if bad.any():
            stats.collapsed_vertices += int(bad.sum())
            stats.components_failed += 1
            stats.notes.append(f"ARAP collapsed {int(bad.sum())} of {vsel.size} vertices; component kept")
            continue
        out[vsel] = new
        moved[vsel] = True
        stats.components_deformed += 1
    return out, moved


def deform_vertices(vertices: np.ndarray, triangles: np.ndarray, pixels: np.ndarray, sparse_flat: np.ndarray,
                    iterations: int = 10, energy: str = "spokes", smoothed_alpha: float = 0.01,
                    align: str = "none", fallback_ratio: np.ndarray | None = None,
                    stats: DeformStats | None = None, on_rays: bool = False,
                    min_anchors: int = 1) -> tuple[np.ndarray, bool]:
    """Deform one mesh onto the sparse samples that fall on its vertices.

    `pixels` (V,) flat pixel index per vertex (−1 none), `sparse_flat` (H·W,) sample depths
    (0 = none). `align` in ALIGN_MODES fits the mesh's depth to its anchors first.
    `fallback_ratio` (H·W,) scales (along the rays) the vertices no anchor reaches
    (a mesh without samples, or anchor-less components); None keeps them unchanged.
    With `on_rays`, each vertex ends on its input ray (X · z_new / z) at its new depth.
    A mesh with fewer than `min_anchors` anchors is treated as one without samples when a
    `fallback_ratio` is given (its few samples then only feed that field).
    Returns (new V×3 vertices, whether the mesh had any anchor).
    """
    stats = stats if stats is not None else DeformStats()
    stats.meshes += 1
    vertices = np.asarray(vertices, dtype=np.float64)
    pixels = np.asarray(pixels, dtype=np.int64)
    inside = pixels >= 0
    sample = np.zeros(len(pixels))
    sample[inside] = sparse_flat[pixels[inside]]
    k = np.flatnonzero((sample > 0) & (vertices[:, 2] > 0))
    if k.size == 0 or (fallback_ratio is not None and k.size < min_anchors):
        if fallback_ratio is None:
            return vertices.copy(), False
        r = np.ones(len(pixels))
        r[inside] = fallback_ratio[pixels[inside]]
        return vertices * r[:, None], False
    stats.meshes_with_anchors += 1
    stats.anchors += int(k.size)
    s, t = fit_alignment(vertices[k, 2], sample[k], align)
    start = apply_alignment(vertices, s, t) if (s, t) != (1.0, 0.0) else vertices
    targets = start[k] * (sample[k] / start[k, 2])[:, None]
    out, moved = arap_by_component(start, triangles, k, targets, iterations, energy, smoothed_alpha, stats)
    if on_rays:
        out = vertices * (out[:, 2] / np.where(vertices[:, 2] > 0, vertices[:, 2], 1.0))[:, None]
    if fallback_ratio is not None and not moved.all():
        rest = ~moved & inside
        out[rest] = vertices[rest] * fallback_ratio[pixels[rest]][:, None]
    return out, True


def sample_ratio_field(depth_pred: np.ndarray, sparse: np.ndarray) -> np.ndarray:
    """H×W correction field from the samples that fall on valid prediction (`ratio_field`)."""
    v, u = np.nonzero((sparse > 0) & (depth_pred > 0))
    return ratio_field(u, v, sparse[v, u] / depth_pred[v, u], sparse.shape)


def gmd_vertices(depth_pred: np.ndarray, sparse: np.ndarray, intrinsics, iterations: int = 10,
                 energy: str = "spokes", smoothed_alpha: float = 0.01, align: str = "none",
                 stats: DeformStats | None = None, on_rays: bool = False):
    """Global mesh deformation: one lattice mesh over every pixel with depth_pred > 0, ARAP onto the samples.

    Returns (MeshArrays of the whole-frame mesh, V×3 vertices before, V×3 after).
    """
    from depthkit.camera import backproject
    from depthkit.meshing import MeshArrays, grid_triangles, object_map

    arrays = grid_triangles(object_map(None, depth_pred), depth_pred).get(
        0, MeshArrays(np.zeros(0, np.int64), np.zeros((0, 3), np.int64)))
    before = backproject(depth_pred, intrinsics).reshape(-1, 3)[arrays.pixels]
    after, _ = deform_vertices(before, arrays.triangles, arrays.pixels, np.asarray(sparse).ravel(), iterations,
                               energy, smoothed_alpha, align, None, stats, on_rays)
    return arrays, before, after


def gmd_ratio(depth_pred: np.ndarray, sparse: np.ndarray, intrinsics, **options) -> np.ndarray:
    """H×W ratio deformed/predicted depth of the GMD result (1 where the whole-frame mesh has no vertex)."""
    arrays, before, after = gmd_vertices(depth_pred, sparse, intrinsics, **options)
    out = np.ones(depth_pred.size)
    out[arrays.pixels] = after[:, 2] / before[:, 2]
    return out.reshape(depth_pred.shape)
