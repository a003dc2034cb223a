"""How far to trust each sparse depth sample: leave-one-out residuals, a two-class mixture and local consensus.

Real sparse input holds wrong samples: SLAM/SfM mismatches, multipath returns, LiDAR points
seen behind a foreground object. `sample_reliability` gives every sample a weight in [0, 1]
(the posterior probability that it is right) without being told the sensor's noise:

0. **Visibility.** A sample surrounded by clearly nearer samples lies inside a nearer
   surface: the camera cannot see it (LiDAR–camera parallax bleeds background points onto
   foreground objects). It gets weight 0 (`occluded_samples`).
1. **Leave-one-out prediction.** Each sample's depth is predicted from all the others with
   the same edge-aware local plane fit the guided predictor uses (`GeodesicKernel`; the
   sample's own weight at its pixel, `GeodesicKernel.self_weights`, is taken out of the
   filtered moments, so this is exact leave-one-out at the cost of one fit), weighted by the
   current reliabilities; in z and in 1/z, with and without slope damping, and ẑ is the fit
   nearest the sample (the predictor can follow any of them). r = log(z / ẑ) is its residual.
2. **Scale.** s = max(MAD(r₀ over trusted samples)·1.4826, `MIN_SCALE`)·(1 + β·g), r₀ the residual
   against the damped fit in z (the nearest of four would flatter the scale), with g =
   max(0, log(median support / support)): a sample whose neighbours carry little kernel
   weight (across a segment boundary, far away) is predicted less well, so its residual
   counts for less (β = `SUPPORT_BETA`).
3. **Mixture.** A right sample's residual is N(0, s²); a wrong one's is uniform over the
   frame's log-depth range L (a wrong match can land anywhere). With ε the share of wrong
   samples (estimated from the weights, starting at `START_OUTLIERS`), the weight is
   w = (1−ε)·N(r; 0, s) / ((1−ε)·N(r; 0, s) + ε/L). Exact input ends with ε ≈ 0.
4. **Consensus.** A sample that differs from its surroundings because it lies on another
   surface (a lone chair sample in front of a wall, a far corridor seen through a door) has
   other samples at its own depth nearby; an outlier mostly does not. From the second round
   on, c = the share of its leave-one-out kernel mass held by trusted samples within
   `CONSENSUS_TAU` in log depth (soft depth bins filtered like the moments), and
   w = max(w, c / (c + `CONSENSUS_HALF`)).
5. Steps 1–4 repeat `ROUNDS` times. A per-sample prior p (e.g. `depthkit.hints.prior_weights`
   from SfM track lengths and triangulation angles) scales a sample's prior odds of being
   right, (1−ε)·p: a weakly triangulated point must agree with its neighbours to be trusted,
   one with p = 0 never is.
6. **Lone samples.** With segment labels, an untrusted sample whose segment holds no trusted
   sample is the only witness of that segment's depth; nothing inside the segment contradicts
   it. Its weight becomes at least the posterior (1−ε)·a / ((1−ε)·a + ε·b), with a =
   `LONE_RIGHT` the share of right samples found alone and contradicted so, and b =
   `LONE_WRONG` the share of wrong ones, and ε here the share of the *other* samples that are
   not trusted (`lone_prior_share`): a frame whose samples look clean keeps them, a frame with
   many wrong samples does not.

`trusted` = w ≥ 0.5. When no sample ends trusted there is no majority to call the others wrong: every one
not known to be bad (hidden, or of prior 0) gets w = 0.5 and is used as given (`info["untold"]`). The constants
were set on the 34 curated NYU-Depth-v2 test frames at 200 samples (exact, 5 % and 10 % outliers,
`benchmarks/robustness.py`); they are unitless.

>>> rgb = np.full((30, 40, 3), 128, np.uint8)
>>> sp = np.zeros((30, 40), np.float32)
>>> sp[2::6, 3::6] = 2.0
>>> sp[14, 21] = 3.5                                    # one wrong sample on a flat wall
>>> rel = sample_reliability(rgb, sp)
>>> int((~rel.trusted).sum()), bool(rel.trusted[rel.rows == 14].all())
(1, False)
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Residual scale floor (log depth): relative errors below 1 % are never called wrong.
MIN_SCALE = 0.01
#: Growth of the residual scale with the log of a sample's missing kernel support.
SUPPORT_BETA = 0.25
#: The share of wrong samples assumed before the first estimate.
START_OUTLIERS = 0.05
#: Two samples agree when their log depths differ by about this much (a soft depth bin's width).
CONSENSUS_TAU = 0.2
#: Consensus share at which a sample's consensus weight is 1/2.
CONSENSUS_HALF = 0.2
#: Visibility: a sample nearer by more than this fraction is in front (not the same surface).
VISIBILITY_GAP = 0.1
#: Visibility: the local sample spacing is the distance to this many-th nearest sample.
VISIBILITY_NEIGHBOURS = 4
#: Visibility: only samples at most this many pixels apart (LiDAR-dense) can show that one is hidden.
VISIBILITY_MAX_SPACING = 4.0
#: Rounds of prediction and reweighting.
ROUNDS = 4
#: Share of right samples that end up alone in their segment and contradicted by the others (curated NYU frames).
LONE_RIGHT = 0.003
#: Share of wrong samples that end up so (curated NYU frames, 5 % and 10 % outliers).
LONE_WRONG = 0.10
#: A frame whose samples scatter by more than this (log depth, robust) about their neighbours' fit gets a warning.
SCATTER_WARN = 0.2
#: Fewer samples than this are trusted as given (nothing to compare them with), with one warning line
MIN_CHECKED = 8
#: Range of the estimated share of wrong samples.
OUTLIER_SHARE_RANGE = (1e-3, 0.5)
#: `agreeing_group`: rejected samples this many or more (and `GROUP_SHARE` of all), lying together and agreeing with
#: each other, get one warning line: a surface the image does not show (a white box on a white wall) may be lost.
GROUP_MIN = 5
#: ... and at least this share of the frame's samples (dense LiDAR: a bled edge is many samples, not a surface).
GROUP_SHARE = 0.02


@dataclass
class Reliability:
    """Per-sample reliability of one frame's samples, in row-major pixel order (as `np.nonzero`).

    `rows`, `cols`: N pixel coordinates; `depth`: N metres; `weight`: N in [0, 1];
    `predicted`: N leave-one-out depths (metres) of the last round; `residual`: N log(z/ẑ);
    `scale`: N residual scales; `outlier_share`: the estimated share ε of wrong samples.
    """

    rows: np.ndarray
    cols: np.ndarray
    depth: np.ndarray
    weight: np.ndarray
    predicted: np.ndarray
    residual: np.ndarray
    scale: np.ndarray
    outlier_share: float
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def trusted(self) -> np.ndarray:
        """N bool: weight ≥ 0.5."""
        return self.weight >= 0.5

    @property
    def rejected(self) -> int:
        """How many samples are not trusted."""
        return int(np.count_nonzero(~self.trusted))

    def weight_map(self, shape: tuple[int, int]) -> np.ndarray:
        """H×W float32 weights at the sample pixels, 0 elsewhere."""
        out = np.zeros(shape, np.float32)
        out[self.rows, self.cols] = self.weight
        return out

    def trusted_sparse(self, shape: tuple[int, int]) -> np.ndarray:
        """H×W float32 sparse map of the trusted samples only (metres, 0 elsewhere)."""
        out = np.zeros(shape, np.float32)
        keep = self.trusted
        out[self.rows[keep], self.cols[keep]] = self.depth[keep]
        return out


@dataclass
class SamplePlacement:
    """Where N samples sit for a `GeodesicKernel`: its pixel of each (`rows`, `cols`, possibly shared on
    a coarse kernel), their plane coordinates `u`, `v` (σ_s units, from their own fine pixels) and
    `self_weight` (N: each sample's kernel weight at its own kernel pixel)."""

    rows: np.ndarray
    cols: np.ndarray
    u: np.ndarray
    v: np.ndarray
    self_weight: np.ndarray

    @classmethod
    def on(cls, kernel: Any, fine: Any, rows: np.ndarray, cols: np.ndarray, factor: int) -> SamplePlacement:
        """Samples at fine pixels (rows, cols) of `fine`, placed on `kernel` (`fine` pooled `factor`×`factor`)."""
        # a sample in a pooled-away odd last row or column goes to the block beside it
        kr = np.minimum(rows // factor, kernel.shape[0] - 1)
        kc = np.minimum(cols // factor, kernel.shape[1] - 1)
        return cls(kr, kc, fine.uu[rows, cols], fine.vv[rows, cols], kernel.self_weights(kr, kc))

    def image(self, kernel: Any, values: np.ndarray) -> np.ndarray:
        """H×W×C float32 kernel image holding N×C `values` summed at the samples' kernel pixels."""
        h, w = kernel.shape
        img = np.zeros((h, w, values.shape[1]), np.float64)
        np.add.at(img, (self.rows, self.cols), values)
        return img.astype(np.float32)


def leave_one_out(kernel: Any, at: SamplePlacement, depth: np.ndarray, weight: np.ndarray,
                  ridge: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ẑ, support, ẑ_damped): each sample's depth predicted from all the others (N metres), their kernel mass (N),
    and the slope-damped plane fit in z alone (N metres), whose residuals set the frame's residual scale.

    ẑ is whichever of four plane fits lies nearest the sample: in z and in 1/z, each with the slope damping
    `ridge` and without. The predictor can take either depth space (`adapt`) and follows a steep slope
    exactly, so a sample is judged by the best surface its neighbours describe: a surface receding ×25
    across the frame put its near samples 5-15 % off the damped fit in z (its neighbours lie on the deep
    side), and a receding plane, linear in 1/z, is curved in z. A wrong sample is off all four.
    `kernel` a `GeodesicKernel`, `at` the samples' placement on it; `weight` N ≥ 0.
    """
    from depthkit.propagation import _plane_moments, _solve_planes

    own = _plane_moments(weight[:, None], depth[:, None], at.u[:, None], at.v[:, None])[:, 0]   # N×9
    own = np.concatenate([own, own[:, :3] / depth[:, None]], 1)                               # N×12: + 1/z moments
    m = kernel.filter(at.image(kernel, own)).astype(np.float64)[at.rows, at.cols]             # self included
    m = m - at.self_weight[:, None] * own
    in_z, in_inverse = m[None, :, :9], np.concatenate([m[:, :6], m[:, 9:]], 1)[None]
    damped = _solve_planes(in_z, at.u[None], at.v[None], ridge)[0]
    pred, off = damped, np.abs(np.log(depth / np.maximum(damped, 1e-300)))
    for r in sorted({0.0, ridge}):
        q = _solve_planes(in_inverse, at.u[None], at.v[None], r)[0]
        fits = [np.where(q > 0, 1.0 / np.where(q > 0, q, 1.0), np.nan)]
        if r != ridge:
            fits.append(_solve_planes(in_z, at.u[None], at.v[None], r)[0])
        for fit in fits:
            ok = np.isfinite(fit) & (fit > 0)
            fit_off = np.where(ok, np.abs(np.log(depth / np.where(ok, fit, 1.0))), np.inf)
            pred, off = np.where(fit_off < off, fit, pred), np.minimum(fit_off, off)
    return pred, np.maximum(m[:, 0], 0.0), damped


def consensus_share(kernel: Any, at: SamplePlacement, depth: np.ndarray, weight: np.ndarray,
                    tau: float | None = None) -> np.ndarray:
    """N in [0, 1]: the share of each sample's leave-one-out kernel mass held by samples at about its depth.

    Depths are spread over tent-shaped log-depth bins `tau` apart; the agreement of two
    samples is Σ_b φ_b(z_i)·φ_b(z_j), normalised by a sample's agreement with itself.
    """
    tau = CONSENSUS_TAU if tau is None else tau
    lz = np.log(depth)
    lo = float(lz.min())
    nb = int(np.floor((float(lz.max()) - lo) / tau)) + 2
    pos = (lz - lo) / tau
    left = np.floor(pos).astype(np.int64)
    frac = pos - left
    right = np.minimum(left + 1, nb - 1)
    # each sample touches two bins: left (1 - frac) and left + 1 (frac); one filtered channel per bin
    vals = np.zeros((depth.size, nb))
    idx = np.arange(depth.size)
    vals[idx, left] += weight * (1.0 - frac)
    vals[idx, right] += weight * frac
    f = kernel.filter(at.image(kernel, vals)).astype(np.float64)[at.rows, at.cols]   # N×B
    total_mass = f.sum(-1)                                                            # a sample's tents sum to 1
    phi_l, phi_r = 1.0 - frac, frac
    agree = phi_l * f[idx, left] + phi_r * f[idx, right]
    self_agree = phi_l * phi_l + phi_r * phi_r
    agree = agree - at.self_weight * weight * self_agree                  # leave the sample itself out
    mass = total_mass - at.self_weight * weight
    return np.clip(agree / np.maximum(mass * self_agree, 1e-12), 0.0, 1.0)


def occluded_samples(rows: np.ndarray, cols: np.ndarray, depth: np.ndarray, gap: float | None = None,
                     neighbours: int = VISIBILITY_NEIGHBOURS) -> np.ndarray:
    """N bool: samples the camera cannot see, because nearer samples surround them (LiDAR–camera parallax).

    A range sensor beside the camera sees background that the camera's foreground hides, and
    those points land on the foreground's pixels. Such a sample has, within twice its local
    sample spacing (the distance to its `neighbours`-th nearest sample), samples nearer by
    more than `gap` (relative, default `VISIBILITY_GAP`) in at least three of the four image
    quadrants around it: it lies inside a nearer surface, not beside it. A background sample
    seen past an object's edge has nearer samples on one side only and is kept. Only dense
    input can show this: where the local spacing exceeds `VISIBILITY_MAX_SPACING` pixels, a
    far sample between nearer ones may as well be seen through a gap (the end wall of a room
    is surrounded by nearer walls), so sparser samples are never called hidden.
    """
    from scipy.spatial import cKDTree

    gap = VISIBILITY_GAP if gap is None else gap
    n = depth.size
    out = np.zeros(n, dtype=bool)
    if n <= neighbours:
        return out
    pts = np.stack([cols, rows], 1).astype(np.float64)
    tree = cKDTree(pts)
    dist, _ = tree.query(pts, k=neighbours + 1)
    radius = 2.0 * dist[:, -1]
    lists = tree.query_ball_point(pts, radius)
    counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=n)
    j = np.fromiter((k for x in lists for k in x), dtype=np.int64, count=int(counts.sum()))
    i = np.repeat(np.arange(n), counts)
    nearer = depth[j] < depth[i] * (1.0 - gap)
    i, j = i[nearer], j[nearer]
    dx, dy = cols[j] - cols[i], rows[j] - rows[i]
    quadrant = np.where(dx > 0, np.where(dy >= 0, 1, 8), np.where(dy > 0, 2, 4))
    seen = np.zeros(n, dtype=np.int64)
    np.bitwise_or.at(seen, i, quadrant)
    bits = (seen & 1) + ((seen >> 1) & 1) + ((seen >> 2) & 1) + ((seen >> 3) & 1)
    return (bits >= 3) & (dist[:, -1] <= VISIBILITY_MAX_SPACING)


def lone_prior_share(weight: np.ndarray, lone: np.ndarray, live: np.ndarray, fallback: float) -> float:
    """The share of wrong samples that the lone-sample rule takes as its prior: the share of the *other*
    live samples (not lone, prior > 0) that are not trusted, within `OUTLIER_SHARE_RANGE`.

    The mixture's ε (the mean of 1 − w) also counts every sample's small doubt: on real sensor depth,
    whose residuals have heavier tails than a Gaussian, 200 exact samples leave ε at 2–4 % with one or
    two rejected, which is past the ε ≈ 2.9 % at which a lone sample's posterior falls under 1/2, so
    the only sample of a far window or a thin object was dropped. The lone samples, whose rightness is
    the question, do not vote on it. N-arrays `weight`, `lone`, `live`; `fallback` when no other
    sample is live.
    """
    others = live & ~lone
    if not others.any():
        return fallback
    lo, hi = OUTLIER_SHARE_RANGE
    return float(np.clip(np.mean(weight[others] < 0.5), lo, hi))


def sample_reliability(
    rgb: np.ndarray,
    sparse: np.ndarray,
    *,
    labels: np.ndarray | None = None,
    edges: np.ndarray | None = None,
    prior: np.ndarray | None = None,
    spacing: float = 1.0,
    sigma_r: float | None = None,
    barrier: float = 1.5,
    iterations: int = 2,
    ridge: float = 0.05,
    rounds: int = ROUNDS,
    visibility: bool = True,
    coarse: bool = False,
    kernel: Any = None,
) -> Reliability:
    """Reliability of the samples of `sparse` (H×W metres, 0 = none) in `rgb` (H×W×3 uint8).

    `labels`/`edges`, `spacing`, `sigma_r`, `barrier` and `iterations` shape the edge-aware
    kernel as in `guided_plane_fit` (or pass a ready `kernel`); `prior` H×W in [0, 1] scales each
    sample's prior probability of being right (0 = known bad). With `visibility`, samples hidden behind nearer ones
    (`occluded_samples`) get weight 0 first. `coarse` estimates on the image pooled 2×2 (a
    quarter of the work; on the curated NYU frames MAE 0.0907 against 0.0898 at 5 % outliers).
    Fewer than 8 samples are all trusted (nothing to compare with) unless hidden or of prior 0.
    See the module docstring.
    """
    from depthkit.propagation import GeodesicKernel

    sp = np.asarray(sparse, dtype=np.float64)
    rows, cols = np.nonzero(sp > 0)
    z = sp[rows, cols]
    n = z.size
    if n == 0:  # nothing to weigh (the predictor says so, in its own words)
        return Reliability(rows, cols, z, np.zeros(0), z.copy(), np.zeros(0), np.zeros(0), 0.0,
                           {"rounds": 0, "hidden": 0})
    p = np.ones(n) if prior is None else np.clip(np.asarray(prior, dtype=np.float64)[rows, cols], 0.0, 1.0)
    hidden = occluded_samples(rows, cols, z) if visibility else np.zeros(n, dtype=bool)
    p = np.where(hidden, 0.0, p)
    if n < MIN_CHECKED:  # nothing to compare with: a low prior (a short SfM track) does not reject; 0 (known bad) does
        return Reliability(rows, cols, z, np.where(p > 0, np.maximum(p, 0.5), 0.0), z.copy(), np.zeros(n),
                           np.full(n, MIN_SCALE), 0.0, {"rounds": 0, "hidden": int(hidden.sum())})
    if kernel is None:
        kernel = GeodesicKernel.for_image(rgb, sp.shape, n, spacing=spacing, sigma_r=sigma_r, labels=labels,
                                          edges=edges, barrier=barrier, iterations=iterations)
    coarse = coarse and min(kernel.shape) >= 64
    work = kernel.coarse() if coarse else kernel
    at = SamplePlacement.on(work, kernel, rows, cols, 2 if coarse else 1)
    log_range = max(float(np.log(np.percentile(z, 99) / np.percentile(z, 1))), float(np.log(2.0)))
    w = p.copy()
    eps = START_OUTLIERS
    lo_eps, hi_eps = OUTLIER_SHARE_RANGE
    pred = z.copy()
    resid = np.zeros(n)
    scale = np.full(n, MIN_SCALE)
    for it in range(max(1, rounds)):
        pred, support, damped = leave_one_out(work, at, z, w, ridge)
        pred = np.maximum(pred, 1e-3 * float(z.min()))
        resid = np.log(z / pred)
        good = w >= 0.5
        # the scale comes from the damped fit in z alone: the nearest of four fits would flatter every sample
        spread = np.log(z / np.maximum(damped, 1e-3 * float(z.min())))
        base = spread[good] if good.sum() >= 8 else spread
        mad = max(1.4826 * float(np.median(np.abs(base))), MIN_SCALE)
        ref = float(np.median(support))
        gap = np.maximum(0.0, np.log(max(ref, 1e-12) / np.maximum(support, 1e-12)))
        scale = mad * (1.0 + SUPPORT_BETA * gap)
        right = (1.0 - eps) * p  # the prior odds of each sample: the frame's share, times its own prior
        inlier = right * np.exp(-0.5 * (resid / scale) ** 2) / (np.sqrt(2.0 * np.pi) * scale)
        w_new = inlier / (inlier + (1.0 - right) / log_range)
        if it > 0:
            c = consensus_share(work, at, z, w)
            w_new = np.maximum(w_new, np.where(p > 0, c / (c + CONSENSUS_HALF), 0.0))
        w = w_new
        live = p > 0  # known-bad samples (hidden, prior 0) say nothing about the others
        eps = float(np.clip(np.mean(1.0 - w_new[live]) if live.any() else hi_eps, lo_eps, hi_eps))
    lone = np.zeros(n, dtype=bool)
    if labels is not None:
        seg = np.asarray(labels)[rows, cols]
        lone = (w < 0.5) & ~np.isin(seg, np.unique(seg[w >= 0.5]))
        lone &= p > 0
        eps = lone_prior_share(w, lone, p > 0, eps)
        right = (1.0 - eps) * LONE_RIGHT * p
        w = np.where(lone, np.maximum(w, right / (right + (1.0 - (1.0 - eps) * p) * LONE_WRONG)), w)
    lone &= w >= 0.5  # the lone samples that are trusted after all (`lone_kept` of the frame log)
    # none trusted: no majority to call the others wrong (samples log-uniform over 1 µm .. 1 km rejected all 8, and
    # the predictor failed on "no trusted sparse samples"); all but the known-bad are used as given
    untold = not np.any(w >= 0.5) and bool(np.any(p > 0))
    if untold:
        w = np.where(p > 0, 0.5, 0.0)
    return Reliability(rows, cols, z, w, pred, resid, scale, eps, {"rounds": max(1, rounds), "lone": int(lone.sum()),
                                                                    "spread": round(mad, 4),
                                                                    "hidden": int(hidden.sum()), "untold": untold,
                                                                    "known_bad": p <= 0})


def agreeing_group(rel: Reliability) -> tuple[int, float, float, float] | None:
    """(count, row, column, depth in metres) of the largest group of rejected samples that lie together (each within
    twice the frame's median sample spacing of another) and agree with each other (log depths within 3 residual
    scales), when it holds `GROUP_MIN` samples and `GROUP_SHARE` of the frame's or more; else None.

    Wrong samples are scattered one by one; many rejected samples that agree among themselves are more likely a
    surface the colour does not separate from its surroundings, which the robust fit drops as a whole. Samples known
    to be bad (hidden, prior 0: `info["known_bad"]`) are not counted.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = rel.depth.size
    known_bad = rel.info.get("known_bad", np.zeros(n, dtype=bool))
    idx = np.flatnonzero(~rel.trusted & ~known_bad)
    if idx.size < max(GROUP_MIN, GROUP_SHARE * n):
        return None
    pts = np.column_stack([rel.rows, rel.cols]).astype(np.float64)
    spacing = float(np.median(cKDTree(pts).query(pts, k=2)[0][:, 1]))
    pairs = cKDTree(pts[idx]).query_pairs(r=2.0 * spacing, output_type="ndarray")
    logz = np.log(rel.depth[idx])
    tol = 3.0 * np.maximum(rel.scale[idx][pairs[:, 0]], rel.scale[idx][pairs[:, 1]]) if pairs.size else 0.0
    pairs = pairs[np.abs(logz[pairs[:, 0]] - logz[pairs[:, 1]]) < tol] if pairs.size else pairs
    if pairs.size == 0:
        return None
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(idx.size, idx.size))
    _, comp = connected_components(graph, directed=False)
    sizes = np.bincount(comp)
    big = int(np.argmax(sizes))
    if sizes[big] < max(GROUP_MIN, GROUP_SHARE * n):
        return None
    members = idx[comp == big]
    return (int(sizes[big]), float(np.median(rel.rows[members])), float(np.median(rel.cols[members])),
            float(np.median(rel.depth[members])))


def frame_reliability(frame: Any, *, labels: np.ndarray | None = None, edges: np.ndarray | None = None,
                      spacing: float = 1.0, sigma_r: float | None = None, barrier: float = 1.5,
                      iterations: int = 2, prior: np.ndarray | None = None) -> Reliability:
    """`sample_reliability` of a `Frame`'s samples, stored as `frame.sample_weight` and logged.

    `frame.log["samples"]` gets the counts (`rejected`, `outlier_share`, `hidden`, `lone_kept`)
    and `spread` (the robust scale of the leave-one-out residuals); when half the samples or more
    are rejected, or they scatter by more than `SCATTER_WARN` (so that nothing can be
    told apart), or many rejected samples agree with each other (`agreeing_group`: a surface the
    colour does not set apart, dropped as a whole; `agreeing_rejected` in the log), one warning
    line says so, and the frame completes from what is trusted. An
    earlier stage's `frame.sample_weight` is used as the prior, else the dataset's
    `frame.aux["sparse_hints"]` through `depthkit.hints.prior_weights` (SfM models).
    """
    import logging

    if prior is None and frame.sample_weight is not None:
        prior = frame.sample_weight
    hints = frame.aux.get("sparse_hints")
    if prior is None and hints:
        from depthkit.hints import prior_weights

        prior = prior_weights(hints, frame.shape)
    rel = sample_reliability(frame.rgb, frame.sparse, labels=labels, edges=edges, prior=prior, spacing=spacing,
                             sigma_r=sigma_r, barrier=barrier, iterations=iterations)
    frame.set_sample_weight(rel.weight_map(frame.shape))
    n = int(rel.depth.size)
    frame.log["samples"] = {"count": n, "rejected": rel.rejected, "outlier_share": round(rel.outlier_share, 4),
                            "hidden": int(rel.info.get("hidden", 0)), "lone_kept": int(rel.info.get("lone", 0))}
    spread = float(rel.info.get("spread", 0.0))
    frame.log["samples"]["spread"] = round(spread, 4)
    if 0 < n < MIN_CHECKED:
        logging.getLogger("depthkit").warning(
            "%s: only %d sparse sample%s: too few to check one against the others (%d or more), so %s trusted as "
            "given and the depth away from %s is a coarse extrapolation", frame.name, n, "" if n == 1 else "s",
            MIN_CHECKED, "it is" if n == 1 else "all are", "it" if n == 1 else "them")
    elif rel.info.get("untold"):  # "8 of 8 ... disagree with the others; completing from the 0 left", then a failure
        logging.getLogger("depthkit").warning(
            "%s: none of the %d sparse samples agrees with the others (they scatter by %.0f %% about their "
            "neighbours' fit), so none can be told wrong; %s used as given (check the sensor or its depth scale)",
            frame.name, n, 100 * spread, f"all {n} are" if rel.rejected == 0 else
            f"the {n - rel.rejected} not known to be wrong (hidden, or of prior 0) are")
    elif rel.rejected * 2 >= n:  # exactly half (a 0.5 m / 50 m checkerboard) was silent
        logging.getLogger("depthkit").warning(
            "%s: %d of %d sparse samples disagree with the others and are not trusted; completing from the %d "
            "left (check the sensor or its depth scale)", frame.name, rel.rejected, n, n - rel.rejected)
    elif spread > SCATTER_WARN:
        logging.getLogger("depthkit").warning(
            "%s: the sparse samples scatter by %.0f %% about their neighbours' fit (robust scale; exact input: ~1 %%), "
            "too much to tell right from wrong ones; the depth is a smoothed fit of all %d (check the sensor or its "
            "depth scale)", frame.name, 100 * spread, n)
    elif (group := agreeing_group(rel)) is not None:  # a box the colour does not show was dropped without a word
        count, row, col, depth = group
        frame.log["samples"]["agreeing_rejected"] = count
        logging.getLogger("depthkit").warning(
            "%s: %d rejected sparse samples lie together about pixel (u %.0f, v %.0f) and agree with each other "
            "(%.2f m), not with the samples around them: a surface the image does not set apart may be missing "
            "from the depth (predict's robust: false trusts every sample)", frame.name, count, col, row, depth)
    return rel


def ensure_reliability(frame: Any, barriers: bool = True) -> np.ndarray:
    """`frame.sample_weight`, estimated now when no earlier stage did; H×W float32.

    `frame_reliability` takes the frame's labels, else its edges, as barriers (with `barriers`;
    without, colour alone guides, for stages whose result must not depend on the segmentation).
    """
    if frame.sample_weight is None or "samples" not in frame.log:
        labels = frame.labels if barriers else None
        edges = frame.edges if barriers and labels is None else None
        frame_reliability(frame, labels=labels, edges=edges)
    return frame.sample_weight


#: The `robust` parameter every weight-free predictor and the deformation stages take (see `ensure_reliability`).
ROBUST_DOC = "estimate each sample's reliability (depthkit.robust) and use only the trusted samples"
