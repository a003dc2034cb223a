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
- a start for ARAP (`align`; ARAP keeps local shape, so it cannot fix scale): a per-object
  depth scale (and offset) fitted to the anchors (`fit_alignment`), or a per-pixel ratio
  field — of every sample in the frame (`sample_ratio_field`) or of the object's own
  samples (`ratio_at`); `context_agrees` tells per object which of the two predicts its
  samples better (`deform.smd`'s `align: auto`);
- a correction field (`ratio_field`: interpolated sample/prediction ratios, or a
  whole-frame GMD result) for what no anchor can reach (applied by the rasterizers to
  the depth, the meshes stay as they were);
- `snap_samples`: samples that fall between the vertices of a coarse lattice anchor the
  nearest vertex of their own object at their own ratio;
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
ALIGN_MODES = ("none", "scale", "scale_offset", "field", "own_field", "auto")

#: Parameters every ARAP-based deform plugin shares (`deform.smd`, `deform.gmd`).
ARAP_PARAMS = (
    Param("iterations", int, 10, "ARAP iterations", minimum=1, maximum=1000),
    Param("energy", str, "spokes", "ARAP energy: spokes or smoothed", choices=ENERGIES),
    Param("smoothed_alpha", float, 0.01, "regularisation weight of the smoothed energy", minimum=0.0),
    Param("align", str, "none", "move each mesh towards its anchors before ARAP: none, scale, scale_offset, "
          "field (ratio field of every sample), own_field (of the mesh's own samples) or auto (deform.smd: "
          "field or own_field per object, whichever predicts the object's samples better)", choices=ALIGN_MODES),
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
    h, w = shape
    gv, gu = np.mgrid[0:h, 0:w]
    query = np.stack([gu.ravel(), gv.ravel()], axis=1)
    return ratio_at(np.stack([u, v], axis=1), ratio, query, neighbours).reshape(h, w)


def ratio_at(points: np.ndarray, ratio: np.ndarray, query: np.ndarray, neighbours: int = 8) -> np.ndarray:
    """(Q,) inverse-distance (1/d², d ≥ 0.5 px) weighted geometric mean of `ratio` at N×2 `points`, at Q×2 `query`.

    1 everywhere when there is no point.
    """
    from scipy.spatial import cKDTree

    ratio = np.asarray(ratio, dtype=np.float64)
    if ratio.size == 0:
        return np.ones(len(query))
    k = min(neighbours, ratio.size)
    tree = cKDTree(np.asarray(points, dtype=np.float64))
    d, i = tree.query(np.asarray(query, dtype=np.float64), k=k)
    if k == 1:
        d, i = d[:, None], i[:, None]
    wgt = 1.0 / np.maximum(d, 0.5) ** 2
    return np.exp((wgt * np.log(ratio)[i]).sum(1) / wgt.sum(1))


def context_agrees(points: np.ndarray, ratio: np.ndarray, owner: np.ndarray, neighbours: int = 8) -> dict:
    """{object id: bool} — do the samples around an object predict its own samples as well as they do each other?

    For each object with samples: e_ctx = median |log ratio error| of its samples predicted
    from every *other* object's samples (`ratio_at`), e_own = the same predicted from its own
    other samples (leave one out; +inf with a single sample). True when e_ctx ≤ e_own: the
    object moves with its surroundings, so the whole-frame field is the better start; False:
    it is misplaced on its own, so only its own samples should shape its correction.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    logr = np.log(np.asarray(ratio, dtype=np.float64))
    out = {}
    for oid in np.unique(owner).tolist():
        own = owner == oid
        if own.all():
            out[oid] = False
            continue
        e_ctx = np.median(np.abs(np.log(ratio_at(points[~own], np.exp(logr[~own]), points[own], neighbours))
                                 - logr[own]))
        e_own = np.inf
        n = int(own.sum())
        if n >= 2:
            k = min(neighbours + 1, n)
            d, i = cKDTree(points[own]).query(points[own], k=k)
            d, i = d[:, 1:], i[:, 1:]  # drop each sample itself
            wgt = 1.0 / np.maximum(d, 0.5) ** 2
            pred = (wgt * logr[own][i]).sum(1) / wgt.sum(1)
            e_own = np.median(np.abs(pred - logr[own]))
        out[oid] = bool(e_ctx <= e_own)
    return out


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
                    align: str = "none", stats: DeformStats | None = None, on_rays: bool = False,
                    min_anchors: int = 1, align_ratio: np.ndarray | None = None,
                    width: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Deform one mesh onto the sparse samples that fall on its vertices.

    `pixels` (V,) flat pixel index per vertex (−1 none), `sparse_flat` (H·W,) sample depths
    (0 = none). `align` moves the mesh towards its anchors before ARAP: "scale" /
    "scale_offset" a fitted depth scale (and offset); "field" the per-pixel ratio
    `align_ratio` (H·W, e.g. `sample_ratio_field` of every sample in the frame);
    "own_field" the same interpolation of this mesh's own anchor ratios only (`ratio_at`,
    needs the image `width`); ARAP then deforms that start (rest shape included) onto the
    anchors. ("auto" is resolved per object by `deform.smd`; here it acts as "none".)
    With `on_rays`, each vertex ends on its input ray (X · z_new / z) at its new depth.
    A mesh with fewer than `min_anchors` anchors is left as it is. Vertices of components
    without an anchor come back exactly as they went in.
    Returns (new V×3 vertices, (V,) bool: moved by ARAP, i.e. in an anchored component).
    """
    stats = stats if stats is not None else DeformStats()
    stats.meshes += 1
    vertices = np.asarray(vertices, dtype=np.float64)
    pixels = np.asarray(pixels, dtype=np.int64)
    inside = pixels >= 0
    sample = np.zeros(len(pixels))
    sample[inside] = sparse_flat[pixels[inside]]
    k = np.flatnonzero((sample > 0) & (vertices[:, 2] > 0))
    if k.size == 0 or k.size < min_anchors:
        return vertices.copy(), np.zeros(len(vertices), dtype=bool)
    stats.meshes_with_anchors += 1
    stats.anchors += int(k.size)
    start = vertices
    if align in ("field", "own_field"):
        r = np.ones(len(pixels))
        if align == "field" and align_ratio is not None:
            r[inside] = align_ratio[pixels[inside]]
        elif align == "own_field" and width:
            xy = np.stack([pixels % width, pixels // width], axis=1)
            r[inside] = ratio_at(xy[k], sample[k] / vertices[k, 2], xy[inside])
        start = vertices * r[:, None]
    elif align != "none":
        s, t = fit_alignment(vertices[k, 2], sample[k], align)
        start = apply_alignment(vertices, s, t) if (s, t) != (1.0, 0.0) else vertices
    targets = start[k] * (sample[k] / start[k, 2])[:, None]
    out, moved = arap_by_component(start, triangles, k, targets, iterations, energy, smoothed_alpha, stats)
    if on_rays:
        out = vertices * (out[:, 2] / np.where(vertices[:, 2] > 0, vertices[:, 2], 1.0))[:, None]
    out[~moved] = vertices[~moved]  # components without an anchor (or whose solve failed): as they came in
    return out, moved


def snap_samples(sparse: np.ndarray, depth_pred: np.ndarray, owner: np.ndarray, vertex_pixels: dict,
                 radius: float = 2.0) -> np.ndarray:
    """H·W sample map moved onto mesh vertices: each sample anchors the nearest vertex of its own object.

    `owner` H×W object id per pixel (−1 none, as `project.pinhole`'s `aux["object_map"]`),
    `vertex_pixels` {object id: (V,) flat pixel per vertex}. A sample at pixel p of object o
    moves to o's nearest vertex pixel q (within `radius` px; else it is dropped) and keeps
    its ratio: the value written at q is depth_pred[q] · sparse[p] / depth_pred[p] (several
    samples on one vertex: their mean ratio). A sample on a vertex stays as it is, so with
    a full-resolution lattice this changes nothing but the samples of pixels without a vertex.
    """
    from scipy.spatial import cKDTree

    h, w = sparse.shape
    pred = np.asarray(depth_pred, dtype=np.float64).ravel()
    sp = np.flatnonzero((np.asarray(sparse).ravel() > 0) & (pred > 0))
    ratio = np.asarray(sparse, dtype=np.float64).ravel()[sp] / pred[sp]
    own = np.asarray(owner).ravel()[sp]
    num = np.zeros(h * w)
    cnt = np.zeros(h * w)
    for oid, vp in vertex_pixels.items():
        sel = own == oid
        vp = np.asarray(vp, dtype=np.int64)
        vp = vp[vp >= 0]
        if not sel.any() or vp.size == 0:
            continue
        tree = cKDTree(np.stack([vp % w, vp // w], axis=1).astype(np.float64))
        d, j = tree.query(np.stack([sp[sel] % w, sp[sel] // w], axis=1).astype(np.float64))
        ok = d <= radius
        np.add.at(num, vp[j[ok]], ratio[sel][ok])
        np.add.at(cnt, vp[j[ok]], 1.0)
    out = np.zeros(h * w)
    has = cnt > 0
    out[has] = pred[has] * num[has] / cnt[has]
    # a sample exactly on a vertex keeps its value bit for bit when it is that vertex's only sample
    exact = sp[np.isin(sp, np.flatnonzero(cnt == 1))]
    out[exact] = np.asarray(sparse, dtype=np.float64).ravel()[exact]
    return out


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
    # one mesh for the whole frame: its own samples are every sample, so all field modes are "field"
    field = align in ("field", "own_field", "auto")
    after, _ = deform_vertices(before, arrays.triangles, arrays.pixels, np.asarray(sparse).ravel(), iterations,
                               energy, smoothed_alpha, "field" if field else align, stats, on_rays,
                               align_ratio=sample_ratio_field(depth_pred, sparse).ravel() if field else None)
    return arrays, before, after


def gmd_ratio(depth_pred: np.ndarray, sparse: np.ndarray, intrinsics, **options) -> np.ndarray:
    """H×W ratio deformed/predicted depth of the GMD result (1 where the whole-frame mesh has no vertex)."""
    arrays, before, after = gmd_vertices(depth_pred, sparse, intrinsics, **options)
    out = np.ones(depth_pred.size)
    out[arrays.pixels] = after[:, 2] / before[:, 2]
    return out.reshape(depth_pred.shape)
