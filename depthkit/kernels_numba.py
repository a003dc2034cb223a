"""Compiled (numba) versions of the kernels of `depthkit.kernels`, which chooses between them and
their numpy twins (same bits) per process; import this module only through there.

Importing it costs ~0.35 s (numba) and each kernel's first call ~0.1–1 s (its machine code,
cached on disk beside this file, so a machine compiles it once, 5–10 s). Every kernel is
single-threaded and deterministic.

- `idw_log_field`: the inverse-distance weighted geometric mean of the `k` nearest scattered
  values at every pixel of an H×W grid, exact (a bucket grid with a ring search), about
  20× faster than a `scipy.spatial.cKDTree` query of every pixel plus the numpy weighting.
- `two_sided_sum`: the two-sided recursive (domain-transform) sum along one axis of a 3-D
  array, in place of a Python loop over its lines.
- `triangle_components`: union-find over a triangle list.
- `nearest_on_lattice`: a search of the pixels within a radius on an integer lattice.
- `counting_order`: a stable counting sort of small non-negative integers (segment and object ids).
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _insert(best_d, best_i, count, k, d2, idx):
    """Insert (d2, idx) into the sorted top-k arrays (ordered by distance, then index)."""
    if count == k:
        last_d, last_i = best_d[k - 1], best_i[k - 1]
        if d2 > last_d or (d2 == last_d and idx > last_i):
            return count
        pos = k - 1
    else:
        pos = count
        count += 1
    while pos > 0 and (best_d[pos - 1] > d2 or (best_d[pos - 1] == d2 and best_i[pos - 1] > idx)):
        best_d[pos] = best_d[pos - 1]
        best_i[pos] = best_i[pos - 1]
        pos -= 1
    best_d[pos] = d2
    best_i[pos] = idx
    return count


@njit(cache=True)
def _bucket(pu, pv, height, width, cell):
    """Points sorted into a grid of square cells: (start offsets per cell + 1, point order, columns, rows)."""
    n = pu.shape[0]
    gw = int(width / cell) + 1
    gh = int(height / cell) + 1
    starts = np.zeros(gw * gh + 1, dtype=np.int64)
    cells = np.empty(n, dtype=np.int64)
    for i in range(n):
        a = min(max(int(pu[i] / cell), 0), gw - 1)
        b = min(max(int(pv[i] / cell), 0), gh - 1)
        cells[i] = b * gw + a
        starts[cells[i] + 1] += 1
    for c in range(gw * gh):
        starts[c + 1] += starts[c]
    order = np.empty(n, dtype=np.int64)
    fill = starts[:-1].copy()
    for i in range(n):  # ascending point index within each cell
        order[fill[cells[i]]] = i
        fill[cells[i]] += 1
    return starts, order, gw, gh


@njit(cache=True)
def _kth_distance(pu, pv, starts, order, gw, gh, cell, x, y, k, best_d, best_i):
    """Squared distance from (x, y) to its k-th nearest point (ring search over the cells)."""
    bx = min(max(int(x / cell), 0), gw - 1)
    by = min(max(int(y / cell), 0), gh - 1)
    count = 0
    ring = 0
    max_ring = max(gw, gh)
    while ring <= max_ring:
        for gy in range(max(by - ring, 0), min(by + ring, gh - 1) + 1):
            edge = gy == by - ring or gy == by + ring
            gx = bx - ring
            while gx <= bx + ring:
                if 0 <= gx < gw:
                    c = gy * gw + gx
                    for j in range(starts[c], starts[c + 1]):
                        i = order[j]
                        du = pu[i] - x
                        dv = pv[i] - y
                        count = _insert(best_d, best_i, count, k, du * du + dv * dv, i)
                gx += 1 if (edge or ring == 0) else 2 * ring
        # every point not seen yet lies in a cell `ring` + 1 away, farther than ring * cell from (x, y)
        # (less the distance of (x, y) outside its own cell when it lies beyond the grid's edge)
        reach = ring * cell - max(x - (bx + 1) * cell, by * cell - y, bx * cell - x, y - (by + 1) * cell, 0.0)
        if count == k and reach > 0 and best_d[k - 1] < reach * reach:
            break
        ring += 1
    return best_d[k - 1]


@njit(cache=True)
def idw_log_field(pu, pv, logr, height, width, k, min_dist, mask):
    """H×W float64 exp(Σ w·logr / Σ w) over the `k` nearest points, w = 1 / max(d, min_dist)².

    Only the pixels where the H×W bool `mask` is True are computed (NaN elsewhere); each has the
    value the whole field has there.

    `pu`, `pv`: (N,) float64 point coordinates (pixels, column and row); `logr`: (N,) values.
    The k nearest are exact (ties at equal distance: the lower point index first). N ≥ 1,
    1 ≤ k ≤ N. Pixels are taken in blocks of about half the mean point spacing: the k-th neighbour
    distance d of a block's
    centre bounds every pixel's k nearest to the points within d + 2·(half diagonal) of the
    centre, so each pixel looks at a dozen candidates.
    """
    n = pu.shape[0]
    out = np.full((height, width), np.nan, dtype=np.float64)
    cell = max(4.0, np.sqrt(height * width / max(n, 1) * 2.0))
    starts, order, gw, gh = _bucket(pu, pv, height, width, cell)
    best_d = np.empty(k, dtype=np.float64)
    best_i = np.empty(k, dtype=np.int64)
    cand = np.empty(n, dtype=np.int64)
    md2 = min_dist * min_dist
    # blocks about half the mean point spacing: a block's candidates stay about 2-3 k
    block = min(max(int(np.sqrt(height * width / max(n, 1)) / 2.0), 2), 16)
    for y0 in range(0, height, block):
        bh = min(block, height - y0)
        for x0 in range(0, width, block):
            bw = min(block, width - x0)
            wanted = False
            for y in range(y0, y0 + bh):
                for x in range(x0, x0 + bw):
                    if mask[y, x]:
                        wanted = True
                        break
                if wanted:
                    break
            if not wanted:
                continue
            cx = x0 + (bw - 1) / 2.0
            cy = y0 + (bh - 1) / 2.0
            half = np.sqrt(((bw - 1) / 2.0) ** 2 + ((bh - 1) / 2.0) ** 2)
            dk = np.sqrt(_kth_distance(pu, pv, starts, order, gw, gh, cell, cx, cy, k, best_d, best_i))
            reach = dk + 2.0 * half + 1e-9
            r2 = reach * reach
            nc = 0
            for gy in range(max(int((cy - reach) / cell), 0), min(int((cy + reach) / cell), gh - 1) + 1):
                for gx in range(max(int((cx - reach) / cell), 0), min(int((cx + reach) / cell), gw - 1) + 1):
                    c = gy * gw + gx
                    for j in range(starts[c], starts[c + 1]):
                        i = order[j]
                        du = pu[i] - cx
                        dv = pv[i] - cy
                        if du * du + dv * dv <= r2:
                            cand[nc] = i
                            nc += 1
            for y in range(y0, y0 + bh):
                for x in range(x0, x0 + bw):
                    if not mask[y, x]:
                        continue
                    count = 0
                    for j in range(nc):
                        i = cand[j]
                        du = pu[i] - x
                        dv = pv[i] - y
                        d2 = du * du + dv * dv
                        # insert (d2, i) into the sorted top k (inline: a call here costs 3x the loop)
                        if count == k:
                            if d2 > best_d[k - 1] or (d2 == best_d[k - 1] and i > best_i[k - 1]):
                                continue
                            pos = k - 1
                        else:
                            pos = count
                            count += 1
                        while pos > 0 and (best_d[pos - 1] > d2 or (best_d[pos - 1] == d2 and best_i[pos - 1] > i)):
                            best_d[pos] = best_d[pos - 1]
                            best_i[pos] = best_i[pos - 1]
                            pos -= 1
                        best_d[pos] = d2
                        best_i[pos] = i
                    num = 0.0
                    den = 0.0
                    for j in range(count):
                        wgt = 1.0 / max(best_d[j], md2)
                        num += wgt * logr[best_i[j]]
                        den += wgt
                    out[y, x] = np.exp(num / den)
    return out


@njit(cache=True)
def two_sided_sum(x, decay, axis):
    """out = causal + anti-causal recursive sums − x along `axis` of an H×W×C array (see kernels.two_sided_sum)."""
    h, w, c = x.shape
    f = x.copy()
    b = x.copy()
    if axis == 0:
        for i in range(1, h):
            for j in range(w):
                g = decay[i - 1, j]
                for ch in range(c):
                    f[i, j, ch] += g * f[i - 1, j, ch]
        for i in range(h - 2, -1, -1):
            for j in range(w):
                g = decay[i, j]
                for ch in range(c):
                    b[i, j, ch] += g * b[i + 1, j, ch]
    else:
        for i in range(h):
            for j in range(1, w):
                g = decay[i, j - 1]
                for ch in range(c):
                    f[i, j, ch] += g * f[i, j - 1, ch]
            for j in range(w - 2, -1, -1):
                g = decay[i, j]
                for ch in range(c):
                    b[i, j, ch] += g * b[i, j + 1, ch]
    for i in range(h):
        for j in range(w):
            for ch in range(c):
                f[i, j, ch] = (f[i, j, ch] + b[i, j, ch]) - x[i, j, ch]
    return f


@njit(cache=True)
def _root(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@njit(cache=True)
def triangle_components(n_vertices, triangles):
    """(V,) int64 connected-component label per vertex of a triangle list (T×3 int64).

    Labels are numbered in the order of each component's lowest vertex index (isolated
    vertices are components of their own), as `scipy.sparse.csgraph.connected_components` does.
    """
    parent = np.arange(n_vertices)
    for t in range(triangles.shape[0]):
        a = _root(parent, triangles[t, 0])
        for c in range(1, 3):
            b = _root(parent, triangles[t, c])
            if a != b:
                if a < b:
                    parent[b] = a
                else:
                    parent[a] = b
                    a = b
    label = np.full(n_vertices, -1, dtype=np.int64)
    out = np.empty(n_vertices, dtype=np.int64)
    nxt = 0
    for i in range(n_vertices):
        r = _root(parent, i)
        if label[r] < 0:
            label[r] = nxt
            nxt += 1
        out[i] = label[r]
    return out


@njit(cache=True)
def nearest_on_lattice(pu, pv, pgroup, qu, qv, qgroup, radius, width, height):
    """For each query pixel, the nearest point pixel of the same group within `radius` (ties: lower index).

    Points (pu, pv) and queries (qu, qv) are integer pixel coordinates inside width × height,
    at most one point per pixel (else returns None-like: a first element of -2 for the
    caller to fall back). Returns (Q,) int64 point index, −1 where none is within `radius`.
    """
    n = pu.shape[0]
    at = np.full(width * height, -1, dtype=np.int64)
    out = np.full(qu.shape[0], -1, dtype=np.int64)
    for i in range(n):
        c = pv[i] * width + pu[i]
        if at[c] >= 0:
            out[:] = -2
            return out
        at[c] = i
    r = int(np.floor(radius))
    r2 = radius * radius
    for q in range(qu.shape[0]):
        best = -1
        best_d = 0.0
        x0, y0, g = qu[q], qv[q], qgroup[q]
        for dy in range(-r, r + 1):
            y = y0 + dy
            if y < 0 or y >= height:
                continue
            for dx in range(-r, r + 1):
                x = x0 + dx
                d2 = dx * dx + dy * dy
                if x < 0 or x >= width or d2 > r2:
                    continue
                i = at[y * width + x]
                if i < 0 or pgroup[i] != g:
                    continue
                if best < 0 or d2 < best_d or (d2 == best_d and i < best):
                    best = i
                    best_d = d2
        out[q] = best
    return out


@njit(cache=True)
def counting_order(values, n_values):
    """(N,) int64 indices that sort `values` (N,) int64 in [0, n_values) stably: `np.argsort(kind="stable")`."""
    starts = np.zeros(n_values + 1, dtype=np.int64)
    for i in range(values.shape[0]):
        starts[values[i] + 1] += 1
    for c in range(n_values):
        starts[c + 1] += starts[c]
    out = np.empty(values.shape[0], dtype=np.int64)
    for i in range(values.shape[0]):
        v = values[i]
        out[starts[v]] = i
        starts[v] += 1
    return out
