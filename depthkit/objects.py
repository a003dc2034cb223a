"""Object-level segmentation: colour regions merged by colour, 3-D continuity, convexity and size.

`segment_objects(rgb, sparse, intrinsics, depth=None)`:

1. a colour over-segmentation (Felzenszwalb & Huttenlocher 2004, scikit-image);
2. a first depth map: the given `depth` (an earlier prediction), else an internal pass of
   `depthkit.propagation.guided_plane_fit` with the colour regions as barriers; its points and
   pixel normals (`depthkit.gravity.pixel_normals`);
3. gravity and the room's structural planes — floor, ceiling, walls — from the dominant
   planes (`depthkit.gravity.find_layout`); every pixel on one of them is marked, and colour
   regions that straddle two planes (a white wall under a white ceiling) are cut along them;
4. a region adjacency graph (`depthkit.regions.RegionGraph`) of those regions; a region with
   most of its pixels on a structural plane takes its name (a wall region must be smooth,
   `wall_texture`; a region without `min_samples` samples, whose depth is extrapolated, must
   also match the structure's colour within `surface_colour`); touching regions of one plane
   merge — two walls meeting in a corner stay two objects;
5. neighbours merge, cheapest first, when their shared boundary is depth-continuous (at most
   half of its pixel pairs step by more than a surface seen at `grazing_deg` can, see
   `regions.discontinuity_step`) and
   - their common plane holds both (normals within `coplanar_deg`, RMS residual under
     `coplanar_residual` × depth) and their colours differ by less than `surface_colour`
     (CIELAB ΔE) — a structure grows this way too; or
   - the connection is convex (LCCP/CPC) and their intensity-normalised colours agree within
     `object_chroma` (faces of one object differ by shading); or
   - one of them has fewer than `min_samples` samples (its geometry is extrapolated) and the
     colours differ by less than `weak_colour`; an unnamed region joins a structure this way only
     when its predicted plane faces as the structure does (nearer horizontal than vertical for a
     floor or ceiling, nearer vertical for a wall);
6. regions smaller than `min_area` (fraction of the image) join their most similar neighbour
   (across a discontinuity, or into a structure they do not face as, last);
7. more than `max_segments` regions: the most similar neighbours merge until the cap holds;
8. a floor or ceiling segment whose samples mostly lie off its level (`structure_samples`) is renamed
   `object`: merging can grow a small ceiling region across a pillar or a wall panel; an `object`
   segment whose samples mostly lie on the floor or the ceiling (`structure_vote`) takes that name
   (`level_names_from_samples`);
9. shapes are regularised (`regularise_shapes`, `shape_radius`): strands thinner than 2r+1 pixels go to
   the nearest segment and every segment is one connected piece, so its lattice mesh is one piece;
10. a segment whose depth steps inside it (4-neighbours stepping more than `split_jump` × the
   discontinuity step, a chair merged with the wall behind it) is cut into its depth-continuous
   pieces, each with its name (`split_discontinuous`; pieces under `min_area` join the nearest
   piece), and shapes are regularised again: a mesh drops triangles across such a step, so the
   uncut segment's mesh would be several pieces.

Without enough depth to estimate gravity (fewer than `min_gravity_samples` samples, or too
little horizontal/vertical surface) nothing is named: every segment is `object`, and
`info["notes"]` says why. Returns `ObjectSegmentation` (labels H×W int32 1..K, names
{id: name}, gravity, the depth used, a log). All thresholds are physical (degrees, fractions
of depth, metres, fractions of the image, colour differences); `CRITERIA` lists them.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields, make_dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from depthkit.camera import Intrinsics, backproject
from depthkit.regions import E_JUMP, E_LEN, RegionGraph, discontinuity_step

#: Every criterion of `segment_objects`: name -> (default, one-line doc, minimum, maximum).
#: Physical units throughout; "tuned" marks the values chosen by inspecting frames (see README).
CRITERIA: dict[str, tuple] = {
    "scale": (100.0, "Felzenszwalb scale of the colour over-segmentation (larger = fewer regions)", 1e-6, None),
    "sigma": (0.8, "Felzenszwalb pre-smoothing (pixels)", 0.0, 100.0),
    "min_size": (30, "smallest colour region (pixels)", 1, 10**9),
    "grazing_deg": (85.0, "a depth step no surface seen at less than this angle to its normal makes "
                    "is a discontinuity (degrees)", 45.0, 89.9),
    "coplanar_deg": (15.0, "largest angle between the normals of one surface (degrees)", 0.0, 90.0),
    "coplanar_residual": (0.01, "largest RMS residual of two regions' common plane, fraction of depth", 0.0, None),
    "convex_tolerance_deg": (10.0, "normals closer than this make a smooth (convex) connection (degrees)", 0.0, 90.0),
    "surface_colour": (25.0, "largest colour difference (CIELAB ΔE) of regions of one plane that merge", 0.0, None),
    "object_chroma": (5.0, "largest difference (×100) of the intensity-normalised colours (r, g, b)/(r+g+b) of "
                      "convexly connected regions that merge: faces of one object differ by shading", 0.0, None),
    "weak_colour": (8.0, "largest ΔE of regions whose geometry is not measured (too few samples)", 1e-3, None),
    "min_samples": (3, "depth samples a region needs for its own plane to count", 1, None),
    "min_area": (0.005, "smallest object, fraction of the image; smaller regions join a neighbour", 0.0, 1.0),
    "shape_radius": (2, "segments lose strands thinner than 2·radius+1 pixels and are made one piece each "
                     "(so a lattice mesh of a segment is one piece); 0 = off", 0, 10),
    "max_segments": (255, "cap on the number of objects (more are merged down, with a warning)", 1, 65535),
    "horizontal_deg": (45.0, "floor/ceiling normals lie within this of gravity (degrees): nearer horizontal than "
                       "vertical (the prediction tilts sparsely sampled floors)", 0.0, 90.0),
    "vertical_deg": (20.0, "wall normals lie within this of horizontal (degrees)", 0.0, 90.0),
    "wall_texture": (2.0, "largest mean lightness gradient inside a wall region (CIELAB L per pixel): "
                     "painted walls are smooth", 0.0, None),
    "structure_area": (0.01, "smallest floor, ceiling or wall plane, fraction of the image", 1e-4, 1.0),
    "plane_tolerance": (0.03, "a pixel lies on a structural plane within this fraction of its depth", 0.0, None),
    "plane_margin": (0.05, "... or within this many metres", 1e-3, 10.0),
    "min_camera_height": (1.0, "metres: the floor is at least this far below a hand-held camera", 0.0, None),
    "outside_fraction": (0.02, "fraction of the image that may lie below the floor / above the ceiling", 0.0, 1.0),
    "wall_outside_fraction": (0.2, "fraction of the image that may lie behind a wall, seen through its extent "
                              "(doors and windows are openings)", 0.0, 1.0),
    "front_depth": (0.8, "metres: measured points this close behind a vertical plane (and inside its extent) "
                    "are a wall behind the front of furniture", 0.0, None),
    "front_samples": (0.2, "largest number of samples just behind a wall (within front_depth), as a fraction "
                      "of the samples on it", 0.0, None),
    "structure_vote": (0.67, "a region with min_samples samples belongs to the structural plane that holds this "
                       "fraction of them (samples are measured; the prediction between them is not)", 0.0, 1.0),
    "structure_samples": (0.5, "a floor or ceiling segment holding min_samples samples keeps its name only when "
                          "this fraction of them lies on its plane (after merging: a region grown across a pillar "
                          "or a wall panel is measured off the level)", 0.0, 1.0),
    "split_jump": (1.0, "segments are cut where their depth steps (4-neighbours) by more than this many times the "
                   "discontinuity step of grazing_deg, so each one's mesh is one piece; 0 = off", 0.0, None),
    "merge_named": (0.0, "CIELAB ΔE: touching segments of one structural name (two walls meeting in a corner, "
                    "floor pieces) whose shared boundary is depth-continuous merge into one object when their colours "
                    "differ by less than this; 0 = off (measured: it costs covering against label13, see "
                    "benchmarks/objects.md)", 0.0, None),
    "min_gravity_samples": (20, "fewer depth samples: no gravity estimate, every segment is 'object'", 0, None),
}

#: name -> (doc, minimum, maximum), for the plugin's parameters.
CRITERIA_DOCS: dict[str, tuple] = {k: v[1:] for k, v in CRITERIA.items()}

if TYPE_CHECKING:  # a dataclass made from CRITERIA at run time: mypy cannot see its fields
    ObjectCriteria = Any
else:
    ObjectCriteria = make_dataclass(
        "ObjectCriteria", [(k, type(v[0]), field(default=v[0])) for k, v in CRITERIA.items()], frozen=True)
ObjectCriteria.__doc__ = "Thresholds of `segment_objects`; see `CRITERIA` for each one's meaning and unit."
ObjectCriteria.__module__ = __name__

OBJECT_DEFAULTS = ObjectCriteria()

#: The structures `level_names_from_samples` checks: one height each, so a region spanning heights is none of them.
LEVEL_NAMES = ("floor", "ceiling")


@dataclass
class ObjectSegmentation:
    """Result of `segment_objects`."""

    labels: np.ndarray                       # H×W int32, 1..K
    names: dict[int, str]                    # id -> "floor" | "ceiling" | "wall" | "object"
    gravity: np.ndarray | None               # unit "down" vector in the camera frame, or None
    depth: np.ndarray                        # the depth the geometry was measured on (H×W metres)
    info: dict = field(default_factory=dict)


def colour_lab(rgb: np.ndarray) -> np.ndarray:
    """H×W×3 float32 CIELAB (L 0..100) of an H×W×3 uint8 sRGB image."""
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.float32) / 255.0, cv2.COLOR_RGB2Lab)


def colour_regions(rgb: np.ndarray, criteria: ObjectCriteria) -> np.ndarray:
    """Felzenszwalb over-segmentation, H×W int32 labels 1..K."""
    from skimage.segmentation import felzenszwalb

    from depthkit.segmentation import relabel_sequential

    seg = felzenszwalb(rgb, scale=criteria.scale, sigma=criteria.sigma, min_size=criteria.min_size)
    return relabel_sequential(np.asarray(seg, dtype=np.int64) + 1)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(float(a @ b)), -1.0, 1.0))))


class _Costs:
    """Merge costs over a `RegionGraph` (1.0 = the merge limit)."""

    def __init__(self, graph: RegionGraph, c: ObjectCriteria, names: dict[int, str] | None = None,
                 down: np.ndarray | None = None):
        self.g, self.c = graph, c
        self.names = {} if names is None else names
        self.down = down

    def colour(self, a: int, b: int) -> float:
        return self.g.colour_distance(a, b)

    def continuous(self, a: int, b: int) -> bool:
        e = self.g.edges[a][b]
        return e[E_JUMP] <= 0.5 * e[E_LEN]

    def coplanar(self, a: int, b: int) -> bool:
        g, c = self.g, self.c
        na, _, _ = g.plane(a)
        nb, _, _ = g.plane(b)
        if _angle_deg(na, nb) > c.coplanar_deg:
            return False
        _, mu, res = g.union_plane(a, b)
        return res <= c.coplanar_residual * max(abs(mu[2]), 1e-3)

    def oriented(self, a: int, b: int) -> bool:
        """Whether the unnamed one of a, b faces as the named one's structure does.

        Its plane (fitted to its predicted points) must be nearer horizontal than vertical for a
        floor or ceiling (normal within 45° of gravity), nearer vertical for a wall: a white wall
        without samples below a white ceiling is no part of it. True without gravity.
        """
        if self.down is None:
            return True
        name = self.names.get(a) or self.names.get(b)
        normal, _, _ = self.g.plane(b if self.names.get(a) else a)
        up = abs(float(normal @ self.down)) >= np.sqrt(0.5)  # cos 45°
        return up != (name == "wall")

    def convex(self, a: int, b: int) -> bool:
        """LCCP/CPC convexity of the connection a–b (Stein et al. 2014, Schoeler et al. 2015).

        With camera-facing normals n and centroids c, the connection is convex when
        (n_a − n_b)·(c_a − c_b) > 0 — each centroid lies behind the other's plane, which for
        planar faces meeting along their boundary is exactly a convex edge — or when the
        normals differ by less than `convex_tolerance_deg` (a smooth continuation).
        """
        g, c = self.g, self.c
        na, ma, _ = g.plane(a)
        nb, mb, _ = g.plane(b)
        if _angle_deg(na, nb) < c.convex_tolerance_deg:
            return True
        return float((na - nb) @ (ma - mb)) > 0

    def merge(self, g: RegionGraph, a: int, b: int) -> float:
        """Cost of the main pass: a colour difference over the limit that the geometry allows.

        Structures (named regions) never merge with each other here; an unnamed region joins
        one when its geometry is unmeasured and its colour close (`weak_colour`), or when it
        continues the structure's plane in a similar colour (and, for a wall, is smooth).
        """
        c = self.c
        na, nb = self.names.get(a), self.names.get(b)
        if (na is not None and nb is not None) or not self.continuous(a, b):
            return np.inf
        d = self.colour(a, b)
        measured = g.samples[a] >= c.min_samples and g.samples[b] >= c.min_samples
        if not measured:
            if (na is None) != (nb is None) and not self.oriented(a, b):
                return np.inf  # an unmeasured region joins a structure only when it faces as the structure does
            return d / c.weak_colour
        if self.coplanar(a, b):
            if "wall" in (na, nb) and g.mean_texture(b if na == "wall" else a) > c.wall_texture:
                return np.inf
            return d / c.surface_colour
        if na is None and nb is None and self.convex(a, b):
            return g.chroma_distance(a, b) / c.object_chroma
        return np.inf

    def any(self, g: RegionGraph, a: int, b: int) -> float:
        """Cost of the size and cap passes: colour difference, discontinuities last."""
        d = self.colour(a, b) / 100.0
        if (self.names.get(a) is None) != (self.names.get(b) is None) and not self.oriented(a, b):
            d += 1.0  # joining a structure it does not face as: last, like a discontinuity
        return d if self.continuous(a, b) else 1.0 + d


def segment_objects(rgb: np.ndarray, sparse: np.ndarray, intrinsics: Intrinsics, depth: np.ndarray | None = None,
                    criteria: ObjectCriteria = OBJECT_DEFAULTS) -> ObjectSegmentation:
    """Object segments with structural names; see the module docstring.

    `rgb` H×W×3 uint8, `sparse` H×W metres (0 = no sample), `depth` H×W metres (> 0) or None.
    """
    from depthkit.gravity import find_layout, pixel_normals

    c = criteria
    h, w = sparse.shape
    info: dict = {}
    seg0 = colour_regions(rgb, c)
    info["colour_segments"] = int(seg0.max())
    if depth is None or not np.all(np.asarray(depth) > 0):
        from depthkit.propagation import guided_plane_fit

        depth = guided_plane_fit(rgb, sparse, labels=seg0)
        info["depth"] = "guided"
    else:
        info["depth"] = "given"
    depth = np.maximum(np.asarray(depth, dtype=np.float64), 1e-3)
    points = backproject(depth, intrinsics)
    jump = discontinuity_step(0.5 * (intrinsics.fx + intrinsics.fy), c.grazing_deg)
    normals, valid = pixel_normals(points, jump)
    n_samples = int(np.count_nonzero(sparse > 0))
    # gravity and the structural planes come from measured geometry only: colour regions holding a
    # sample (elsewhere the depth is extrapolated from other surfaces)
    held = np.bincount(seg0.ravel(), (sparse > 0).ravel().astype(np.float64))
    measured = (held >= 1)[seg0]
    vs, us = np.nonzero(sparse > 0)
    sample_points = backproject(np.asarray(sparse, dtype=np.float64), intrinsics)[vs, us]
    layout = find_layout(points, normals, valid & measured, n_samples, c, samples=sample_points)
    info.update(layout.info)
    structure = structure_pixels(points, normals, valid, layout, c)
    if layout.planes:  # colour regions that straddle two planes (a white wall under a white ceiling) are cut
        from skimage.measure import label as connected

        seg0 = connected(seg0.astype(np.int64) * (len(layout.planes) + 1) + structure + 1, background=0,
                         connectivity=1).astype(np.int32)
    graph = RegionGraph.build(seg0, colour_lab(rgb), points, sparse > 0, jump, rgb)
    graph.absorb_small(c.min_size, _Costs(graph, c).any, why="split")
    names: dict[int, str] = {}
    notes: list[str] = []
    if layout.down is None:
        notes.append(f"{layout.reason}; every segment is named 'object'")
        info["unnamed_because"] = layout.reason
    else:
        plane_of = _assign_structures(graph, seg0, structure, layout, c, sample_points, vs * w + us)
        names.update({r: layout.planes[j].name for r, j in plane_of.items()})
        info["structure_regions"] = len(plane_of)
        info["merged_structure"] = _merge_structures(graph, plane_of)
    costs = _Costs(graph, c, names, layout.down)
    start = len(graph.history)
    info["merged_geometry"] = graph.merge_greedy(costs.merge, why="geometry")
    _inherit_names(graph.history[start:], names, named_wins=True)
    min_px = c.min_area * h * w
    start = len(graph.history)
    info["merged_small"] = graph.absorb_small(min_px, costs.any, why="small")
    _inherit_names(graph.history[start:], names)
    regions = graph.regions()
    if len(regions) > c.max_segments:
        notes.append(f"{len(regions)} segments exceed the cap of {c.max_segments} (max_segments); "
                     "the most similar neighbours were merged")
        info["capped_from"] = len(regions)
        start = len(graph.history)
        graph.merge_greedy(costs.any, limit=np.inf, why="cap", max_merges=len(regions) - c.max_segments)
        _inherit_names(graph.history[start:], names)
    labels, out_names = _final_labels(graph, seg0, names)
    if layout.planes:
        info["unnamed_off_plane"], info["named_on_plane"] = level_names_from_samples(
            labels, out_names, layout.planes, sample_points, vs * w + us, c)
        if c.merge_named > 0:
            labels, out_names, info["merged_named"] = merge_named_neighbours(
                labels, out_names, colour_lab(rgb), points, sparse > 0, jump, c.merge_named)
    if c.shape_radius > 0:
        smooth, smooth_names = regularise_shapes(labels, out_names, c.shape_radius, max(1, int(c.min_area * h * w)))
        if smooth.max() <= c.max_segments:  # a split piece must not break the cap
            labels, out_names = smooth, smooth_names
    if c.split_jump > 0:
        pieces, piece_names = split_discontinuous(labels, out_names, depth, c.split_jump * jump,
                                                  max(1, int(c.min_area * h * w)))
        if c.shape_radius > 0:
            pieces, piece_names = regularise_shapes(pieces, piece_names, c.shape_radius,
                                                    max(1, int(c.min_area * h * w)))
        if pieces.max() <= c.max_segments:
            info["split_at_steps"] = [int(labels.max()), int(pieces.max())]  # segments before, after
            labels, out_names = pieces, piece_names
    info["segments"] = int(labels.max())
    if notes:
        info["notes"] = notes
    return ObjectSegmentation(labels, out_names, layout.down, depth.astype(np.float32), info)


def structure_pixels(points: np.ndarray, normals: np.ndarray, valid: np.ndarray, layout,
                     c: ObjectCriteria) -> np.ndarray:
    """H×W int: index of the structural plane each pixel lies on (in `layout.planes`), −1 for none.

    A pixel lies on a plane within max(`plane_margin`, `plane_tolerance`·z) and, where its
    normal is measured, with the normal within `vertical_deg` (walls) or `horizontal_deg`
    (floor, ceiling) of the plane's; of several, the nearest in units of the tolerance wins.
    """
    from depthkit.gravity import _tolerance

    h, w = valid.shape
    out = np.full(h * w, -1, dtype=np.int64)
    if not layout.planes:
        return out.reshape(h, w)
    pts = points.reshape(-1, 3)
    nrm = normals.reshape(-1, 3)
    ok_n = valid.ravel()
    tol = _tolerance(pts[:, 2], c)
    best = np.full(h * w, np.inf)
    for j, plane in enumerate(layout.planes):
        cos_a = np.cos(np.radians(c.vertical_deg if plane.name == "wall" else c.horizontal_deg))
        d = np.abs(plane.distance(pts)) / tol
        on = (d <= 1.0) & (~ok_n | ((nrm @ plane.normal) >= cos_a)) & (d < best)
        out[on] = j
        best[on] = d[on]
    return out.reshape(h, w)


def _assign_structures(graph: RegionGraph, labels: np.ndarray, structure: np.ndarray, layout,
                       c: ObjectCriteria, sample_points: np.ndarray | None = None,
                       sample_pixels: np.ndarray | None = None) -> dict[int, int]:
    """{region: index of its structural plane in `layout.planes`} for the regions on one.

    A region belongs to the plane that holds most of its pixels (`structure_pixels`) when that
    is at least half of them, or, when it holds `min_samples` of the measured samples
    (`sample_points` M×3 metres at flat pixel indices `sample_pixels`), to the plane that holds
    `structure_vote` of them: the samples are measured, the prediction between them is not
    (a white wall under a white ceiling can be predicted askew). A wall region must be smooth
    (`wall_texture`); a region without `min_samples` samples has extrapolated depth, so it
    also needs a colour within `surface_colour` (ΔE) of the measured part of that structure.
    """
    if not layout.planes:
        return {}
    k = len(graph.n)
    roots = graph.label_image(labels).ravel()
    st = structure.ravel()
    fracs = np.zeros((len(layout.planes), k))
    for j in range(len(layout.planes)):
        fracs[j] = np.bincount(roots, (st == j).astype(np.float64), k) / np.maximum(graph.n, 1.0)
    best = fracs.argmax(0)
    chosen = (fracs.max(0) >= 0.5) & graph.alive
    if sample_points is not None and len(sample_points):
        from depthkit.gravity import _tolerance

        at = roots[sample_pixels]
        held = np.bincount(at, minlength=k).astype(np.float64)
        tol = _tolerance(sample_points[:, 2], c)
        votes = np.stack([np.bincount(at, (np.abs(p.distance(sample_points)) <= tol).astype(np.float64), k)
                          for p in layout.planes])
        sure = graph.alive & (held >= c.min_samples) & (votes.max(0) >= c.structure_vote * held)
        best = np.where(sure, votes.argmax(0), best)
        chosen |= sure
    texture = graph.texture / np.maximum(graph.interior, 1.0)
    walls = np.array([p.name == "wall" for p in layout.planes])
    chosen &= ~(walls[best] & (texture > c.wall_texture))  # painted walls are smooth
    measured = graph.samples >= c.min_samples
    colours = {}
    for j in range(len(layout.planes)):
        m = chosen & measured & (best == j)
        if m.any():
            colours[j] = graph.colour[m].sum(0) / graph.n[m].sum()
    plane_of: dict[int, int] = {}
    for r in np.flatnonzero(chosen):
        j = int(best[r])
        if not measured[r]:
            ref = colours.get(j)
            if ref is None or float(np.linalg.norm(graph.mean_colour(int(r)) - ref)) > c.surface_colour:
                continue
        plane_of[int(r)] = j
    return plane_of


def level_names_from_samples(labels: np.ndarray, names: dict[int, str], planes: list, sample_points: np.ndarray,
                             sample_pixels: np.ndarray, c: ObjectCriteria) -> tuple[int, int]:
    """Floor/ceiling names (`LEVEL_NAMES`) checked against the measured samples; `names` is updated in place.

    Only segments holding at least `min_samples` samples (`sample_points` M×3 metres at flat pixel
    indices `sample_pixels`) are checked; the samples are measured, the prediction between them
    and the merges built on it are not. Returns (renamed, named):
    - a segment named floor or ceiling keeps its name only when `structure_samples` of its samples
      lie (within the plane tolerance) on its plane in `planes`, else it becomes `object`: merging
      can grow a small ceiling region across a pillar or a wall panel;
    - an `object` segment takes the name of the floor or ceiling plane that holds `structure_vote`
      of its samples (the rule `_assign_structures` applies to colour regions, applied again after
      the merges): a ceiling region whose prediction tilts away from the level, or that grew out
      of regions with too few samples each, is ceiling by its samples.
    Walls are neither unnamed nor named this way: unnaming on the 12 tuned frames cost wall recall
    0.74 -> 0.66 for +0.01 precision, and naming cost 0.02 precision (0.57 -> 0.55) on all 34 frames.
    """
    from depthkit.gravity import _tolerance

    levels = [(j, p) for j, p in enumerate(planes) if p.name in LEVEL_NAMES]
    if not len(sample_points) or not levels:
        return 0, 0
    at = labels.ravel()[sample_pixels]
    tol = _tolerance(sample_points[:, 2], c)
    on = {j: np.abs(p.distance(sample_points)) <= tol for j, p in levels}
    renamed = named = 0
    for sid, name in list(names.items()):
        if name not in LEVEL_NAMES and name != "object":
            continue
        mine = at == sid
        held = int(np.count_nonzero(mine))
        if held < c.min_samples:
            continue
        votes = {j: int(np.count_nonzero(on[j] & mine)) for j, _ in levels}
        if name in LEVEL_NAMES:
            if max((votes[j] for j, p in levels if p.name == name), default=0) < c.structure_samples * held:
                names[sid] = "object"
                renamed += 1
        else:
            j = max(votes, key=lambda i: votes[i])
            if votes[j] >= c.structure_vote * held:
                names[sid] = planes[j].name
                named += 1
    return renamed, named


def merge_named_neighbours(labels: np.ndarray, names: dict[int, str], lab: np.ndarray, points: np.ndarray,
                           sample_mask: np.ndarray, jump: float, max_colour: float,
                           which: tuple[str, ...] = ("wall",) + LEVEL_NAMES) -> tuple[np.ndarray, dict[int, str], int]:
    """Touching segments of one structural name merged: (H×W labels 1..K, names, merges).

    Two segments named alike (`which`) merge, most similar first, when at most half of their
    shared boundary's pixel pairs step in depth by more than `jump` (relative) and their mean
    colours (`lab` H×W×3 CIELAB) differ by less than `max_colour` (ΔE): the room's wall as one
    object, also across a corner. `points` H×W×3 metres, `sample_mask` H×W bool.
    """
    graph = RegionGraph.build(labels, lab, points, sample_mask, jump)
    named = dict(names)

    def cost(g: RegionGraph, a: int, b: int) -> float:
        na = named.get(a)
        if na not in which or named.get(b) != na:
            return np.inf
        e = g.edges[a][b]
        if e[E_JUMP] > 0.5 * e[E_LEN]:
            return np.inf
        return g.colour_distance(a, b) / max_colour

    merges = graph.merge_greedy(cost, why="named")
    _inherit_names(graph.history, named)
    out, out_names = _final_labels(graph, labels, named)
    return out, out_names, merges


def _merge_structures(graph: RegionGraph, plane_of: dict[int, int]) -> int:
    """Merge touching regions of the same structural plane (`plane_of`: region -> plane index, updated).

    Two walls meeting in a corner are two planes and stay two objects. Returns the number of merges.
    """
    merges = 0
    for a in sorted(plane_of):
        if a not in plane_of or not graph.alive[a]:
            continue
        stack = [a]
        while stack:
            r = stack.pop()
            for b in list(graph.edges.get(r, ())):
                if b != r and plane_of.get(b) == plane_of[a] and graph.alive[b]:
                    keep = graph.merge(r, b, why="structure")
                    gone = b if keep == r else r
                    plane_of[keep] = plane_of.pop(gone)
                    merges += 1
                    stack.append(keep)
                    break
    return merges


def _inherit_names(history: list[tuple[int, int, str, int]], names: dict[int, str], named_wins: bool = False) -> None:
    """Update `names` after merges: a merged region keeps the name of its larger part.

    With `named_wins`, a name beats no name whatever the sizes (a structure grows).
    """
    for kept, merged, _, larger in history:
        name_m = names.pop(merged, None)
        name_k = names.pop(kept, None)
        if named_wins and (name_m is None) != (name_k is None):
            name = name_m or name_k
        else:
            name = name_m if larger == merged else name_k
        if name is not None:
            names[kept] = name


def _final_labels(graph: RegionGraph, seg0: np.ndarray, names: dict[int, str]) -> tuple[np.ndarray, dict[int, str]]:
    """Sequential labels (by first appearance) and their names."""
    from depthkit.segmentation import relabel_sequential

    roots = graph.label_image(seg0)
    labels = relabel_sequential(roots)
    flat_r, flat_l = roots.ravel(), labels.ravel()
    _, first = np.unique(flat_l, return_index=True)
    out = {int(flat_l[i]): names.get(int(flat_r[i]), "object") for i in first if flat_l[i] > 0}
    return labels.astype(np.int32), out


def regularise_shapes(labels: np.ndarray, names: dict[int, str], radius: int,
                      min_px: int) -> tuple[np.ndarray, dict[int, str]]:
    """Segments without strands thinner than 2·`radius`+1 pixels, each one connected piece.

    Every segment is opened with a (2r+1)² square; the pixels that removes join the nearest
    remaining segment. A segment left in several pieces keeps each piece of at least `min_px`
    pixels as its own segment (same name); smaller pieces join their nearest neighbour. A mesh
    on a pixel lattice of one piece of mask then is one piece too. Returns sequential labels.
    """
    from scipy import ndimage
    from skimage.measure import label as connected

    from depthkit.segmentation import relabel_sequential

    lab = np.asarray(labels, dtype=np.int64)
    keep = np.zeros(lab.shape, dtype=bool)
    box = np.ones((2 * radius + 1, 2 * radius + 1), dtype=bool)
    for i, sl in enumerate(ndimage.find_objects(lab), start=1):
        if sl is None:
            continue
        sl = tuple(slice(max(s.start - radius, 0), s.stop + radius) for s in sl)
        m = lab[sl] == i
        keep[sl] |= ndimage.binary_opening(m, structure=box) & m
    if not keep.any():
        return relabel_sequential(lab).astype(np.int32), {1: names.get(int(lab.flat[0]), "object")}

    def fill(mask_keep: np.ndarray, values: np.ndarray) -> np.ndarray:
        _, (iv, iu) = ndimage.distance_transform_edt(~mask_keep, return_indices=True)
        return np.where(mask_keep, values, values[iv, iu])

    lab = fill(keep, lab)
    pieces = connected(lab, background=0, connectivity=1)
    sizes = np.bincount(pieces.ravel())
    big = sizes[pieces] >= min_px
    if not big.all() and big.any():
        pieces = fill(big, pieces)
        lab = fill(big, lab)
    out = relabel_sequential(pieces)
    flat_o, flat_l = out.ravel(), lab.ravel()
    _, first = np.unique(flat_o, return_index=True)
    out_names = {int(flat_o[i]): names.get(int(flat_l[i]), "object") for i in first if flat_o[i] > 0}
    return out.astype(np.int32), out_names


def split_discontinuous(labels: np.ndarray, names: dict[int, str], depth: np.ndarray, jump: float,
                        min_px: int) -> tuple[np.ndarray, dict[int, str]]:
    """Segments cut where their depth steps: (H×W labels 1..K, names).

    Pixels of one segment stay together when a chain of 4-neighbours joins them whose relative
    depth steps are at most `jump` (`regions.discontinuity_step`): a segment that spans an
    occlusion edge (a chair before the wall it was merged with) becomes one segment per side,
    each with the segment's name, so its mesh (which drops triangles across the step) is one
    piece. Pieces under `min_px` pixels join the nearest larger piece.
    """
    from scipy import ndimage
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from depthkit.regions import neighbour_pairs
    from depthkit.segmentation import relabel_sequential

    lab = np.asarray(labels, dtype=np.int64)
    h, w = lab.shape
    z = np.asarray(depth, dtype=np.float64).ravel()
    lf = lab.ravel()
    a, b = neighbour_pairs(lab)
    keep = (lf[a] == lf[b]) & (np.abs(z[a] - z[b]) <= jump * np.minimum(z[a], z[b]))
    graph = coo_matrix((np.ones(int(keep.sum())), (a[keep], b[keep])), shape=(h * w, h * w))
    _, comp = connected_components(graph, directed=False)
    comp = comp.reshape(h, w) + 1
    sizes = np.bincount(comp.ravel())
    big = sizes[comp] >= min_px
    if big.any() and not big.all():
        _, (iv, iu) = ndimage.distance_transform_edt(~big, return_indices=True)
        comp = np.where(big, comp, comp[iv, iu])
        lab = np.where(big, lab, lab[iv, iu])
    out = relabel_sequential(comp)
    flat_o, flat_l = out.ravel(), lab.ravel()
    _, first = np.unique(flat_o, return_index=True)
    out_names = {int(flat_o[i]): names.get(int(flat_l[i]), "object") for i in first if flat_o[i] > 0}
    return out.astype(np.int32), out_names


def criteria_from(**overrides) -> ObjectCriteria:
    """`OBJECT_DEFAULTS` with the given fields replaced (unknown names raise TypeError)."""
    known = {f.name for f in fields(ObjectCriteria)}
    bad = set(overrides) - known
    if bad:
        raise TypeError(f"unknown object criteria: {', '.join(sorted(bad))}")
    return replace(OBJECT_DEFAULTS, **overrides)
