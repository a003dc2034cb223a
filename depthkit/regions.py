"""Region adjacency graph (RAG) of a label image with additive colour, 3-D and boundary statistics.

Every region keeps sums that add up when two regions merge (pixel count, colour sums,
first and second moments of its 3-D points, sample count), and every pair of touching
regions keeps sums over their shared boundary (4-neighbour pixel pairs, depth steps,
pairs that are depth discontinuities). Merging two regions is
then O(degree): nothing is recomputed from pixels. Plane fits of a region (or of the
union of two) come from its moments, so "would the union still be one plane?" costs a
3×3 eigen-decomposition.

Units: points in metres (camera frame, x right, y down, z forward), colours in CIELAB
(L 0..100), steps as relative depth differences |z_a − z_b| / min(z_a, z_b).
"""
from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

#: Edge statistic columns (sums over the boundary's 4-neighbour pixel pairs): pairs, relative
#: depth steps, pairs that are depth discontinuities.
E_LEN, E_STEP, E_JUMP = range(3)
N_EDGE = 3


def discontinuity_step(focal: float, grazing_deg: float = 85.0) -> float:
    """Relative depth step between neighbouring pixels that no surface seen at < `grazing_deg` makes.

    A surface whose normal is at angle α from the viewing ray changes depth by about
    tan(α)/f per pixel (relative to depth), f the focal length in pixels; a larger step
    between neighbours is a discontinuity (an occlusion edge), not a surface.

    >>> round(discontinuity_step(259.4), 4)
    0.0441
    """
    return float(np.tan(np.radians(grazing_deg)) / focal)


def lightness_gradient(lightness: np.ndarray) -> np.ndarray:
    """H×W |∇L| per pixel (3×3 Sobel, normalised to units per pixel) of an H×W lightness image."""
    import cv2

    L = np.ascontiguousarray(lightness, dtype=np.float32)
    gx = cv2.Sobel(L, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(L, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    return np.hypot(gx, gy).astype(np.float64)


def neighbour_pairs(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flat pixel indices (first, second) of every 4-neighbour pair, right neighbours then down neighbours."""
    h, w = labels.shape
    idx = np.arange(h * w, dtype=np.int64).reshape(h, w)
    a = np.r_[idx[:, :-1].ravel(), idx[:-1, :].ravel()]
    b = np.r_[idx[:, 1:].ravel(), idx[1:, :].ravel()]
    return a, b


def plane_from_moments(n: np.ndarray, s1: np.ndarray, s2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares planes from moments: (unit normals ...×3 facing the camera, centroids ...×3, RMS residual ...).

    `n` (...,) point counts, `s1` (..., 3) Σp, `s2` (..., 3, 3) Σppᵀ. The normal is the
    eigenvector of the smallest eigenvalue of the covariance, flipped so that n·c < 0
    (towards the camera at the origin); the residual is the RMS point-to-plane distance (m).
    """
    cnt = np.maximum(np.asarray(n, dtype=np.float64), 1.0)
    mu = s1 / cnt[..., None]
    cov = s2 / cnt[..., None, None] - mu[..., :, None] * mu[..., None, :]
    vals, vecs = np.linalg.eigh(cov)
    normal = vecs[..., :, 0]
    flip = (normal * mu).sum(-1) > 0
    normal = np.where(flip[..., None], -normal, normal)
    return normal, mu, np.sqrt(np.maximum(vals[..., 0], 0.0))


@dataclass
class RegionGraph:
    """Regions 1..K of a label image with additive statistics and their adjacency.

    Region arrays are indexed by region id (row 0 unused). `edges[a][b]` (a ≠ b) is the
    boundary statistics vector (see the `E_*` columns), the same object for `edges[b][a]`.
    `parent` is a union-find forest over the initial ids; `alive` marks current roots.
    """

    n: np.ndarray          # (K+1,) pixels
    colour: np.ndarray     # (K+1, 3) Σ Lab
    rgb: np.ndarray        # (K+1, 3) Σ sRGB (0..255)
    s1: np.ndarray         # (K+1, 3) Σ p
    s2: np.ndarray         # (K+1, 3, 3) Σ p pᵀ
    samples: np.ndarray    # (K+1,) sparse samples inside
    texture: np.ndarray    # (K+1,) Σ |∇L| (CIELAB lightness per pixel) over interior pixels
    interior: np.ndarray   # (K+1,) interior pixels (at least 2 pixels from another region)
    edges: dict[int, dict[int, np.ndarray]]
    parent: np.ndarray
    alive: np.ndarray
    history: list[tuple[int, int, str, int]] = field(default_factory=list)  # (kept, merged, why, larger)

    # -- construction ------------------------------------------------------
    @classmethod
    def build(cls, labels: np.ndarray, lab: np.ndarray, points: np.ndarray, sample_mask: np.ndarray,
              jump: float, rgb: np.ndarray | None = None) -> RegionGraph:
        """Graph of `labels` (H×W, 1..K, every pixel labelled) with colours `lab` (H×W×3 CIELAB),
        `points` (H×W×3 metres) and `sample_mask` (H×W bool). A boundary pixel pair is a
        discontinuity when its relative depth step exceeds `jump`.

        """
        lab_flat = np.asarray(labels, dtype=np.int64).ravel()
        k = int(lab_flat.max()) + 1
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        col = np.asarray(lab, dtype=np.float64).reshape(-1, 3)
        n = np.bincount(lab_flat, minlength=k).astype(np.float64)
        colour = np.stack([np.bincount(lab_flat, col[:, i], k) for i in range(3)], 1)
        if rgb is None:
            rgb_sum = np.ones((k, 3))
        else:
            rc = np.asarray(rgb, dtype=np.float64).reshape(-1, 3)
            rgb_sum = np.stack([np.bincount(lab_flat, rc[:, i], k) for i in range(3)], 1)
        s1 = np.stack([np.bincount(lab_flat, p[:, i], k) for i in range(3)], 1)
        s2 = np.zeros((k, 3, 3))
        for i in range(3):
            for j in range(i, 3):
                s2[:, i, j] = s2[:, j, i] = np.bincount(lab_flat, p[:, i] * p[:, j], k)
        samples = np.bincount(lab_flat, np.asarray(sample_mask, dtype=np.float64).ravel(), k)
        grad = lightness_gradient(np.asarray(lab)[..., 0]).ravel()
        from depthkit.segmentation import label_boundaries

        inner = ~label_boundaries(labels, 2).ravel()
        interior = np.bincount(lab_flat, inner.astype(np.float64), k)
        texture = np.bincount(lab_flat, grad * inner, k)

        ia, ib = neighbour_pairs(np.asarray(labels))
        la, lb = lab_flat[ia], lab_flat[ib]
        cross = la != lb
        ia, ib, la, lb = ia[cross], ib[cross], la[cross], lb[cross]
        za, zb = p[ia, 2], p[ib, 2]
        rel = np.abs(za - zb) / np.maximum(np.minimum(za, zb), 1e-6)
        lo, hi = np.minimum(la, lb), np.maximum(la, lb)
        key = lo * k + hi
        pairs, inv = np.unique(key, return_inverse=True)
        stats = np.zeros((len(pairs), N_EDGE))
        stats[:, E_LEN] = np.bincount(inv, minlength=len(pairs))
        stats[:, E_STEP] = np.bincount(inv, rel, len(pairs))
        stats[:, E_JUMP] = np.bincount(inv, (rel > jump).astype(np.float64), len(pairs))
        edges: dict[int, dict[int, np.ndarray]] = {i: {} for i in range(1, k)}
        for (a, b), row in zip(zip((pairs // k).tolist(), (pairs % k).tolist(), strict=True), stats, strict=True):
            edges[a][b] = edges[b][a] = row
        alive = n > 0
        alive[0] = False
        return cls(n, colour, rgb_sum, s1, s2, samples, texture, interior, edges, np.arange(k), alive)

    # -- queries -----------------------------------------------------------
    def regions(self) -> list[int]:
        return [int(i) for i in np.flatnonzero(self.alive)]

    def mean_texture(self, a: int) -> float:
        """Mean |∇L| (CIELAB lightness units per pixel) inside region `a` (0 when it has no interior)."""
        return float(self.texture[a] / self.interior[a]) if self.interior[a] > 0 else 0.0

    def colour_distance(self, a: int, b: int) -> float:
        """CIELAB ΔE (CIE76) between the mean colours of regions a and b."""
        ca, cb = self.colour[a], self.colour[b]
        na, nb = max(float(self.n[a]), 1.0), max(float(self.n[b]), 1.0)
        d0 = ca[0] / na - cb[0] / nb
        d1 = ca[1] / na - cb[1] / nb
        d2 = ca[2] / na - cb[2] / nb
        return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)

    def chroma_distance(self, a: int, b: int) -> float:
        """Distance (×100) between the intensity-normalised colours (r, g, b)/(r+g+b) of regions a and b.

        Shading scales all three channels of a surface alike (also after sRGB's power-law
        encoding), so faces of one material lit differently keep their normalised colour.
        """
        ca, cb = self.rgb[a], self.rgb[b]
        sa, sb = max(float(ca.sum()), 1e-9), max(float(cb.sum()), 1e-9)
        d0 = ca[0] / sa - cb[0] / sb
        d1 = ca[1] / sa - cb[1] / sb
        d2 = ca[2] / sa - cb[2] / sb
        return 100.0 * math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)

    def mean_colour(self, a: int) -> np.ndarray:
        return self.colour[a] / max(self.n[a], 1.0)

    def plane(self, a: int) -> tuple[np.ndarray, np.ndarray, float]:
        """(normal, centroid, RMS residual) of region `a`."""
        normal, mu, res = plane_from_moments(self.n[a], self.s1[a], self.s2[a])
        return normal, mu, float(res)

    def union_plane(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray, float]:
        """(normal, centroid, RMS residual) of the least-squares plane through regions a and b together."""
        normal, mu, res = plane_from_moments(self.n[a] + self.n[b], self.s1[a] + self.s1[b], self.s2[a] + self.s2[b])
        return normal, mu, float(res)

    # -- merging -----------------------------------------------------------
    def find(self, x: int) -> int:
        parent = self.parent
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return int(x)

    def merge(self, a: int, b: int, why: str = "") -> int:
        """Merge regions `a` and `b` (both alive); returns the surviving id (the smaller one).

        `history` records (kept id, merged id, `why`, the id that had more pixels).
        """
        if b < a:
            a, b = b, a
        larger = a if self.n[a] >= self.n[b] else b
        self.n[a] += self.n[b]
        self.colour[a] += self.colour[b]
        self.rgb[a] += self.rgb[b]
        self.s1[a] += self.s1[b]
        self.s2[a] += self.s2[b]
        self.samples[a] += self.samples[b]
        self.texture[a] += self.texture[b]
        self.interior[a] += self.interior[b]
        self.n[b] = 0
        self.alive[b] = False
        self.parent[b] = a
        ea = self.edges[a]
        ea.pop(b, None)
        for c, row in self.edges.pop(b).items():
            if c == a:
                continue
            del self.edges[c][b]
            if c in ea:
                ea[c] += row
            else:
                ea[c] = row
                self.edges[c][a] = row
        self.history.append((a, b, why, larger))
        return a

    def merge_greedy(self, cost: Callable[[RegionGraph, int, int], float], limit: float = 1.0,
                     why: str = "", max_merges: int | None = None) -> int:
        """Merge adjacent pairs cheapest first while their `cost(graph, a, b)` is below `limit`.

        Costs of the merged region's edges are recomputed after each merge (lazy heap); at most
        `max_merges` merges when given. Returns the number of merges.
        """
        heap: list[tuple[float, int, int]] = []
        for a in self.regions():
            for b in self.edges[a]:
                if a < b:
                    c = cost(self, a, b)
                    if c < limit:
                        heap.append((c, a, b))
        heapq.heapify(heap)
        merges = 0
        while heap and (max_merges is None or merges < max_merges):
            c, a, b = heapq.heappop(heap)
            if not (self.alive[a] and self.alive[b]) or b not in self.edges[a]:
                continue
            now = cost(self, a, b)  # stale entries (a neighbour merged) are re-evaluated
            if now >= limit:
                continue
            if now > c + 1e-12:
                heapq.heappush(heap, (now, a, b))
                continue
            keep = self.merge(a, b, why)
            merges += 1
            for d in list(self.edges[keep]):
                cd = cost(self, keep, d)
                if cd < limit:
                    heapq.heappush(heap, (cd, min(keep, d), max(keep, d)))
        return merges

    def absorb_small(self, min_pixels: float, cost: Callable[[RegionGraph, int, int], float], why: str = "") -> int:
        """Merge every region under `min_pixels` pixels into its cheapest neighbour, smallest first.

        A merged region still under the size is handled again. Returns the number of merges.
        """
        heap = [(float(self.n[r]), r) for r in self.regions() if self.n[r] < min_pixels]
        heapq.heapify(heap)
        merges = 0
        while heap:
            size, a = heapq.heappop(heap)
            if not self.alive[a] or self.n[a] != size or not self.edges[a]:
                continue
            b = min(self.edges[a], key=lambda x: (cost(self, a, x), x))
            keep = self.merge(a, b, why)
            merges += 1
            if self.n[keep] < min_pixels:
                heapq.heappush(heap, (float(self.n[keep]), keep))
        return merges

    def label_image(self, labels: np.ndarray) -> np.ndarray:
        """`labels` (the initial ids) mapped to their current root ids."""
        roots = np.array([self.find(i) for i in range(len(self.parent))], dtype=np.int64)
        return roots[np.asarray(labels, dtype=np.int64)]
