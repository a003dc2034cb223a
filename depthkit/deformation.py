"""As-rigid-as-possible deformation of depth meshes onto sparse samples (Open3D ARAP, guarded).

Open3D's `TriangleMesh.deform_as_rigid_as_possible` fails silently in two ways
(see `../shared/NOTES.md`): a connected component without an anchor collapses
towards the origin, and degenerate input makes the factorisation throw. So
`arap_by_component` splits a mesh into connected components, deforms only those
holding an anchor (each on its own), keeps the rest, checks every result for
NaN or collapsed vertices and reverts a component that has any. ARAP keeps metric
size, so a component whose anchors ask for a much smaller depth crumples; it is
solved once more from its start scaled along the rays by the anchors' median ratio.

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

import logging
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


def check_arap_params(params: dict, where: str) -> None:
    """`UsageError` for an ARAP parameter that would have no effect: `smoothed_alpha` other than its default with the
    spokes energy (Open3D reads it for the smoothed energy only)."""
    default = next(p.default for p in ARAP_PARAMS if p.name == "smoothed_alpha")
    if params["energy"] != "smoothed" and params["smoothed_alpha"] != default:
        from depthkit.errors import UsageError

        raise UsageError(f"{where}: parameter 'smoothed_alpha' ({params['smoothed_alpha']}) applies to energy: "
                         f"smoothed only, and energy is {params['energy']}; set energy: smoothed, or leave "
                         "smoothed_alpha out")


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
    components_coarse: int = 0
    collapsed_vertices: int = 0
    anchors: int = 0
    arap_seconds: float = 0.0
    notes: list[str] = field(default_factory=list)

    def add(self, other: DeformStats) -> None:
        for name in ("meshes", "meshes_with_anchors", "components", "components_deformed",
                     "components_without_anchor", "components_failed", "components_coarse", "collapsed_vertices",
                     "anchors", "arap_seconds"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        self.notes.extend(other.notes)

    def warn_failed(self, where: str) -> None:
        """One warning line (`where`: e.g. "FRAME: deform.smd") when anchored components were kept as predicted
        because ARAP failed or collapsed on them: the depth there does not meet the samples, and the notes alone
        went to metrics.json, so a run said nothing."""
        if self.components_failed:
            why = [n for n in self.notes if "failed" in n or "collapsed" in n]
            logging.getLogger("depthkit").warning(
                "%s: %d anchored mesh component(s) kept as predicted, not moved onto their samples (%s)", where,
                self.components_failed, why[-1] if why else "ARAP failed or collapsed")

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in ("meshes", "meshes_with_anchors", "components", "components_deformed",
                                              "components_without_anchor", "components_failed",
                                              "components_coarse", "collapsed_vertices", "anchors")}
        out["arap_seconds"] = round(self.arap_seconds, 4)
        if self.notes:
            out["notes"] = self.notes[:10]
        return out


def vertex_components(n_vertices: int, triangles: np.ndarray) -> np.ndarray:
    """(V,) int component label of each vertex (connected through triangle edges; isolated vertices alone).

    Numbered in the order of each component's lowest vertex index (compiled union-find,
    `depthkit.kernels.triangle_components`).

    >>> vertex_components(5, np.array([[0, 1, 2]])).tolist()
    [0, 0, 0, 1, 2]
    """
    from depthkit.kernels import triangle_components

    t = np.ascontiguousarray(np.asarray(triangles, dtype=np.int64).reshape(-1, 3))
    return triangle_components(int(n_vertices), t)


def collapsed(before: np.ndarray, after: np.ndarray, anchor_ratio: np.ndarray | None = None) -> np.ndarray:
    """(V,) bool: vertices that are not finite or whose depth left [0.1, 10] × their depth before.

    That is how Open3D's silent collapse shows (vertices drifting to the origin). `anchor_ratio`
    (the anchors' target/start depth ratios) widens the window to [0.1 × the smallest, 10 × the
    largest]: anchors that ask for 20× the depth (a prediction in the wrong unit) are met, not a collapse.
    """
    lo, hi = 0.1, 10.0
    if anchor_ratio is not None and np.size(anchor_ratio):
        with np.errstate(invalid="ignore"):
            r = np.asarray(anchor_ratio, dtype=np.float64)
            r = r[np.isfinite(r) & (r > 0)]
        if r.size:
            lo, hi = 0.1 * min(1.0, float(r.min())), 10.0 * max(1.0, float(r.max()))
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = after[:, 2] / before[:, 2]
        bad = ~np.isfinite(after).all(axis=1) | ~(ratio >= lo) | ~(ratio <= hi)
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
    over the `neighbours` nearest samples (weights 1/d², d ≥ 0.5 px: `ratio_at` at every
    pixel, computed by the compiled `depthkit.kernels.idw_log_field`), so it is 1 where
    nothing is known only when no sample exists at all.
    """
    return np.asarray(RatioField(u, v, ratio, shape, neighbours))


class RatioField:
    """`ratio_field` computed only at the pixels asked for, each once (the rest of the frame is never computed).

    `at(flat)` gives the values at (n,) flat pixel indices (v·W + u) in `dtype`;
    `np.asarray(field)` the whole H×W map; `astype(np.float32)` a view of the same cache that
    rounds to float32. Values are bit for bit those of `ratio_field` (the same kernel on a mask).
    """

    def __init__(self, u: np.ndarray, v: np.ndarray, ratio: np.ndarray, shape: tuple[int, int],
                 neighbours: int = 8, dtype=np.float64, _cache: dict | None = None):
        self.shape = (int(shape[0]), int(shape[1]))
        self.dtype = np.dtype(dtype)
        self._inputs = (np.asarray(u, dtype=np.float64).ravel(), np.asarray(v, dtype=np.float64).ravel(),
                        np.asarray(ratio, dtype=np.float64).ravel(), int(neighbours))
        # shared by every astype view: the values computed so far (NaN = not yet)
        self._cache = _cache if _cache is not None else {"values": None}

    def astype(self, dtype) -> RatioField:
        u, v, ratio, k = self._inputs
        return RatioField(u, v, ratio, self.shape, k, dtype, self._cache)

    def at(self, flat: np.ndarray) -> np.ndarray:
        """(n,) field values at the flat pixel indices `flat`, in `self.dtype`."""
        flat = np.asarray(flat, dtype=np.int64).ravel()
        h, w = self.shape
        u, v, ratio, k = self._inputs
        if ratio.size == 0:
            return np.ones(flat.size, dtype=self.dtype)
        values = self._cache["values"]
        if values is None:
            values = self._cache["values"] = np.full(h * w, np.nan)
        todo = flat[np.isnan(values[flat])]
        if todo.size:
            from depthkit.kernels import idw_log_field

            mask = np.zeros(h * w, dtype=bool)
            mask[todo] = True
            new = idw_log_field(u, v, np.log(ratio), h, w, int(min(k, ratio.size)), 0.5, mask.reshape(h, w)).ravel()
            values[todo] = new[todo]
        return values[flat].astype(self.dtype)

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = self.at(np.arange(self.shape[0] * self.shape[1])).reshape(self.shape)
        return out if dtype is None else out.astype(dtype)


def field_values(field, flat: np.ndarray) -> np.ndarray:
    """Values of an H×W (or H·W) array or a `RatioField` at the flat pixel indices `flat`."""
    if isinstance(field, RatioField):
        return field.at(flat)
    return np.asarray(field).ravel()[flat]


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


def _grouped_median(values: np.ndarray, group: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """np.median of `values` per group, for each of the sorted `ids` (every id has a value)."""
    order = np.lexsort((values, group))
    v, g = values[order], group[order]
    start = np.searchsorted(g, ids)
    n = np.diff(np.append(start, g.size))
    lo, hi = v[start + (n - 1) // 2], v[start + n // 2]
    return np.where(n % 2 == 1, lo, (lo + hi) / 2)


#: `context_agrees` keeps its one neighbour list while it has at most this many entries (samples × neighbours);
#: past it (thousands of samples in large objects) the list is short and rows it misses query trees of their own,
#: so memory and time stay about linear in the samples (20,000 samples on 320×240: 6.5 GB and 91 s before).
CONTEXT_MAX_ENTRIES = 4_000_000


def context_agrees(points: np.ndarray, ratio: np.ndarray, owner: np.ndarray, neighbours: int = 8) -> dict:
    """{object id: bool} — do the samples around an object predict its own samples as well as they do each other?

    For each object with samples: e_ctx = median |log ratio error| of its samples predicted
    from every *other* object's samples (`ratio_at`), e_own = the same predicted from its own
    other samples (leave one out; +inf with a single sample). True when e_ctx ≤ e_own: the
    object moves with its surroundings, so the whole-frame field is the better start; False:
    it is misplaced on its own, so only its own samples should shape its correction.
    One k-d tree query over all samples (as many neighbours as the largest object has samples,
    plus `neighbours` + 1) serves both; an object whose own neighbours that list misses gets
    a tree of its own.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    logr = np.log(np.asarray(ratio, dtype=np.float64))
    owner = np.asarray(owner)
    n_all = len(points)
    ids, inv, counts = np.unique(owner, return_inverse=True, return_counts=True)
    out = {int(o): False for o in ids[counts == n_all].tolist()}  # nothing around it
    if n_all == 0 or len(out) == ids.size:
        return out
    n_own = counts[inv]
    k = int(min(n_all, neighbours + 1 + counts.max()))
    if n_all * k > CONTEXT_MAX_ENTRIES:  # dense samples: a short list, and trees of their own for the rows it misses
        k = int(min(n_all, 4 * (neighbours + 1)))
    tree = cKDTree(points)
    d, i = tree.query(points, k=k)
    d, i = d.reshape(n_all, k), i.reshape(n_all, k)
    same = owner[i] == owner[:, None]

    def first(mask: np.ndarray, count: np.ndarray, skip: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Weighted log-ratio prediction from the first `count` entries of each row where `mask` holds."""
        rank = np.cumsum(mask, axis=1) - skip
        take = mask & (rank >= 1) & (rank <= count[:, None])
        wgt = np.where(take, 1.0 / np.maximum(d, 0.5) ** 2, 0.0)
        got = take.sum(1)
        return (wgt * logr[i]).sum(1) / np.maximum(wgt.sum(1), 1e-300), got

    k_other = np.minimum(neighbours, n_all - n_own)
    pred_ctx, got_ctx = first(~same, k_other)
    for m in np.unique(inv[got_ctx < k_other]).tolist():  # rows deep inside a large object (dense samples only)
        sel = np.flatnonzero((inv == m) & (got_ctx < k_other))
        rest = np.flatnonzero(inv != m)
        kk = int(k_other[sel[0]])
        d2, i2 = cKDTree(points[rest]).query(points[sel], k=kk)
        d2, i2 = d2.reshape(sel.size, kk), rest[i2.reshape(sel.size, kk)]
        wgt = 1.0 / np.maximum(d2, 0.5) ** 2
        pred_ctx[sel] = (wgt * logr[i2]).sum(1) / wgt.sum(1)
        got_ctx[sel] = kk
    k_self = np.minimum(neighbours, n_own - 1)
    pred_own, got_own = first(same, k_self, skip=1)  # the first own entry is the sample itself
    obj = inv
    e_ctx = _grouped_median(np.abs(pred_ctx - logr), obj, np.arange(ids.size))
    own_ok = got_own == k_self
    complete = np.bincount(obj, own_ok, minlength=ids.size) == counts
    e_own = np.full(ids.size, np.inf)
    multi = counts >= 2
    if (complete & multi).any():
        med = _grouped_median(np.abs(pred_own - logr), obj, np.arange(ids.size))
        e_own[complete & multi] = med[complete & multi]
    for m in np.flatnonzero(multi & ~complete).tolist():
        sel = np.flatnonzero(obj == m)
        kk = min(neighbours + 1, sel.size)
        d2, i2 = cKDTree(points[sel]).query(points[sel], k=kk)
        d2, i2 = d2[:, 1:], i2[:, 1:]  # drop each sample itself
        wgt = 1.0 / np.maximum(d2, 0.5) ** 2
        e_own[m] = np.median(np.abs((wgt * logr[sel][i2]).sum(1) / wgt.sum(1) - logr[sel]))
    ctx_ok = got_ctx == k_other
    for m, oid in enumerate(ids.tolist()):
        if oid in out:
            continue
        if not ctx_ok[obj == m].all():  # cannot happen (k >= others needed + own count), kept as a guard
            sel = obj == m
            e_ctx[m] = np.median(np.abs(np.log(ratio_at(points[~sel], np.exp(logr[~sel]), points[sel], neighbours))
                                        - logr[sel]))
        out[int(oid)] = bool(e_ctx[m] <= e_own[m])
    return out


def _energy(name: str):
    import open3d as o3d

    return {"spokes": o3d.geometry.DeformAsRigidAsPossibleEnergy.Spokes,
            "smoothed": o3d.geometry.DeformAsRigidAsPossibleEnergy.Smoothed}[name]


def _arap_call(vertices: np.ndarray, triangles: np.ndarray, a_idx: np.ndarray, a_pos: np.ndarray, iterations: int,
               energy: str, smoothed_alpha: float, stats: DeformStats) -> np.ndarray | None:
    """One Open3D ARAP call on a connected mesh (local indices): its V×3 result; None (noted) when Open3D throws."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh()
    mesh.vertices = o3d.utility.Vector3dVector(vertices)
    mesh.triangles = o3d.utility.Vector3iVector(triangles.astype(np.int32))
    t0 = time.perf_counter()
    try:
        result = mesh.deform_as_rigid_as_possible(o3d.utility.IntVector(a_idx.astype(np.int32).tolist()),
                                                  o3d.utility.Vector3dVector(a_pos), int(iterations),
                                                  energy=_energy(energy), smoothed_alpha=float(smoothed_alpha))
        return np.asarray(result.vertices)
    except RuntimeError as err:
        stats.notes.append(f"ARAP failed on a {len(vertices)}-vertex component: {str(err).splitlines()[0]}")
        return None
    finally:
        stats.arap_seconds += time.perf_counter() - t0


def _arap_solve(vertices: np.ndarray, triangles: np.ndarray, a_idx: np.ndarray, a_pos: np.ndarray, iterations: int,
                energy: str, smoothed_alpha: float, stats: DeformStats) -> np.ndarray | None:
    """ARAP of a connected mesh (local indices) onto its anchors; None when it failed or collapsed.

    ARAP keeps metric size, so anchors that ask for a much shallower mesh (a prediction 20 times too deep) crumple
    it, vertices passing behind the camera; such a component is solved once more from its start scaled along the
    rays by the anchors' median depth ratio (the mesh's own shape at the depth they ask for).
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        wanted = np.asarray(a_pos)[:, 2] / vertices[a_idx, 2]
    new = _arap_call(vertices, triangles, a_idx, a_pos, iterations, energy, smoothed_alpha, stats)
    if new is None:
        stats.components_failed += 1
        return None
    bad = collapsed(vertices, new, wanted)
    if not bad.any():
        return new
    usable = wanted[np.isfinite(wanted) & (wanted > 0)]
    scale = float(np.median(usable)) if usable.size else 1.0
    if scale != 1.0:
        again = _arap_call(vertices * scale, triangles, a_idx, a_pos, iterations, energy, smoothed_alpha, stats)
        if again is not None and not collapsed(vertices, again, wanted).any():
            stats.notes.append(f"ARAP crumpled a {len(vertices)}-vertex component; solved again from its start "
                               f"scaled x{scale:.3g} along the rays")
            return again
    stats.collapsed_vertices += int(bad.sum())
    stats.components_failed += 1
    stats.notes.append(f"ARAP collapsed {int(bad.sum())} of {len(vertices)} vertices; component kept")
    return None


#: A component is deformed on a coarse sub-lattice only when it has more vertices than this.
COARSE_MIN_VERTICES = 64
#: Small components (spokes energy) are solved together, up to this many vertices per Open3D call.
BATCH_MAX_VERTICES = 4000


def _coarse_arap(vertices: np.ndarray, comp: np.ndarray, comps: np.ndarray, anchor_idx: np.ndarray,
                 anchor_pos: np.ndarray, pixels: np.ndarray, width: int, coarse_pixels: float, iterations: int,
                 energy: str, smoothed_alpha: float,
                 stats: DeformStats) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ARAP of lattice components on their every-f-th vertex, the displacement carried to all their vertices.

    `comp` (V,) component label per vertex, `comps` the components to try. The lattice step
    s is the gcd of their vertex pixel coordinates; the coarse lattice keeps the vertices at
    multiples of F = s·f (f = ⌊coarse_pixels / s⌋ ≥ 2), triangulated per component like
    `triangulate.grid`. Each anchor moves the nearest coarse vertex of its component (≤ 2F px
    away: a strip along a mask or image border has none of its own) by its own displacement
    (several: their mean); after ARAP (Open3D, per coarse
    component) each vertex takes the bilinear interpolation of the displacements of its
    coarse cell's corners in its component (else its nearest coarse vertex's), and the
    anchors are set exactly onto their targets. Returns (V×3 vertices with those components
    moved, (n_comp,) bool handled here, (n_comp,) bool failed: a handled component whose
    coarse solve failed or collapsed is left as it came in; components that do not suit —
    too few coarse vertices, an anchor far from every one — are not handled and go to the
    full-resolution solve).
    """
    from depthkit.geometry import nearest_own
    from depthkit.meshing import grid_triangles

    out = vertices.copy()
    handled = np.zeros(int(comp.max()) + 1, dtype=bool)
    none = (out, handled, handled.copy())
    member = np.zeros(handled.size, dtype=bool)
    member[comps] = True
    sel = np.flatnonzero(member[comp] & (pixels >= 0))
    if sel.size == 0:
        return none
    u, v = pixels % width, pixels // width
    s = int(np.gcd.reduce(np.concatenate([u[sel], v[sel]]))) or 1
    f = int(coarse_pixels // s)
    if f < 2:
        return none
    big = s * f
    keep = sel[(u[sel] % big == 0) & (v[sel] % big == 0)]
    gh, gw = int(v[keep].max()) // big + 1 if keep.size else 1, int(u[keep].max()) // big + 1 if keep.size else 1
    slot = (v[keep] // big) * gw + u[keep] // big
    if keep.size == 0 or np.unique(slot).size != slot.size:  # pixels shared between components: not a lattice
        return none
    objects = -np.ones(gh * gw, dtype=np.int64)
    objects[slot] = comp[keep]
    depth = np.zeros(gh * gw)
    depth[slot] = vertices[keep, 2]
    lattices = grid_triangles(objects.reshape(gh, gw), depth.reshape(gh, gw))
    vertex_at = -np.ones(gh * gw, dtype=np.int64)
    vertex_at[slot] = keep
    # the coarse mesh of every suitable component, one after another
    a_comp = comp[anchor_idx]
    vert_parts, tri_parts, comp_parts, offset = [], [], [], 0
    for c in comps.tolist():
        lat = lattices.get(c)
        if lat is None or lat.n_vertices < 9:
            continue
        vert_parts.append(vertex_at[lat.pixels])
        tri_parts.append(lat.triangles + offset)
        comp_parts.append(np.full(lat.n_vertices, c))
        offset += lat.n_vertices
    if not vert_parts:
        return none
    cverts, ctris, ccomp = np.concatenate(vert_parts), np.concatenate(tri_parts), np.concatenate(comp_parts)
    present = np.zeros(handled.size, dtype=bool)
    present[ccomp] = True
    mine = np.flatnonzero(present[a_comp])
    j, found = nearest_own(np.stack([u[cverts], v[cverts]], axis=1), ccomp,
                           np.stack([u[anchor_idx[mine]], v[anchor_idx[mine]]], axis=1), a_comp[mine], 2.0 * big)
    ok = present.copy()
    ok[a_comp[mine[~found]]] = False  # an anchor far from every coarse vertex: solve that one in full
    use = np.flatnonzero(ok[ccomp])
    if use.size == 0:
        return none
    mine, j = mine[found & ok[a_comp[mine]]], j[found & ok[a_comp[mine]]]
    remap = -np.ones(cverts.size, dtype=np.int64)
    remap[use] = np.arange(use.size)
    cverts, ccomp = cverts[use], ccomp[use]
    ctris = remap[ctris]
    ctris = ctris[(ctris >= 0).all(axis=1)]  # a triangle's corners share one component: all kept or all dropped
    j = remap[j]
    delta = anchor_pos[mine] - vertices[anchor_idx[mine]]
    cnt = np.bincount(j, minlength=cverts.size)
    has = np.flatnonzero(cnt > 0)
    # float: bincount with weights (numpy's stub types every bincount as integer)
    mean_delta: np.ndarray = np.stack([np.bincount(j, delta[:, i], minlength=cverts.size) for i in range(3)], 1)[has]
    mean_delta /= cnt[has, None]
    start = vertices[cverts]
    inner = DeformStats()
    new, inner_moved = arap_by_component(start, ctris, has, start[has] + mean_delta, iterations, energy,
                                         smoothed_alpha, inner)
    stats.arap_seconds += inner.arap_seconds
    stats.notes.extend(inner.notes)
    stats.collapsed_vertices += inner.collapsed_vertices
    disp_c = new - start
    failed = np.zeros(handled.size, dtype=bool)
    failed[ccomp[has[~inner_moved[has]]]] = True  # an anchored coarse piece whose solve failed or collapsed
    # bilinear interpolation over the corners of each vertex's coarse cell that belong to its component
    targets = np.flatnonzero(ok[comp] & (pixels >= 0))
    cell = -np.ones(gh * gw, dtype=np.int64)
    cell[(v[cverts] // big) * gw + u[cverts] // big] = np.arange(cverts.size)
    fu, fv = u[targets] / big, v[targets] / big
    iu, iv = np.floor(fu).astype(np.int64), np.floor(fv).astype(np.int64)
    au, av = fu - iu, fv - iv
    num = np.zeros((targets.size, 3))
    den = np.zeros(targets.size)
    for du, dv, wgt in ((0, 0, (1 - au) * (1 - av)), (1, 0, au * (1 - av)), (0, 1, (1 - au) * av), (1, 1, au * av)):
        x, y = iu + du, iv + dv
        inside = (x < gw) & (y < gh) & (wgt > 0)
        c = np.full(targets.size, -1, dtype=np.int64)
        c[inside] = cell[y[inside] * gw + x[inside]]
        good = c >= 0
        good[good] = ccomp[c[good]] == comp[targets[good]]
        num[good] += wgt[good, None] * disp_c[c[good]]
        den[good] += wgt[good]
    got = den > 0
    out[targets[got]] += num[got] / den[got, None]
    lone = targets[~got]
    if lone.size:
        jl, fl = nearest_own(np.stack([u[cverts], v[cverts]], axis=1), ccomp, np.stack([u[lone], v[lone]], axis=1),
                             comp[lone], float(4 * max(gh, gw) * big))
        out[lone[fl]] += disp_c[jl[fl]]
    a_ok = ok[a_comp]
    out[anchor_idx[a_ok]] = anchor_pos[a_ok]
    with np.errstate(invalid="ignore", divide="ignore"):
        wanted = np.asarray(anchor_pos)[:, 2] / vertices[anchor_idx, 2]
    bad = collapsed(vertices[targets], out[targets], wanted)
    stats.collapsed_vertices += int(bad.sum())
    failed[np.unique(comp[targets[bad]])] = True
    failed &= ok
    for c in np.flatnonzero(failed).tolist():
        members = comp == c
        stats.notes.append(f"coarse ARAP failed or collapsed on a {int(members.sum())}-vertex component; kept")
        out[members] = vertices[members]
    handled |= ok
    stats.components_coarse += int((ok & ~failed).sum())
    return out, handled, failed


#: An anchor within this many float32 steps (units in the last place) of its depth counts as met.
MET_ULPS = 4.0


def solvable_triangles(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """`triangles` without the degenerate ones (a repeated corner, or an area below 1e-12 of the longest edge's
    square), which ARAP's cotangent weights cannot take: one of them in a third-party plugin's mesh made Open3D
    throw "Failed to build solver" and the whole component was kept as predicted. depthkit's own meshes have none.

    >>> solvable_triangles(np.array([[0, 0, 1.0], [1, 0, 1], [0, 1, 1], [2, 0, 1]]),
    ...                    np.array([[0, 1, 2], [0, 0, 1], [0, 1, 3]])).tolist()
    [[0, 1, 2]]
    """
    if not len(triangles):
        return triangles
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest = np.max([((b - a) ** 2).sum(1), ((c - b) ** 2).sum(1), ((a - c) ** 2).sum(1)], axis=0)
    keep = area2 > 1e-12 * longest
    return triangles if keep.all() else triangles[keep]


def arap_by_component(vertices: np.ndarray, triangles: np.ndarray, anchor_idx: np.ndarray, anchor_pos: np.ndarray,
                      iterations: int = 10, energy: str = "spokes", smoothed_alpha: float = 0.01,
                      stats: DeformStats | None = None, pixels: np.ndarray | None = None, width: int | None = None,
                      coarse_pixels: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """ARAP-deform each anchored connected component of a mesh on its own; keep the others.

    vertices V×3, triangles T×3, anchor_idx (K,) vertex indices, anchor_pos K×3 targets
    (a repeated index keeps its last target, as Open3D does). Returns (new V×3 vertices,
    (V,) bool "moved by ARAP"). A component whose solve fails or leaves a collapsed/NaN
    vertex is returned unchanged (counted in `stats`). A component whose anchors are all met
    already (within `MET_ULPS` float32 steps of their depth, at least 1e-7 m) is not solved:
    the input is ARAP's solution. With `pixels` ((V,)
    flat pixel per vertex), `width` and `coarse_pixels` > 0, a lattice component of more
    than `COARSE_MIN_VERTICES` vertices is deformed on a sub-lattice of spacing up to
    `coarse_pixels` px and its displacement carried to every vertex (`_coarse_arap`).
    """
    stats = stats if stats is not None else DeformStats()
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = solvable_triangles(vertices, np.asarray(triangles, dtype=np.int64).reshape(-1, 3))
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
    anchor_comp = comp[anchor_idx] if anchor_idx.size else np.array([], dtype=np.int64)
    anchored = np.unique(anchor_comp)
    stats.components_without_anchor += n_comp - anchored.size
    if anchored.size == 0:
        return out, moved
    # every anchor already met: ARAP's energy is zero at the input, which is the solution. "Met" is within
    # the float32 resolution of the depths the anchors come from (samples and predictions are float32 maps):
    # MET_ULPS units in the last place of the anchor's depth, at least 1e-7 m
    err = np.zeros(n_comp)
    tol = np.maximum(1e-7, MET_ULPS * np.finfo(np.float32).eps * np.abs(anchor_pos[:, 2]))
    np.maximum.at(err, anchor_comp, np.abs(anchor_pos - vertices[anchor_idx]).max(axis=1) / tol)
    met = np.zeros(n_comp, dtype=bool)
    met[anchored] = err[anchored] <= 1.0
    moved[met[comp]] = True
    stats.components_deformed += int(met.sum())
    todo = anchored[~met[anchored]]
    if todo.size == 0:
        return out, moved
    vorder = np.argsort(comp, kind="stable")
    vbounds = np.searchsorted(comp[vorder], np.arange(n_comp + 1))
    tri_comp = comp[triangles[:, 0]] if triangles.size else np.array([], dtype=np.int64)
    torder = np.argsort(tri_comp, kind="stable")
    tbounds = np.searchsorted(tri_comp[torder], np.arange(n_comp + 1))
    aorder = np.argsort(anchor_comp, kind="stable")
    abounds = np.searchsorted(anchor_comp[aorder], np.arange(n_comp + 1))
    local = np.full(len(vertices), -1, dtype=np.int64)
    if coarse_pixels > 0 and pixels is not None and width:
        sizes = np.diff(vbounds)
        big = todo[(sizes[todo] > COARSE_MIN_VERTICES) & (np.diff(tbounds)[todo] > 0)]
        if big.size:
            coarse_out, handled, failed = _coarse_arap(vertices, comp, big, anchor_idx, anchor_pos,
                                                       np.asarray(pixels), int(width), coarse_pixels, iterations,
                                                       energy, smoothed_alpha, stats)
            good = handled & ~failed
            out[good[comp]] = coarse_out[good[comp]]
            moved[good[comp]] = True
            stats.components_deformed += int(good.sum())
            stats.components_failed += int(failed.sum())
            todo = todo[~handled[todo]]
    group: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    group_vertices = 0

    def solve(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]) -> None:
        """ARAP of several components in one Open3D call (disjoint: the system is block-diagonal, so
        each block is the component's own solution); a failed or collapsed batch is solved one by one."""
        if len(parts) > 1:
            batch_stats = DeformStats()
            offsets = np.cumsum([0] + [p[0].size for p in parts])
            # offsets holds one more entry than parts (the total): strict=False drops it on purpose
            new = _arap_solve(np.concatenate([vertices[p[0]] for p in parts]),
                              np.concatenate([p[1] + o for p, o in zip(parts, offsets, strict=False)]),
                              np.concatenate([p[2] + o for p, o in zip(parts, offsets, strict=False)]),
                              np.concatenate([p[3] for p in parts]), iterations, energy, smoothed_alpha, batch_stats)
            stats.arap_seconds += batch_stats.arap_seconds
            if new is not None:
                for (vsel, _, _, _), o in zip(parts, offsets, strict=False):
                    out[vsel] = new[o:o + vsel.size]
                    moved[vsel] = True
                stats.components_deformed += len(parts)
                return
        for vsel, tri, a_idx, a_pos in parts:
            new = _arap_solve(vertices[vsel], tri, a_idx, a_pos, iterations, energy, smoothed_alpha, stats)
            if new is not None:
                out[vsel] = new
                moved[vsel] = True
                stats.components_deformed += 1

    for c in todo.tolist():
        vsel = vorder[vbounds[c]:vbounds[c + 1]]
        asel = aorder[abounds[c]:abounds[c + 1]]
        tsel = triangles[torder[tbounds[c]:tbounds[c + 1]]]
        local[vsel] = np.arange(vsel.size)
        a_idx, a_pos = local[anchor_idx[asel]], anchor_pos[asel]
        if tsel.size == 0:  # an isolated vertex: move it onto its anchor
            out[vsel[a_idx]] = a_pos
            moved[vsel[a_idx]] = True
            stats.components_deformed += 1
            continue
        part = (vsel, local[tsel], a_idx, a_pos)
        if energy != "spokes" or vsel.size > BATCH_MAX_VERTICES:  # "smoothed" scales by the mesh's area
            solve([part])
            continue
        if group_vertices + vsel.size > BATCH_MAX_VERTICES:
            solve(group)
            group, group_vertices = [], 0
        group.append(part)
        group_vertices += vsel.size
    if group:
        solve(group)
    return out, moved


def deform_packed(packed, pixels: np.ndarray, sparse_flat: np.ndarray, align: list[str] | str = "none",
                  iterations: int = 10, energy: str = "spokes", smoothed_alpha: float = 0.01,
                  stats: DeformStats | None = None, on_rays: bool = False, min_anchors: int = 1,
                  align_ratio: np.ndarray | None = None, width: int | None = None,
                  coarse_pixels: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """`deform_vertices` for many meshes at once (`depthkit.meshing.PackedMeshes`), one start mode per mesh.

    `pixels` (V,) flat pixel per vertex (−1 none) of the packed vertices; `align` one mode
    per mesh (or one for all); `coarse_pixels` see `arap_by_component`. Returns (V×3 new
    vertices, (V,) bool moved), exactly what `deform_vertices` gives mesh by mesh.
    """
    stats = stats if stats is not None else DeformStats()
    n_mesh = int(packed.ids.size)
    modes = [align] * n_mesh if isinstance(align, str) else list(align)
    stats.meshes += n_mesh
    vertices = np.asarray(packed.vertices, dtype=np.float64)
    vm = packed.vertex_mesh
    pixels = np.asarray(pixels, dtype=np.int64)
    inside = pixels >= 0
    sample = np.zeros(len(pixels))
    sample[inside] = sparse_flat[pixels[inside]]
    anchor = (sample > 0) & (vertices[:, 2] > 0)
    count = np.bincount(vm[anchor], minlength=n_mesh)
    active = (count > 0) & (count >= min_anchors)
    stats.meshes_with_anchors += int(active.sum())
    stats.anchors += int(count[active].sum())
    if not active.any():
        return vertices.copy(), np.zeros(len(vertices), dtype=bool)
    start = vertices.copy()
    mode_arr = np.array(modes, dtype=object)
    field = active & (mode_arr == "field")
    if field.any() and align_ratio is not None:
        sel = np.flatnonzero(field[vm] & inside)
        start[sel] = vertices[sel] * field_values(align_ratio, pixels[sel])[:, None]
    for m in np.flatnonzero(active & (mode_arr != "field") & (mode_arr != "none") & (mode_arr != "auto")).tolist():
        a, b = int(packed.vstart[m]), int(packed.vstart[m + 1])
        vv, pp, ss = vertices[a:b], pixels[a:b], sample[a:b]
        k = np.flatnonzero(anchor[a:b])
        if modes[m] == "own_field":
            if not width:
                continue
            ins = pp >= 0
            xy = np.stack([pp % width, pp // width], axis=1)
            r = np.ones(len(pp))
            r[ins] = ratio_at(xy[k], ss[k] / vv[k, 2], xy[ins])
            start[a:b] = vv * r[:, None]
        else:
            s_, t_ = fit_alignment(vv[k, 2], ss[k], modes[m])
            if (s_, t_) != (1.0, 0.0):
                start[a:b] = apply_alignment(vv, s_, t_)
    act = np.flatnonzero(active[vm])
    local = np.full(len(vertices), -1, dtype=np.int64)
    local[act] = np.arange(act.size)
    tri = np.asarray(packed.triangles, dtype=np.int64)
    tri = local[tri[active[packed.triangle_mesh]]] if tri.size else tri
    k = np.flatnonzero(anchor & active[vm])
    targets = start[k] * (sample[k] / start[k, 2])[:, None]
    sub, sub_moved = arap_by_component(start[act], tri, local[k], targets, iterations, energy, smoothed_alpha, stats,
                                       pixels=pixels[act], width=width, coarse_pixels=coarse_pixels)
    out = start
    out[act] = sub
    moved = np.zeros(len(vertices), dtype=bool)
    moved[act] = sub_moved
    if on_rays:
        out = vertices * (out[:, 2] / np.where(vertices[:, 2] > 0, vertices[:, 2], 1.0))[:, None]
    out[~moved] = vertices[~moved]  # components without an anchor (or whose solve failed): as they came in
    return out, moved


def deform_vertices(vertices: np.ndarray, triangles: np.ndarray, pixels: np.ndarray, sparse_flat: np.ndarray,
                    iterations: int = 10, energy: str = "spokes", smoothed_alpha: float = 0.01,
                    align: str = "none", stats: DeformStats | None = None, on_rays: bool = False,
                    min_anchors: int = 1, align_ratio: np.ndarray | None = None,
                    width: int | None = None, coarse_pixels: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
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
    without an anchor come back exactly as they went in. `coarse_pixels`: see `arap_by_component`.
    Returns (new V×3 vertices, (V,) bool: moved by ARAP, i.e. in an anchored component).
    """
    from depthkit.meshing import PackedMeshes

    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    packed = PackedMeshes(np.zeros(1, dtype=np.int64), np.array([0, len(vertices)]), np.array([0, len(triangles)]),
                          vertices, triangles)
    return deform_packed(packed, pixels, sparse_flat, align, iterations, energy, smoothed_alpha, stats, on_rays,
                         min_anchors, align_ratio, width, coarse_pixels)


def snap_samples(sparse: np.ndarray, depth_pred: np.ndarray, owner: np.ndarray, vertex_pixels: dict,
                 radius: float = 2.0) -> np.ndarray:
    """H·W sample map moved onto mesh vertices: each sample anchors the nearest vertex of its own object.

    `owner` H×W object id per pixel (−1 none, as `project.pinhole`'s `aux["object_map"]`),
    `vertex_pixels` {object id: (V,) flat pixel per vertex}. A sample at pixel p of object o
    moves to o's nearest vertex pixel q (within `radius` px; else it is dropped) and keeps
    its ratio: the value written at q is depth_pred[q] · sparse[p] / depth_pred[p] (several
    samples on one vertex: their mean ratio). A sample on a vertex stays as it is, so with
    a full-resolution lattice this changes nothing but the samples of pixels without a vertex.
    Equidistant vertices: the first in mesh order (`depthkit.geometry.nearest_own`).
    """
    from depthkit.geometry import nearest_own_pixels

    h, w = sparse.shape
    pred = np.asarray(depth_pred, dtype=np.float64).ravel()
    flat = np.asarray(sparse, dtype=np.float64).ravel()
    sp = np.flatnonzero((flat > 0) & (pred > 0))
    ratio = flat[sp] / pred[sp]
    own = np.asarray(owner).ravel()[sp]
    ids = np.array(sorted(vertex_pixels), dtype=np.int64)
    vp_parts = [np.asarray(vertex_pixels[o], dtype=np.int64).ravel() for o in ids.tolist()]
    vmesh = np.repeat(np.arange(ids.size), [len(p) for p in vp_parts])
    vp = np.concatenate(vp_parts) if vp_parts else np.zeros(0, dtype=np.int64)
    keep = vp >= 0
    vp, vmesh = vp[keep], vmesh[keep]
    num = np.zeros(h * w)
    cnt = np.zeros(h * w)
    if ids.size and sp.size:
        m = np.clip(np.searchsorted(ids, own), 0, ids.size - 1)
        q = np.flatnonzero(ids[m] == own)
        j, near = nearest_own_pixels(vp, vmesh, sp[q], m[q], radius, (h, w))
        target = vp[j[near]]
        num = np.bincount(target, ratio[q[near]], minlength=h * w).astype(np.float64)
        cnt = np.bincount(target, minlength=h * w).astype(np.float64)
    out = np.zeros(h * w)
    has = cnt > 0
    out[has] = pred[has] * num[has] / cnt[has]
    # a sample exactly on a vertex keeps its value bit for bit when it is that vertex's only sample
    exact = sp[cnt[sp] == 1]
    out[exact] = flat[exact]
    return out


def sample_ratio_field(depth_pred: np.ndarray, sparse: np.ndarray, lazy: bool = False):
    """H×W correction field from the samples that fall on valid prediction (`ratio_field`).

    `lazy`: a `RatioField` that computes only the pixels asked for, instead of the whole array.
    """
    v, u = np.nonzero((sparse > 0) & (depth_pred > 0))
    if lazy:
        return RatioField(u, v, sparse[v, u] / depth_pred[v, u], sparse.shape)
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
