"""Edge-aware propagation of sparse depth samples (colour-guided local plane fits).

The main entry point, `guided_plane_fit`, fills an H×W depth map from N sparse
samples by fitting, at every pixel, a plane z = a + b·u + c·v to the samples
weighted by an *edge-aware* kernel: the weight of sample s at pixel p decays
as exp(-√2·g(p, s)/σ_s), where g is the domain-transform geodesic distance of
Gastal & Oliveira (SIGGRAPH 2011) — pixel steps plus colour change (and,
optionally, segment boundaries) along separable row/column paths. The weighted
moments are accumulated with two-sided recursive filters (O(H·W) per pass,
no sample count dependence), then a 3×3 normal system is solved per pixel.
This is normalised convolution (Knutsson & Westin 1993) of first order with a
geodesic kernel: planes are reproduced exactly, and samples across a colour
or segment edge barely count.

Defaults are principled rather than tuned thresholds:
- σ_s (pixels) = `spacing` × the mean sample spacing √(H·W/N);
- colour steps are measured in units of the image's own mean neighbour step
  (so contrast and exposure do not change the behaviour), `sigma_r` of them
  count as σ_s pixels of distance;
- the plane slopes get a ridge (`ridge` × the weight mass, in units of σ_s) so
  a pixel that sees only one sample takes a flat estimate; by default its
  strength is chosen per frame among `RIDGE_CANDIDATES` by 2-fold
  cross-validation on the samples (indoor frames mostly pick 0.01–0.2, a KITTI
  road scene picks 0: flatness is a prior that depends on the scene);
- results are clamped to the sample range and (with `exact`) corrected by the
  linear interpolation of the residuals, so the map passes through every sample.

>>> rgb = np.zeros((20, 30, 3), np.uint8)
>>> sp = np.zeros((20, 30), np.float32)
>>> sp[2, 3], sp[15, 4], sp[3, 25], sp[17, 27] = 1.0 + 0.02 * np.array([3, 4, 25, 27])
>>> d = guided_plane_fit(rgb, sp, ridge=0.0, clamp=False)
>>> bool(np.allclose(d[10], 1.0 + 0.02 * np.arange(30), atol=1e-4))
True
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from depthkit.errors import DataError


def neighbour_steps(guide: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """L1 colour change between horizontal (H×(W-1)) and vertical ((H-1)×W) neighbours.

    `guide` is H×W or H×W×C (any units).
    """
    g = np.asarray(guide, dtype=np.float64)
    if g.ndim == 2:
        g = g[..., None]
    return np.abs(np.diff(g, axis=1)).sum(-1), np.abs(np.diff(g, axis=0)).sum(-1)


def barrier_steps(labels: np.ndarray | None = None,
                  edges: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """1.0 where a neighbour pair crosses a label change or touches an edge pixel, else 0.

    Returns (horizontal H×(W-1), vertical (H-1)×W) or None when neither is given.
    """
    if labels is None and edges is None:
        return None
    bh = bv = None
    if labels is not None:
        lab = np.asarray(labels)
        bh = (lab[:, 1:] != lab[:, :-1]).astype(np.float64)
        bv = (lab[1:, :] != lab[:-1, :]).astype(np.float64)
    if edges is not None:
        e = np.asarray(edges, dtype=bool)
        eh = (e[:, 1:] | e[:, :-1]).astype(np.float64)
        ev = (e[1:, :] | e[:-1, :]).astype(np.float64)
        bh = eh if bh is None else np.maximum(bh, eh)
        bv = ev if bv is None else np.maximum(bv, ev)
    assert bh is not None and bv is not None  # labels or edges was given
    return bh, bv


def recursive_sum(x: np.ndarray, decay: np.ndarray, axis: int) -> np.ndarray:
    """Two-sided geodesic sum along `axis`: out[i] = Σ_j x[j]·Π(decay between i and j).

    `x` is H×W×C; `decay` holds the factor between neighbours i and i+1 along
    `axis` (shape H×(W-1) for axis 1, (H-1)×W for axis 0), each in (0, 1].
    Computed in x's dtype by `depthkit.kernels.two_sided_sum` (compiled, or its numpy twin).
    """
    from depthkit.kernels import two_sided_sum

    return two_sided_sum(np.ascontiguousarray(x), np.ascontiguousarray(decay, dtype=x.dtype), axis)


def geodesic_filter(x: np.ndarray, step_h: np.ndarray, step_v: np.ndarray, sigma_s: float,
                    iterations: int = 2) -> np.ndarray:
    """Filter H×W×C `x` with the domain-transform kernel exp(-√2·g/σ_s), rows then columns, repeated.

    `step_h`/`step_v` are the extra geodesic lengths (in units of σ_s) of each
    neighbour step on top of one pixel.
    """
    a = np.exp(-np.sqrt(2.0) / sigma_s)
    dh = (a ** (1.0 + sigma_s * step_h)).astype(x.dtype)
    dv = (a ** (1.0 + sigma_s * step_v)).astype(x.dtype)
    for _ in range(iterations):
        x = recursive_sum(x, dh, 1)
        x = recursive_sum(x, dv, 0)
    return x


def default_sigma_r(barriers: bool) -> float:
    """σ_r when none is given, in mean neighbour colour steps: 12 with segment/edge barriers (they do the
    edge work, colour only helps), 5 with colour alone."""
    return 12.0 if barriers else 5.0


@dataclass
class GeodesicKernel:
    """The edge-aware kernel of one frame: geodesic neighbour steps, σ_s and pixel coordinates.

    `step_h` H×(W-1) and `step_v` (H-1)×W are the extra geodesic lengths (units of σ_s) of
    each neighbour step on top of one pixel; `uu`/`vv` are H×W pixel coordinates relative to
    the image centre in units of σ_s (the plane-fit frame). Built by `for_image`.
    """

    step_h: np.ndarray
    step_v: np.ndarray
    sigma_s: float
    iterations: int
    uu: np.ndarray
    vv: np.ndarray

    @classmethod
    def for_image(cls, rgb: np.ndarray, shape: tuple[int, int], n_samples: int, *, spacing: float = 1.0,
                  sigma_r: float | None = None, labels: np.ndarray | None = None, edges: np.ndarray | None = None,
                  barrier: float = 1.5, iterations: int = 2) -> GeodesicKernel:
        """The kernel `guided_plane_fit` uses for an H×W×3 uint8 `rgb` holding `n_samples` samples."""
        h, w = shape
        n = max(n_samples, 1)
        # the mean spacing of N samples over the image: √(H·W/N) in 2-D; on a strip narrower than that (fewer
        # samples than its aspect ratio, e.g. 20 on 4000×3) they can only spread along it, max(H, W)/N apart (the
        # two agree where N equals the aspect ratio); √(H·W/N) there left each sample without kernel neighbours
        sigma_s = spacing * max(np.sqrt(h * w / n), max(h, w) / n)
        bars = barrier_steps(labels, edges)
        if sigma_r is None:
            sigma_r = default_sigma_r(bars is not None)
        sh, sv = neighbour_steps(np.asarray(rgb, dtype=np.float64) / 255.0)
        unit = 0.5 * (sh.mean() + sv.mean()) if sh.size and sv.size else 0.0
        scale = sigma_r * unit if unit > 0 else 1.0
        sh, sv = sh / scale, sv / scale
        if bars is not None:
            sh = sh + barrier * bars[0]
            sv = sv + barrier * bars[1]
        vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
        return cls(sh, sv, float(sigma_s), int(iterations), (uu - w / 2) / sigma_s, (vv - h / 2) / sigma_s)

    @property
    def shape(self) -> tuple[int, int]:
        h, w = self.uu.shape
        return h, w

    def filter(self, x: np.ndarray) -> np.ndarray:
        """H×W×C `x` filtered with this kernel (in x's dtype)."""
        return geodesic_filter(x, self.step_h, self.step_v, self.sigma_s, self.iterations)

    def moments(self, weights: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Filtered plane moments H×W×9 (float64) of the samples: `weights` H×W (0 = none), `depth` H×W metres."""
        m = _plane_moments(weights, depth, self.uu, self.vv).astype(np.float32)
        return self.filter(m).astype(np.float64)

    def scaled(self, factor: float) -> GeodesicKernel:
        """The same kernel with σ_s × `factor` (the geodesic steps do not depend on σ_s, so this equals
        `for_image(..., spacing=spacing × factor)` without recomputing them)."""
        return replace(self, sigma_s=self.sigma_s * factor, uu=self.uu / factor, vv=self.vv / factor)

    def coarse(self) -> GeodesicKernel:
        """The same kernel on the image pooled 2×2 (odd last row/column dropped): a quarter of the work.

        A coarse step spans two fine ones, so its geodesic length is their sum (averaged over
        the block's two rows or columns); σ_s halves in coarse pixels and the coordinates are the
        blocks' mean positions, in the same σ_s units, so plane moments carry over unchanged.
        """
        h2, w2 = self.shape[0] // 2, self.shape[1] // 2
        sh, sv = self.step_h, self.step_v
        ch = 0.5 * (sh[0:2 * h2:2, 0:2 * w2 - 2:2] + sh[0:2 * h2:2, 1:2 * w2 - 1:2]
                    + sh[1:2 * h2:2, 0:2 * w2 - 2:2] + sh[1:2 * h2:2, 1:2 * w2 - 1:2])
        cv = 0.5 * (sv[0:2 * h2 - 2:2, 0:2 * w2:2] + sv[1:2 * h2 - 1:2, 0:2 * w2:2]
                    + sv[0:2 * h2 - 2:2, 1:2 * w2:2] + sv[1:2 * h2 - 1:2, 1:2 * w2:2])
        return GeodesicKernel(ch, cv, self.sigma_s / 2.0, self.iterations, 0.25 * _pool2(self.uu[..., None])[..., 0],
                              0.25 * _pool2(self.vv[..., None])[..., 0])

    def self_weights(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """K(s, s) for pixels (rows, cols): the weight a sample has at its own pixel, N float64.

        The filter is (C·R)^n (a row pass R then a column pass C, n = `iterations`); one pass
        gives every pixel weight 1 at itself, so n = 1 gives 1. For n = 2,
        K(p, p) = Σ_q (C·R)(p, q)·(C·R)(q, p) is a sum over the rectangles with a corner at p
        whose four legs are geodesic decays along rows and columns; terms further than 2 σ_s
        from p (each below e^-5.6 of the largest; 0.1 % of the sum) are left out. For n > 2
        the n = 2 value stands in (an approximation). Used to take a sample out of its own fit
        (leave-one-out).
        """
        rows = np.asarray(rows, dtype=np.int64)
        cols = np.asarray(cols, dtype=np.int64)
        if self.iterations <= 1 or rows.size == 0:
            return np.ones(rows.size)
        h, w = self.shape
        log_a = np.sqrt(2.0) / self.sigma_s
        lh = np.zeros((h, w))
        lh[:, 1:] = np.cumsum(log_a * (1.0 + self.sigma_s * self.step_h), axis=1)
        lv = np.zeros((h, w))
        lv[1:, :] = np.cumsum(log_a * (1.0 + self.sigma_s * self.step_v), axis=0)
        radius = int(np.ceil(2.0 * self.sigma_s))
        off = np.arange(-radius, radius + 1)
        out = np.empty(rows.size)
        chunk = max(1, 2_000_000 // (off.size * off.size))
        for a in range(0, rows.size, chunk):
            r0, c0 = rows[a:a + chunk, None], cols[a:a + chunk, None]
            r, c = r0 + off[None, :], c0 + off[None, :]          # n×k window rows / columns
            r_in, c_in = (r >= 0) & (r < h), (c >= 0) & (c < w)
            r, c = np.clip(r, 0, h - 1), np.clip(c, 0, w - 1)
            leg_a = np.exp(-np.abs(lv[r, c0] - lv[r0, c0]))      # p down its column to row r
            leg_b = np.exp(-np.abs(lh[r0, c] - lh[r0, c0]))      # p along its row to column c
            rr, cc = r[:, :, None], c[:, None, :]
            legs_c = np.exp(-np.abs(lh[rr, cc] - lh[rr, c0[:, :, None]])
                            - np.abs(lv[r0[:, :, None], cc] - lv[rr, cc]))  # the far corner's two legs
            inside = r_in[:, :, None] & c_in[:, None, :]
            out[a:a + chunk] = np.einsum("nk,nl,nkl->n", leg_a, leg_b, np.where(inside, legs_c, 0.0))
        return out


def _plane_moments(mask: np.ndarray, z: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    m = mask.astype(np.float64)
    mz = m * z
    return np.stack([m, m * u, m * v, m * u * u, m * u * v, m * v * v, mz, mz * u, mz * v], -1)


def _solve_planes(s: np.ndarray, u: np.ndarray, v: np.ndarray, ridge: float,
                  prior: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Value at each pixel of the weighted least-squares plane, from filtered moments H×W×9.

    The slopes are pulled towards `prior` (H×W slopes per σ_s along u and v; zero when None)
    with weight `ridge` × the weight mass.
    """
    s0, su, sv, suu, suv, svv, sz, suz, svz = np.moveaxis(s, -1, 0)
    # moments about the pixel itself: plane z = a + b(u - u_p) + c(v - v_p), a is the answer
    m01 = su - u * s0
    m02 = sv - v * s0
    m11 = suu - 2 * u * su + u * u * s0 + ridge * s0
    m12 = suv - u * sv - v * su + u * v * s0
    m22 = svv - 2 * v * sv + v * v * s0 + ridge * s0
    r0, r1, r2 = sz, suz - u * sz, svz - v * sz
    if prior is not None:
        r1 = r1 + ridge * s0 * prior[0]
        r2 = r2 + ridge * s0 * prior[1]
    # Cramer's rule for a = first unknown of the symmetric 3×3 system
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    det = s0 * c00 + m01 * c01 + m02 * c02
    tiny = det <= 1e-12 * np.maximum(s0, 1e-300) ** 3
    a = (r0 * c00 + r1 * c01 + r2 * c02) / np.where(tiny, 1.0, det)
    flat = sz / np.maximum(s0, 1e-300)
    return np.where(tiny, flat, a)


#: Slope-damping candidates `guided_plane_fit(ridge=None)` chooses from.
RIDGE_CANDIDATES: tuple[float, ...] = (0.0, 0.01, 0.05, 0.2)


def _pool2(a: np.ndarray) -> np.ndarray:
    """Sum over 2×2 blocks of the first two axes (odd last row/column dropped)."""
    h, w = (a.shape[0] // 2) * 2, (a.shape[1] // 2) * 2
    a = a[:h, :w]
    return a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]


def choose_ridge(mask: np.ndarray, sp: np.ndarray, uu: np.ndarray, vv: np.ndarray, step_h: np.ndarray,
                 step_v: np.ndarray, sigma_s: float, iterations: int = 2,
                 candidates: tuple[float, ...] = RIDGE_CANDIDATES, seed: int = 0) -> float:
    """The slope damping with the least 2-fold cross-validated absolute error at the samples.

    The samples are split in two seeded halves; each half's plane fits predict the
    other half's depths. The filtering runs at half resolution (moments summed over
    2×2 blocks, geodesic steps of the fine grid summed along each coarse step), so
    the choice costs about half a full-resolution fit. Fewer than 8 samples: the
    middle candidate.
    """
    v, u = np.nonzero(mask)
    z = sp[mask]
    h2, w2 = mask.shape[0] // 2, mask.shape[1] // 2
    inside = (v < 2 * h2) & (u < 2 * w2)
    if inside.sum() < 8 or h2 < 2 or w2 < 2:
        return float(candidates[len(candidates) // 2])
    fold = np.random.default_rng(seed).permutation(len(z)) % 2 == 0
    fold_a = np.zeros(mask.shape, dtype=bool)
    fold_a[v[fold], u[fold]] = True
    both = np.concatenate([_plane_moments(fold_a, sp, uu, vv), _plane_moments(mask & ~fold_a, sp, uu, vv)], -1)
    coarse = _pool2(both).astype(np.float32)
    ch = 0.5 * (step_h[0:2 * h2:2, 0:2 * w2 - 2:2] + step_h[0:2 * h2:2, 1:2 * w2 - 1:2]
                + step_h[1:2 * h2:2, 0:2 * w2 - 2:2] + step_h[1:2 * h2:2, 1:2 * w2 - 1:2])
    cv = 0.5 * (step_v[0:2 * h2 - 2:2, 0:2 * w2:2] + step_v[1:2 * h2 - 1:2, 0:2 * w2:2]
                + step_v[0:2 * h2 - 2:2, 1:2 * w2:2] + step_v[1:2 * h2 - 1:2, 1:2 * w2:2])
    filt = geodesic_filter(coarse, ch, cv, sigma_s / 2.0, iterations).astype(np.float64)
    keep = inside
    cu, cvv = u[keep] // 2, v[keep] // 2
    other = np.where(fold[keep], 9, 0)  # a sample of fold A is predicted from fold B's moments, and back
    m = np.stack([filt[cvv, cu, other + k] for k in range(9)], -1)
    pu, pv, pz = uu[v[keep], u[keep]], vv[v[keep], u[keep]], z[keep]
    lo, hi = z.min(), z.max()
    errors = [np.abs(np.clip(_solve_planes(m[None], pu[None], pv[None], r)[0], lo, hi) - pz).sum() for r in candidates]
    return float(candidates[int(np.argmin(errors))])


#: Factors on the exact correction that `share_from_errors` chooses from.
SHARE_CANDIDATES: tuple[float, ...] = tuple(np.round(np.linspace(0.0, 1.0, 11), 2))
#: Smoother kernels tried when the samples look noisy (share < 1): (σ_s factor, σ_r factor) on the frame's kernel.
SMOOTH_CANDIDATES: tuple[tuple[float, float], ...] = ((2.0, 3.0), (3.0, 3.0), (4.0, 6.0))


#: Seeded 2-fold splits whose errors `choose_fit` averages per sample (`correction_errors`), at most: with one, which
#: half a sample fell in could flip a frame's choice of fit (clustered keypoints, noisy samples).
CV_REPEATS = 4
#: With N samples `choose_fit` uses round(CV_SPLIT_SAMPLES / N) splits (1 to `CV_REPEATS`): a mean error over more
#: samples depends less on the split (at 2,000 random NYU samples, 4 splits moved no row by more than 0.6 %), and
#: every split costs a filter pass per candidate fit (dense LiDAR gets one).
CV_SPLIT_SAMPLES = 2000


#: Alternatives every frame tries with `adapt`, as (σ_s factor, inverse): planes in inverse depth on the frame's
#: kernel (a scene plane is linear in 1/z across the image, not in z), and a kernel half as wide in depth and in
#: inverse depth (dense samples resolve finer structure than the mean spacing).
ADAPT_CANDIDATES: tuple[tuple[float, bool], ...] = ((1.0, True), (0.5, False), (0.5, True))


def correction_errors(kernel: GeodesicKernel, rows: np.ndarray, cols: np.ndarray, depth: np.ndarray,
                      weight: np.ndarray, ridge: float, seed: int = 0, inverse: bool = False,
                      triangulations: dict | None = None, repeats: int = 1) -> np.ndarray:
    """N × len(`SHARE_CANDIDATES`): each sample's 2-fold cross-validated absolute error (metres, times its weight).

    The samples are split into two seeded halves; each half is fitted with `kernel` and
    corrected by λ times the linear interpolation of its residuals r = z − fit(z), and
    predicts the other half, for every λ of `SHARE_CANDIDATES`. With `inverse` the planes and
    the correction are fitted to 1/z; the errors are still in metres. `repeats` > 1 averages each
    sample's errors over that many splits (seeds `seed`, `seed` + 1, ...): one split's luck no longer
    decides a choice. `triangulations`: a dict shared by calls on the same samples, which then
    triangulate each half once (`linear_fill_at`).
    """
    return np.mean([_split_errors(kernel, rows, cols, depth, weight, ridge, seed + k, inverse, triangulations)
                    for k in range(max(1, repeats))], 0)


def _split_errors(kernel: GeodesicKernel, rows: np.ndarray, cols: np.ndarray, depth: np.ndarray,
                  weight: np.ndarray, ridge: float, seed: int, inverse: bool,
                  triangulations: dict | None) -> np.ndarray:
    """N × len(`SHARE_CANDIDATES`) errors of one seeded 2-fold split (see `correction_errors`), in sample order."""
    from depthkit.interpolation import linear_fill_at

    truth = depth
    if inverse:
        depth = 1.0 / depth
    n = depth.size
    h, w = kernel.shape
    fold = np.random.default_rng(seed).permutation(n) % 2 == 0
    img = np.zeros((h, w, 18), np.float32)
    u, v = kernel.uu[rows, cols], kernel.vv[rows, cols]
    for k, sel in enumerate((fold, ~fold)):
        img[rows[sel], cols[sel], 9 * k:9 * k + 9] = _plane_moments(
            weight[sel][:, None], depth[sel][:, None], u[sel][:, None], v[sel][:, None])[:, 0]
    f = kernel.filter(img).astype(np.float64)[rows, cols]
    errors = []
    for k, (fit_sel, test_sel) in enumerate(((fold, ~fold), (~fold, fold))):
        m = f[:, 9 * k:9 * k + 9]
        plane = _solve_planes(m[None], u[None], v[None], ridge)[0]
        r = depth[fit_sel] - plane[fit_sel]
        c = linear_fill_at(cols[fit_sel], rows[fit_sel], r, cols[test_sel], rows[test_sel], triangulations)
        fits = [plane[test_sel] + lam * c for lam in SHARE_CANDIDATES]
        if inverse:
            fits = [1.0 / np.maximum(q, 1e-9) for q in fits]
        errors.append((test_sel, np.stack([weight[test_sel] * np.abs(truth[test_sel] - q) for q in fits], 1)))
    out = np.empty((n, len(SHARE_CANDIDATES)))
    for test_sel, e in errors:
        out[test_sel] = e
    return out


def share_from_errors(err: np.ndarray) -> tuple[float, float, float]:
    """(λ, mean error, standard error) from `correction_errors`: how much of the residuals is signal.

    Exact samples give residual fields that vary smoothly (λ near 1); noisy ones give residuals
    that say nothing about their neighbours (λ near 0), so the map is not pulled through the
    noise. Of the candidates whose mean error is within one standard error (of the difference
    to the full correction) of the least, the largest λ is taken: exact input keeps its exact
    correction unless the samples clearly say otherwise.
    """
    mean = err.mean(0)
    best = int(np.argmin(mean))
    se = float(np.std(err[:, best] - err[:, -1]) / np.sqrt(len(err)))
    pick = int(np.flatnonzero(mean <= mean[best] + se).max())
    return float(SHARE_CANDIDATES[pick]), float(mean[pick]), se


@dataclass(frozen=True)
class FitChoice:
    """What `choose_fit` picked: `kernel`, correction share λ, `inverse` (planes in 1/z) and `smoothing`
    (0 = not one of `SMOOTH_CANDIDATES`, k = its k-th)."""

    kernel: GeodesicKernel
    share: float
    inverse: bool = False
    smoothing: int = 0


def choose_fit(kernel: GeodesicKernel, rows: np.ndarray, cols: np.ndarray, depth: np.ndarray, weight: np.ndarray,
               ridge: float, smoother: Sequence[Callable[[], GeodesicKernel]] = (),
               alternatives: Sequence[tuple[GeodesicKernel, bool]] = ()) -> FitChoice:
    """The fit with the least 2-fold cross-validated error at the samples (`correction_errors`, each
    sample's error averaged over up to `CV_REPEATS` splits, fewer for many samples: `CV_SPLIT_SAMPLES`).

    The frame's own `kernel` in depth, with its `share_from_errors` λ, is the default. The
    `alternatives` ((kernel, inverse), e.g. from `ADAPT_CANDIDATES`) are tried on every frame and
    one replaces the default only when its error is lower by more than the standard error of
    the per-sample difference, so that a choice among several does not follow noise (sparse
    indoor frames mostly keep the default; dense LiDAR takes the half-width kernel). The
    `smoother` kernels are built and tried only when the default's λ is below 1, i.e. the
    samples look noisy, with planes in depth (in inverse depth they did worse on relative
    noise: averaging 1/z of noisy samples is biased); one is taken
    only when its error is lower by more than the first's standard error, so exact input keeps
    the frame's own kernel; its λ is then the least-error one (no preference for the exact
    correction once the samples are known to be noisy). Noisy samples' held-out errors are the
    true error plus the noise, so the comparison needs no noise level. Fewer than 16 samples:
    the frame's kernel, λ = 1.
    """
    if depth.size < 16:
        return FitChoice(kernel, 1.0)
    tris: dict = {}  # every candidate splits the same samples into the same halves: triangulate each once
    repeats = min(CV_REPEATS, max(1, round(CV_SPLIT_SAMPLES / depth.size)))
    errors = partial(correction_errors, rows=rows, cols=cols, depth=depth, weight=weight, ridge=ridge,
                     repeats=repeats, triangulations=tris)
    errs = errors(kernel)
    share, err, se = share_from_errors(errs)
    base = errs[:, SHARE_CANDIDATES.index(share)]
    best, bound = FitChoice(kernel, share), err
    for k, inverse in alternatives:
        e = errors(k, inverse=inverse)
        j = int(np.argmin(e.mean(0)))
        mean = float(e[:, j].mean())
        if mean < min(bound, err - float(np.std(e[:, j] - base)) / np.sqrt(len(base))):
            best, bound = FitChoice(k, float(SHARE_CANDIDATES[j]), inverse), mean
    bound = min(bound, err - se)
    if share < 1.0:
        for i, make in enumerate(smoother, 1):
            k = make()
            mean_all = errors(k).mean(0)
            j = int(np.argmin(mean_all))
            if mean_all[j] < bound:
                best, bound = FitChoice(k, float(SHARE_CANDIDATES[j]), False, i), float(mean_all[j])
    return best


def weighted_mean_fill(kernel: GeodesicKernel, rows: np.ndarray, cols: np.ndarray, values: np.ndarray,
                       weight: np.ndarray) -> np.ndarray:
    """H×W float64 kernel-weighted mean of N `values` at pixels (rows, cols) with weights `weight` N:
    normalised convolution of order 0 (edge-aware: a value barely crosses a colour or segment edge)."""
    h, w = kernel.shape
    img = np.zeros((h, w, 2), np.float32)
    img[rows, cols, 0] = weight * values
    img[rows, cols, 1] = weight
    f = kernel.filter(img).astype(np.float64)
    return f[..., 0] / np.maximum(f[..., 1], 1e-12)


def guided_plane_fit(
    rgb: np.ndarray,
    sparse: np.ndarray,
    *,
    spacing: float = 1.0,
    sigma_r: float | None = None,
    ridge: float | None = None,
    iterations: int = 2,
    labels: np.ndarray | None = None,
    edges: np.ndarray | None = None,
    barrier: float = 1.5,
    exact: bool = True,
    clamp: bool = True,
    weights: np.ndarray | None = None,
    shrink: bool = False,
    smooth: bool = False,
    adapt: bool = False,
    edge_fill: float = 0.0,
    spread: bool = False,
    info: dict | None = None,
) -> np.ndarray:
    """H×W float32 depth (metres) from `sparse` (H×W, 0 = no sample) guided by `rgb` (H×W×3 uint8).

    `labels` (H×W ints) / `edges` (H×W bool) add `barrier` colour units
    (i.e. `barrier`·σ_r mean colour steps) to every neighbour step that crosses
    a label change or touches an edge pixel. `sigma_r` defaults to 12 with
    barriers (the segments do the edge work, colour only helps) and 5 without.
    `ridge` None chooses the slope damping per frame by cross-validation
    (`choose_ridge`).

    `weights` (H×W in [0, 1], e.g. `depthkit.robust.Reliability.weight_map`) weight each
    sample in the fits; samples under 0.5 are not trusted: they set neither the clamp range
    nor the exact correction, which interpolates the trusted samples' residuals (so the map
    passes through every trusted sample). `shrink` scales that correction by
    the cross-validated share of signal in the residuals (`share_from_errors`: 1 for exact
    samples, towards 0 for noisy ones). With `shrink` and
    `smooth`, samples that look noisy (share < 1) also try the smoother kernels of
    `SMOOTH_CANDIDATES` (`choose_fit`: more samples averaged per pixel, chosen by the
    same cross-validation). With `shrink` and `adapt`, every frame also tries the fits of
    `ADAPT_CANDIDATES` (planes in inverse depth, a kernel half as wide), kept only where that
    cross-validation finds them better by more than a standard error (`choose_fit`). With
    `edge_fill` > 0 the exact correction first spreads the residuals by normalised convolution
    with the kernel narrowed to `edge_fill` × σ_s (edge-aware: a residual does not cross a
    depth edge the way a Delaunay triangle does), then interpolates what is left at the
    samples linearly, so the map still passes through every trusted sample. `info`,
    when given a dict, receives sigma_s, ridge, shrink, smoothing (the index into
    `SMOOTH_CANDIDATES` plus one; 0 = none of them) and inverse (planes fitted to 1/z), and
    with `spread` the H×W spread σ of the samples about each pixel's plane
    (`depthkit.confidence.spread_from_moments`) as `plane_spread`.
    See the module docstring.
    """
    from depthkit.interpolation import linear_fill

    sp = np.asarray(sparse, dtype=np.float64)
    h, w = sp.shape
    mask = sp > 0
    n = int(mask.sum())
    if n == 0:
        raise DataError("guided: no sparse samples to propagate")
    base_r = sigma_r if sigma_r is not None else default_sigma_r(labels is not None or edges is not None)

    def kernel_for(fs: float = 1.0, fr: float = 1.0) -> GeodesicKernel:
        return GeodesicKernel.for_image(rgb, (h, w), n, spacing=spacing * fs, sigma_r=base_r * fr, labels=labels,
                                        edges=edges, barrier=barrier, iterations=iterations)

    kernel = kernel_for()
    rows, cols = np.nonzero(mask)
    z = sp[rows, cols]
    wz = np.ones(n) if weights is None else np.clip(np.asarray(weights, dtype=np.float64)[rows, cols], 0.0, 1.0)
    trusted = wz >= 0.5
    if not trusted.any():
        raise DataError("guided: no trusted sparse samples to propagate")
    wmap = np.zeros((h, w))
    wmap[rows, cols] = wz
    # float32 filtering (moments are O(1..100) in σ_s units; 1e-7 relative error), float64 solve
    used = wmap if weights is not None else mask.astype(np.float64)

    def filtered_moments(k: GeodesicKernel, values: np.ndarray) -> np.ndarray:
        m = _plane_moments(used, values, k.uu, k.vv)
        if spread:
            m = np.concatenate([m, (used * values * values)[..., None]], -1)
        return k.filter(m.astype(np.float32)).astype(np.float64)

    if ridge is None:
        keep = mask if weights is None else (wmap >= 0.5)
        ridge = choose_ridge(keep, sp * keep, kernel.uu, kernel.vv, kernel.step_h, kernel.step_v, kernel.sigma_s,
                             iterations)
    t = trusted
    choice = FitChoice(kernel, 1.0)
    if exact and shrink:
        smoother = [partial(kernel_for, fs, fr) for fs, fr in SMOOTH_CANDIDATES] if smooth else []
        alternatives = [(kernel if fs == 1.0 else kernel.scaled(fs), inv)
                        for fs, inv in (ADAPT_CANDIDATES if adapt else ())]
        choice = choose_fit(kernel, rows[t], cols[t], z[t], wz[t], ridge, smoother, alternatives)
    kernel, share = choice.kernel, choice.share
    # with `inverse` the planes, the clamp and the correction live in 1/z; the map is turned back at the end
    values, zt = (np.where(mask, 1.0 / np.where(mask, sp, 1.0), 0.0), 1.0 / z[t]) if choice.inverse else (sp, z[t])
    full = filtered_moments(kernel, values)
    pred = _solve_planes(full[..., :9], kernel.uu, kernel.vv, ridge)
    lo, hi = float(zt.min()), float(zt.max())
    if clamp:
        pred = np.clip(pred, lo, hi)
    if exact:
        resid = share * (zt - pred[rows[t], cols[t]])
        if edge_fill:
            spread_r = weighted_mean_fill(kernel.scaled(edge_fill), rows[t], cols[t], resid, wz[t])
            pred = pred + spread_r
            resid = resid - spread_r[rows[t], cols[t]]
        pred = pred + linear_fill(cols[t], rows[t], resid, (h, w))
        if clamp:
            pred = np.clip(pred, lo, hi)
    if choice.inverse:
        pred = 1.0 / np.maximum(pred, 1e-9)
    if info is not None:
        info.update(sigma_s=float(kernel.sigma_s), ridge=float(ridge), shrink=round(share, 4),
                    smoothing=choice.smoothing, inverse=choice.inverse)
        if spread:
            from depthkit.confidence import spread_from_moments

            sigma = spread_from_moments(full, kernel.uu, kernel.vv, ridge)
            # σ of 1/z to σ of z: dz = z²·d(1/z)
            info["plane_spread"] = (sigma * pred * pred).astype(np.float32) if choice.inverse else sigma
    return pred.astype(np.float32)
