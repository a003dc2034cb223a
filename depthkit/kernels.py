"""Inner loops of the per-pixel work, in two implementations that give bit-identical results.

Each kernel has a numpy/scipy twin here and a compiled (numba) version in
`depthkit.kernels_numba`. The compiled one is faster per call, but a process pays
`import numba` (~0.35 s) plus loading its cached machine code (~0.6–1.2 s), and a fresh
machine compiles it first (5–10 s): that only pays over many frames or on large ones. So:

- `use_compiled(True)` switches this process to the compiled kernels (the runner's
  `FrameWorker` does so once per process for multi-frame commands: batch, evaluate, fuse);
- by default ("auto") a call takes the compiled kernel when its frame holds at least
  `COMPILED_PIXELS` pixels, or once this process has loaded the compiled kernels anyway;
  a single small `depthkit run` never imports numba.

Both give the same bits (same operations in the same order; tested with `np.array_equal`
in `tests/test_kernels.py`), so which one ran never shows in any output.

- `idw_log_field`: the inverse-distance weighted geometric mean of the `k` nearest scattered
  values at every pixel of an H×W grid (exact k nearest, ties to the lower point index).
- `two_sided_sum`: the two-sided recursive (domain-transform) sum along one axis of an H×W×C array.
- `triangle_components`: connected components of a triangle list.
- `nearest_on_lattice`: nearest point of the same group on an integer pixel lattice.
- `stable_order`: the stable sort order of integer ids (a counting sort where they are small).
"""
from __future__ import annotations

import math
import sys

import numpy as np

#: Frames of at least this many pixels (0.4 MP) take the compiled kernels in "auto" mode. Measured
#: (one `nyu+mesh` frame in a fresh process, cached kernels): 640×480 costs the same either way
#: (2.17 s numpy, 2.20 s compiled), 1280×960 8.6 s numpy, 7.0 s compiled.
COMPILED_PIXELS = 400_000

_MODULE = "depthkit.kernels_numba"
_forced: bool | None = None
_unavailable = False


def use_compiled(on: bool | None = True) -> None:
    """Process-wide choice: True the compiled kernels, False the numpy twins, None "auto" (the default)."""
    global _forced
    _forced = on


def compiled_for(pixels: int) -> bool:
    """Whether a call on a frame of `pixels` pixels takes the compiled kernel in this process."""
    if _forced is not None:
        return _forced and _compiled() is not None
    return (pixels >= COMPILED_PIXELS or _MODULE in sys.modules) and _compiled() is not None


def _compiled():
    """`depthkit.kernels_numba`, or None where numba cannot be imported (the twins give the same bits)."""
    global _unavailable
    if _unavailable:
        return None
    try:
        import importlib

        return importlib.import_module(_MODULE)
    except ImportError:
        _unavailable = True
        return None
    except Exception as err:  # numba refuses its environment (e.g. NUMBA_NUM_THREADS=0): the twins, same bits
        import logging

        from depthkit.errors import cause_line

        _unavailable = True
        logging.getLogger("depthkit").warning(
            "numba cannot be loaded (%s; check the NUMBA_* environment variables): using the numpy kernels "
            "(the same results, slower)", cause_line(err)[:160])
        return None


def warm_up() -> bool:
    """Load the compiled kernels now when this process was switched to them (`use_compiled(True)`).

    One tiny call of each (both float dtypes of the recursive sum): numba's import and the loading of
    its cached machine code (~1 s) are then paid at a worker's start-up instead of inside its first
    frame. Returns whether the compiled kernels are loaded.
    """
    if _forced is not True or _compiled() is None:
        return False
    idw_log_field(np.array([0.0, 1.0]), np.array([0.0, 1.0]), np.zeros(2), 2, 2, 1, 0.5, np.eye(2, dtype=bool))
    for dtype in (np.float32, np.float64):
        for axis in (0, 1):
            _compiled().two_sided_sum(np.zeros((2, 2, 1), dtype=dtype), np.ones((2, 2), dtype=dtype), axis)
    triangle_components(3, np.array([[0, 1, 2]], dtype=np.int64))
    one = np.zeros(1, dtype=np.int64)
    nearest_on_lattice(one, one, one, one + 1, one + 1, one, 2.0, 2, 2)
    _compiled().counting_order(one, 1)
    return True


# --- idw_log_field ------------------------------------------------------------------------------

def idw_log_field(pu: np.ndarray, pv: np.ndarray, logr: np.ndarray, height: int, width: int, k: int,
                  min_dist: float, mask: np.ndarray | None = None) -> np.ndarray:
    """H×W float64 exp(Σ w·logr / Σ w) over the `k` nearest points, w = 1 / max(d, min_dist)².

    `pu`, `pv`: (N,) float64 point coordinates (pixels, column and row); `logr`: (N,) values.
    The k nearest are exact (ties at equal distance: the lower point index first), summed
    nearest first. N ≥ 1, 1 ≤ k ≤ N. With `mask` (H×W bool) only those pixels are computed
    (NaN elsewhere), each to the same bits as the whole field.
    """
    if compiled_for(height * width):
        full = np.ones((height, width), dtype=bool) if mask is None else np.ascontiguousarray(mask, dtype=bool)
        return _compiled().idw_log_field(pu, pv, logr, height, width, k, min_dist, full)
    return idw_log_field_numpy(pu, pv, logr, height, width, k, min_dist, mask)


def _candidates(tree, pu: np.ndarray, pv: np.ndarray, x: np.ndarray, y: np.ndarray, kk: int,
                integer: bool) -> tuple[np.ndarray, np.ndarray]:
    """(Q×kk squared distances, Q×kk indices) of the k-d tree's `kk` nearest points, sorted by (d², index).

    Squared distances are the compiled kernel's du·du + dv·dv: recomputed, or with `integer`
    coordinates (every d² an integer below 2**50) the tree's distance squared and rounded,
    which is exact. A list not strictly increasing in d² (ties) is sorted again by (d², index).
    """
    d, j = tree.query(np.column_stack([x, y]), k=kk)
    d, j = d.reshape(x.size, kk), np.asarray(j, dtype=np.int64).reshape(x.size, kk)
    if integer:
        dd = np.rint(d * d)
    else:
        du, dv = pu[j] - x[:, None], pv[j] - y[:, None]
        dd = du * du + dv * dv
    tie = np.flatnonzero(~(dd[:, 1:] > dd[:, :-1]).all(axis=1))
    if tie.size:
        jt = np.sort(j[tie], axis=1)
        du, dv = pu[jt] - x[tie, None], pv[jt] - y[tie, None]
        dt = du * du + dv * dv
        order = np.argsort(dt, axis=1, kind="stable")  # by distance, then index
        dd[tie], j[tie] = np.take_along_axis(dt, order, 1), np.take_along_axis(jt, order, 1)
    return dd, j


def _k_nearest(pu: np.ndarray, pv: np.ndarray, x: np.ndarray, y: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(Q×k squared distances, Q×k point indices) of the k nearest points of each query, by (d², index).

    A k-d tree proposes k + 1 candidates; a query whose k-th distance equals the last
    candidate's (a tie that may reach past the list) asks again for twice as many, up to all N.
    """
    from scipy.spatial import cKDTree

    n = pu.size
    tree = cKDTree(np.column_stack([pu, pv]))
    span = max(np.ptp(pu) + np.ptp(x), np.ptp(pv) + np.ptp(y)) if x.size else 0.0
    integer = bool(span < 2.0 ** 24 and all(np.array_equal(a, np.rint(a)) for a in (pu, pv, x, y)))
    kk = min(n, k + 1)
    dd, j = _candidates(tree, pu, pv, x, y, kk, integer)
    d2, idx = dd[:, :k], j[:, :k]
    todo = np.flatnonzero(dd[:, k - 1] == dd[:, -1]) if kk < n else np.zeros(0, dtype=np.int64)
    while todo.size:
        kk = min(n, 2 * kk)
        dd, j = _candidates(tree, pu, pv, x[todo], y[todo], kk, integer)
        d2[todo], idx[todo] = dd[:, :k], j[:, :k]
        todo = todo[dd[:, k - 1] == dd[:, -1]] if kk < n else todo[:0]
    return d2, idx


def idw_log_field_numpy(pu: np.ndarray, pv: np.ndarray, logr: np.ndarray, height: int, width: int, k: int,
                        min_dist: float, mask: np.ndarray | None = None) -> np.ndarray:
    """The numpy/scipy twin of `kernels_numba.idw_log_field` (same bits): see `idw_log_field`."""
    pu, pv, logr = (np.asarray(a, dtype=np.float64) for a in (pu, pv, logr))
    if height * width == 0:
        return np.empty((height, width))
    if mask is not None:
        flat = np.flatnonzero(np.asarray(mask, dtype=bool).ravel())
        out = np.full(height * width, np.nan)
        if flat.size:
            out[flat] = _idw_at(pu, pv, logr, (flat % width).astype(np.float64), (flat // width).astype(np.float64),
                                k, min_dist)
        return out.reshape(height, width)
    gv, gu = np.mgrid[0:height, 0:width]
    return _idw_at(pu, pv, logr, gu.ravel().astype(np.float64), gv.ravel().astype(np.float64), k,
                   min_dist).reshape(height, width)


def _idw_at(pu: np.ndarray, pv: np.ndarray, logr: np.ndarray, x: np.ndarray, y: np.ndarray, k: int,
            min_dist: float) -> np.ndarray:
    """(Q,) `idw_log_field` values at the query pixels (x, y) (Q,) each."""
    d2, idx = _k_nearest(pu, pv, x, y, k)
    wgt = 1.0 / np.maximum(np.ascontiguousarray(d2.T), min_dist * min_dist)  # k×Q
    term = wgt * logr[np.ascontiguousarray(idx.T)]
    num = np.zeros(wgt.shape[1])
    den = np.zeros(wgt.shape[1])
    for j in range(k):  # nearest first, one term at a time from 0.0: the compiled loop's order
        num += term[j]
        den += wgt[j]
    # math.exp (the C library's exp, as compiled code calls it), not numpy's own SIMD exp
    return np.fromiter(map(math.exp, (num / den).tolist()), dtype=np.float64, count=num.size)


# --- two_sided_sum ------------------------------------------------------------------------------

def two_sided_sum(x: np.ndarray, decay: np.ndarray, axis: int) -> np.ndarray:
    """out[i] = Σ_j x[j]·Π(decay between i and j) along `axis` (0 or 1) of H×W×C `x`; a new array.

    `decay` holds the factor between neighbours i and i+1 along `axis` ((H-1)×W for axis 0,
    H×(W-1) for axis 1). The causal sum f, the anti-causal sum b, then out = (f + b) − x, each
    element with one product and one sum per step: the bits of the stacked-lines form (both
    directions side by side as lines of one array), without its copies and transposes.
    """
    if compiled_for(x.shape[0] * x.shape[1]):
        return _compiled().two_sided_sum(x, decay, axis)
    return two_sided_sum_numpy(x, decay, axis)


def two_sided_sum_numpy(x: np.ndarray, decay: np.ndarray, axis: int) -> np.ndarray:
    """The numpy twin of `kernels_numba.two_sided_sum` (same bits)."""
    if axis == 1:  # along rows: the same sums on the transposed (contiguous) array
        xt = np.ascontiguousarray(x.transpose(1, 0, 2))
        return two_sided_sum_numpy(xt, np.ascontiguousarray(decay.T), 0).transpose(1, 0, 2)
    d = decay.astype(x.dtype, copy=False)
    f = x.copy()
    b = x.copy()
    tmp = np.empty_like(x[0])
    for i in range(1, x.shape[0]):
        np.multiply(d[i - 1][:, None], f[i - 1], out=tmp)
        f[i] += tmp
    for i in range(x.shape[0] - 2, -1, -1):
        np.multiply(d[i][:, None], b[i + 1], out=tmp)
        b[i] += tmp
    f += b
    f -= x
    return f


# --- triangle_components ------------------------------------------------------------------------

def triangle_components(n_vertices: int, triangles: np.ndarray) -> np.ndarray:
    """(V,) int64 connected-component label per vertex of a triangle list (T×3 int64).

    Labels are numbered in the order of each component's lowest vertex index (isolated
    vertices are components of their own).
    """
    if compiled_for(n_vertices):
        return _compiled().triangle_components(n_vertices, triangles)
    return triangle_components_numpy(n_vertices, triangles)


def triangle_components_numpy(n_vertices: int, triangles: np.ndarray) -> np.ndarray:
    """The scipy twin of `kernels_numba.triangle_components`: `connected_components` labels the same way."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if n_vertices == 0:
        return np.zeros(0, dtype=np.int64)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    rows = np.concatenate([t[:, 0], t[:, 1], t[:, 2]])
    cols = np.concatenate([t[:, 1], t[:, 2], t[:, 0]])
    graph = coo_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n_vertices, n_vertices))
    return connected_components(graph, directed=False)[1].astype(np.int64)


# --- nearest_on_lattice -------------------------------------------------------------------------

def nearest_on_lattice(pu: np.ndarray, pv: np.ndarray, pgroup: np.ndarray, qu: np.ndarray, qv: np.ndarray,
                       qgroup: np.ndarray, radius: float, width: int, height: int) -> np.ndarray:
    """For each query pixel, the nearest point pixel of the same group within `radius` (ties: lower index).

    Points (pu, pv) and queries (qu, qv) are int64 pixel coordinates inside width × height,
    at most one point per pixel (else every element is −2, for the caller to fall back).
    Returns (Q,) int64 point index, −1 where none is within `radius`.
    """
    if compiled_for(width * height):
        return _compiled().nearest_on_lattice(pu, pv, pgroup, qu, qv, qgroup, radius, width, height)
    return nearest_on_lattice_numpy(pu, pv, pgroup, qu, qv, qgroup, radius, width, height)


def nearest_on_lattice_numpy(pu: np.ndarray, pv: np.ndarray, pgroup: np.ndarray, qu: np.ndarray, qv: np.ndarray,
                             qgroup: np.ndarray, radius: float, width: int, height: int) -> np.ndarray:
    """The numpy twin of `kernels_numba.nearest_on_lattice`: the pixel offsets ring by ring (by d²).

    At each squared distance the queries still open look at every offset of that distance
    and take the lowest matching point index; the nearest ring with a match settles a query.
    """
    pu, pv, pgroup, qu, qv, qgroup = (np.asarray(a, dtype=np.int64) for a in (pu, pv, pgroup, qu, qv, qgroup))
    out = np.full(qu.shape[0], -1, dtype=np.int64)
    cell = pv * width + pu
    at = np.full(width * height, -1, dtype=np.int64)
    at[cell] = np.arange(cell.size)
    if np.count_nonzero(at >= 0) != cell.size:  # two points on one pixel
        out[:] = -2
        return out
    r = int(np.floor(radius))
    if r < 0 or qu.size == 0:
        return out
    dy, dx = (a.ravel() for a in np.mgrid[-r:r + 1, -r:r + 1])
    dd = dx * dx + dy * dy
    keep = dd <= radius * radius
    dx, dy, dd = dx[keep], dy[keep], dd[keep]
    none = np.iinfo(np.int64).max
    todo = np.arange(qu.size)
    for level in np.unique(dd).tolist():
        best = np.full(todo.size, none, dtype=np.int64)
        x0, y0, g = qu[todo], qv[todo], qgroup[todo]
        for ox, oy in zip(dx[dd == level].tolist(), dy[dd == level].tolist(), strict=True):
            x, y = x0 + ox, y0 + oy
            inside = (x >= 0) & (x < width) & (y >= 0) & (y < height)
            i = np.where(inside, at[np.where(inside, y * width + x, 0)], -1)
            hit = i >= 0
            hit[hit] = pgroup[i[hit]] == g[hit]
            best = np.where(hit, np.minimum(best, i), best)
        found = best != none
        out[todo[found]] = best[found]
        todo = todo[~found]
        if todo.size == 0:
            break
    return out


# --- stable_order -------------------------------------------------------------------------------

def stable_order(values: np.ndarray) -> np.ndarray:
    """`np.argsort(values, kind="stable")` of a 1-D integer array (the same indices from either twin).

    The compiled twin is a counting sort, taken for non-negative ids below 4× the array's length
    (segment and object ids); the numpy twin sorts int32 where the values fit (radix sort).

    >>> stable_order(np.array([3, 1, 3, 0])).tolist()
    [3, 1, 0, 2]
    """
    values = np.asarray(values)
    if values.size == 0 or not np.issubdtype(values.dtype, np.integer):
        return np.argsort(values, kind="stable")
    lo, hi = int(values.min()), int(values.max())
    if lo >= 0 and hi < 4 * values.size + 64 and compiled_for(values.size):
        return _compiled().counting_order(values.astype(np.int64, copy=False), hi + 1)
    return stable_order_numpy(values, lo, hi)


def stable_order_numpy(values: np.ndarray, lo: int | None = None, hi: int | None = None) -> np.ndarray:
    """The numpy twin of `kernels_numba.counting_order`: a stable argsort, on int32 when the values fit."""
    values = np.asarray(values)
    if values.size and values.dtype.itemsize > 4:
        lo = int(values.min()) if lo is None else lo
        hi = int(values.max()) if hi is None else hi
        if lo >= -2**31 and hi < 2**31:
            values = values.astype(np.int32)
    return np.argsort(values, kind="stable")
