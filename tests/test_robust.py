"""depthkit.robust and the robust default: wrong samples are found and not followed; exact input loses nothing."""
from __future__ import annotations

import logging

import numpy as np
import pytest

import depthkit
from depthkit.io.images import read_depth
from depthkit.propagation import GeodesicKernel
from depthkit.robust import occluded_samples, sample_reliability
from depthkit.shipped import shipped_root

ROOM = shipped_root() / "room"


@pytest.fixture(scope="module")
def room():
    exact = depthkit.complete(ROOM / "rgb.png", ROOM / "sparse.csv", ROOM / "intrinsics.json", pipeline="room",
                              labels=ROOM / "labels.png")
    return exact, read_depth(ROOM / "depth.png", "mm")


def _plant(sparse: np.ndarray, every: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Every `every`-th sample ×1.6 or ×0.6 in turn: (sparse, planted mask)."""
    out = sparse.copy()
    v, u = np.nonzero(sparse > 0)
    pick = np.arange(0, len(v), every)
    out[v[pick], u[pick]] *= np.where(np.arange(len(pick)) % 2 == 0, 1.6, 0.6).astype(np.float32)
    planted = np.zeros(sparse.shape, bool)
    planted[v[pick], u[pick]] = True
    return out, planted


def test_self_weights_match_the_filters_impulse_response(room):
    exact, _ = room
    f = exact.frame
    k = GeodesicKernel.for_image(f.rgb, f.shape, int((f.sparse > 0).sum()), labels=f.labels)
    v, u = np.nonzero(f.sparse > 0)
    v, u = v[:6], u[:6]
    img = np.zeros(f.shape + (6,))
    img[v, u, np.arange(6)] = 1.0
    ref = k.filter(img)[v, u, np.arange(6)]
    assert np.allclose(k.self_weights(v, u), ref, rtol=1e-3)


def test_planted_outliers_in_the_room_are_rejected_and_the_depth_there_is_right(room):
    exact, gt = room
    f = exact.frame
    noisy, planted = _plant(f.sparse)
    res = depthkit.complete(f.rgb, noisy, f.intrinsics, pipeline="room", labels=f.labels)
    w = res.frame.sample_weight
    assert np.all(w[planted] < 0.5)                                  # every planted outlier is rejected
    kept = (noisy > 0) & ~planted
    assert np.count_nonzero(w[kept] < 0.5) <= 0.02 * kept.sum()      # and almost no right sample
    near = np.zeros(f.shape, bool)
    for y, x in zip(*np.nonzero(planted), strict=True):
        near[max(0, y - 3):y + 4, max(0, x - 3):x + 4] = True
    near &= gt > 0
    plain = depthkit.complete(f.rgb, noisy, f.intrinsics, pipeline="room", labels=f.labels,
                              predict={"robust": False, "shrink": False}, deform={"robust": False})
    err_robust = np.abs(res.depth - gt)[near].mean()
    err_plain = np.abs(plain.depth - gt)[near].mean()
    err_outliers = np.abs(noisy - gt)[planted].mean()        # what following them would cost
    assert err_robust < 0.1 * err_outliers and err_robust < 0.2 * err_plain
    assert res.frame.log["samples"]["rejected"] == int(np.count_nonzero(w[noisy > 0] < 0.5))
    # SMD anchored nothing on them: the deformed meshes stay where the right samples put them
    assert np.abs(res.depth - res.frame.depth_pred)[near].mean() < 0.02


def test_exact_input_loses_nothing(room):
    exact, gt = room
    f = exact.frame
    plain = depthkit.complete(f.rgb, f.sparse, f.intrinsics, pipeline="room", labels=f.labels,
                              predict={"robust": False, "shrink": False}, deform={"robust": False})
    assert exact.frame.log["samples"]["rejected"] == 0 and exact.frame.log["guided"]["shrink"] == 1.0
    m = gt > 0
    mae_robust = np.abs(exact.depth - gt)[m].mean()
    mae_plain = np.abs(plain.depth - gt)[m].mean()
    assert mae_robust <= 1.01 * mae_plain
    u, v, z = exact.frame.sample_pixels
    assert np.allclose(exact.frame.depth_pred[v, u], z, atol=1e-4)   # the prediction still passes through them


def test_half_the_samples_wrong_degrades_gracefully_and_says_so_in_one_line(room, caplog):
    exact, gt = room
    f = exact.frame
    noisy, planted = _plant(f.sparse, every=1)                       # every sample off by x1.6 or x0.6 ...
    v, u = np.nonzero(f.sparse > 0)
    keep = np.arange(len(v)) % 9 < 4                                 # ... but 4 of every 9 put back: 56 % wrong
    noisy[v[keep], u[keep]] = f.sparse[v[keep], u[keep]]
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        res = depthkit.complete(f.rgb, noisy, f.intrinsics, pipeline="room", labels=f.labels)
    lines = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(lines) == 1 and "\n" not in lines[0] and "scatter by" in lines[0]  # too many to tell apart: it says so
    assert np.all(np.isfinite(res.depth)) and res.depth.min() > 0
    m = gt > 0
    plain = depthkit.complete(f.rgb, noisy, f.intrinsics, pipeline="room", labels=f.labels,
                              predict={"robust": False, "shrink": False}, deform={"robust": False})
    assert np.abs(res.depth - gt)[m].mean() < np.abs(plain.depth - gt)[m].mean()  # a smoothed fit, not worse


def test_most_samples_rejected_completes_from_the_rest_with_one_warning(room, caplog):
    exact, gt = room
    f = exact.frame
    prior = np.where(np.arange(f.sparse.size).reshape(f.shape) % 3 == 0, 1.0, 0.0)  # 2 of 3 known bad
    from depthkit.frame import Frame
    from depthkit.robust import frame_reliability

    frame = Frame(rgb=f.rgb, sparse=f.sparse, intrinsics=f.intrinsics, name="room")
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        frame_reliability(frame, labels=f.labels, prior=prior)
    lines = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(lines) == 1 and "disagree with the others" in lines[0] and "completing from the" in lines[0]
    assert frame.log["samples"]["rejected"] * 2 > int((f.sparse > 0).sum())


def test_too_few_samples_to_check_are_trusted_with_one_warning(room, caplog):
    exact, _ = room
    f = exact.frame
    from depthkit.frame import Frame
    from depthkit.robust import MIN_CHECKED, frame_reliability

    v, u = np.nonzero(f.sparse > 0)
    few = np.zeros_like(f.sparse)
    few[v[:3], u[:3]] = f.sparse[v[:3], u[:3]] * np.array([1.0, 1.0, 1.8], np.float32)  # one of three wrong
    frame = Frame(rgb=f.rgb, sparse=few, intrinsics=f.intrinsics, name="room")
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        rel = frame_reliability(frame, labels=f.labels)
    lines = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(lines) == 1 and "only 3 sparse samples" in lines[0] and f"({MIN_CHECKED} or more)" in lines[0]
    assert rel.rejected == 0 and frame.log["samples"]["count"] == 3


def test_lone_kept_counts_only_the_lone_samples_that_stay_trusted(room):
    exact, _ = room
    f = exact.frame
    from depthkit.frame import Frame
    from depthkit.robust import frame_reliability

    v, u = np.nonzero(f.sparse > 0)
    labels = f.labels.copy()
    labels[max(v[10] - 1, 0):v[10] + 2, max(u[10] - 1, 0):u[10] + 2] = labels.max() + 1  # a segment of one sample
    found = {}
    for name, every in (("clean", 0), ("noisy", 4)):  # noisy: every 4th sample planted wrong besides
        wrong = _plant(f.sparse, every)[0] if every else f.sparse.copy()
        wrong[v[10], u[10]] = f.sparse[v[10], u[10]] * 1.6  # the lone sample, contradicted by its neighbours
        frame = Frame(rgb=f.rgb, sparse=wrong, intrinsics=f.intrinsics, name="room")
        rel = frame_reliability(frame, labels=labels)
        found[name] = (float(rel.weight[np.flatnonzero((rel.rows == v[10]) & (rel.cols == u[10]))[0]]),
                       frame.log["samples"]["lone_kept"])
    assert found["clean"][0] >= 0.5 and found["clean"][1] == 1  # alone on a clean frame: kept, and counted
    assert found["noisy"][0] < 0.5 and found["noisy"][1] == 0  # among many wrong ones: not kept, not counted (was 1)


def test_confidence_grows_with_the_error(room):
    exact, gt = room
    conf, err = exact.frame.confidence, np.abs(exact.depth - gt)
    m = gt > 0
    bins = np.quantile(conf[m], np.linspace(0, 1, 6))
    which = np.clip(np.searchsorted(bins, conf[m], side="right") - 1, 0, 4)
    mean_err = [err[m][which == b].mean() for b in range(5)]
    assert all(a <= b for a, b in zip(mean_err, mean_err[1:], strict=False))  # monotone over the quintiles
    assert mean_err[-1] > 5 * mean_err[0]
    assert np.all(conf >= 0) and conf.dtype == np.float32 and conf.shape == exact.depth.shape


def test_a_sample_inside_a_nearer_lattice_is_hidden_but_not_one_beside_it():
    # a LiDAR-dense lattice: a near box (2 m) in front of a far wall (8 m); one wall point bleeds into the box
    rows, cols = np.mgrid[0:40:2, 0:60:2]
    depth = np.where((cols >= 20) & (cols < 40), 2.0, 8.0).astype(np.float64)
    rows, cols, depth = rows.ravel(), cols.ravel(), depth.ravel()
    bleed = np.flatnonzero((rows == 20) & (cols == 30))
    depth[bleed] = 8.0
    hidden = occluded_samples(rows, cols, depth)
    assert hidden[bleed].all() and hidden.sum() == 1                # wall samples beside the box are kept
    # the same scene sampled sparsely (spacing over 4 px) proves nothing: nobody is hidden
    sparse = (rows % 8 == 0) & (cols % 8 == 0)
    sparse[bleed] = True
    assert not occluded_samples(rows[sparse] * 3, cols[sparse] * 3, depth[sparse]).any()


def test_prior_weights_multiply_in_and_few_samples_are_all_trusted():
    rgb = np.full((30, 40, 3), 128, np.uint8)
    sp = np.zeros((30, 40), np.float32)
    sp[2::6, 3::6] = 2.0
    prior = np.ones_like(sp)
    prior[2, 3] = 0.0
    rel = sample_reliability(rgb, sp, prior=prior)
    assert rel.weight[(rel.rows == 2) & (rel.cols == 3)][0] == 0.0 and rel.rejected == 1
    few = np.zeros_like(sp)
    few[5, 5], few[20, 30], few[10, 12] = 1.0, 9.0, 3.0
    assert sample_reliability(rgb, few).rejected == 0


def test_fewer_than_eight_samples_are_trusted_whatever_their_prior_but_zero():
    """Too few samples to compare: a low prior (a two-view SfM point) alone does not reject; prior 0 does."""
    rgb = np.full((30, 40, 3), 90, np.uint8)
    sp = np.zeros((30, 40), np.float32)
    sp[5, 5], sp[20, 30], sp[12, 18] = 2.0, 2.4, 2.2
    prior = np.zeros((30, 40), np.float32)
    prior[5, 5], prior[20, 30], prior[12, 18] = 0.1, 0.06, 0.0
    rel = sample_reliability(rgb, sp, prior=prior)
    trusted = dict(zip(zip(rel.rows.tolist(), rel.cols.tolist(), strict=True), rel.trusted.tolist(), strict=True))
    assert trusted == {(5, 5): True, (12, 18): False, (20, 30): True}


@pytest.mark.parametrize("shape", [(24, 32), (48, 64), (120, 160), (240, 320)])
@pytest.mark.parametrize("ratio", [25.0, 125.0])
@pytest.mark.parametrize("space", ["z", "inverse"])
def test_exact_samples_on_a_steep_depth_ramp_are_all_trusted(shape, ratio, space):
    """A surface receding ×25 or ×125 across the frame, z linear in u or a plane (1/z linear in v, a floor):
    the slope-damped leave-one-out fit in z predicts the near samples too deep (their neighbours lie on
    the deep side) and cannot follow 1/z's curvature. Before, 3-26 of 60-200 exact samples were rejected."""
    h, w = shape
    if space == "z":
        z = np.tile(0.1 * (1.0 + (ratio - 1.0) * np.arange(w) / (w - 1)), (h, 1))
    else:
        z = np.tile((0.5 / (1.0 + (ratio - 1.0) * np.arange(h) / (h - 1)))[:, None], (1, w))
    sp = np.zeros(shape, np.float32)
    pick = np.random.default_rng(0).choice(h * w, 60 if h < 100 else 200, replace=False)
    sp.flat[pick] = z.flat[pick]
    rel = sample_reliability(np.full((h, w, 3), 128, np.uint8), sp)
    assert rel.rejected == 0


def test_a_wrong_sample_on_a_steep_ramp_is_still_rejected():
    h, w = 48, 64
    z = np.tile(0.1 * (1.0 + 24.0 * np.arange(w) / (w - 1)), (h, 1))
    sp = np.zeros((h, w), np.float32)
    sp[3::6, 2::6] = z[3::6, 2::6]
    sp[27, 32] *= 1.6                                          # one mismatch in the middle of the ramp
    rel = sample_reliability(np.full((h, w, 3), 128, np.uint8), sp)
    assert rel.rejected == 1
    assert not rel.trusted[(rel.rows == 27) & (rel.cols == 32)].any()


def _wall_with_a_far_window(seed: int, spread: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 96×128 grey wall at 2-2.5 m sampled every 8 px with Laplace-tailed relative error `spread` (real
    sensor depth has heavier tails than a Gaussian), and a blue window 9.5 m away, its own segment, that
    holds one exact sample at (16, 28): (rgb, sparse, labels)."""
    rng = np.random.default_rng(seed)
    h, w = 96, 128
    rgb = np.full((h, w, 3), 140, np.uint8)
    rgb[10:24, 20:38] = (60, 90, 200)
    labels = np.zeros((h, w), np.int32)
    labels[10:24, 20:38] = 1
    depth = np.full((h, w), 2.0) + np.linspace(0.0, 0.5, w)[None]
    ys, xs = (a.ravel() for a in np.mgrid[3:h:8, 3:w:8])
    on_wall = labels[ys, xs] == 0
    ys, xs = ys[on_wall], xs[on_wall]
    sp = np.zeros((h, w), np.float32)
    sp[ys, xs] = depth[ys, xs] * (1.0 + rng.laplace(0.0, spread, ys.size))
    sp[16, 28] = 9.5
    return rgb, sp, labels


@pytest.mark.parametrize("seed", range(5))
def test_the_only_sample_of_a_far_window_is_kept_beside_heavy_tailed_sensor_error(seed):
    """The lone-sample rule's prior is the share of the *other* samples rejected. It was the mixture's ε
    (the mean doubt, 4-6 % here with 2-5 samples rejected), and the window's one sample, 9.5 m among
    2 m samples, was dropped on 3 of these 5 draws (on a real NYU raw-depth frame that cost 45 % MAE)."""
    rgb, sp, labels = _wall_with_a_far_window(seed, 0.05)
    rel = sample_reliability(rgb, sp, labels=labels)
    assert rel.trusted[(rel.rows == 16) & (rel.cols == 28)].all()


def test_the_lone_prior_is_the_share_of_the_other_samples_rejected():
    from depthkit.robust import OUTLIER_SHARE_RANGE, lone_prior_share

    w = np.r_[np.full(97, 0.9), 0.2, 0.3, 0.1]
    lone = np.zeros(100, bool)
    lone[-1] = True
    live = np.ones(100, bool)
    assert lone_prior_share(w, lone, live, 0.5) == pytest.approx(2 / 99)       # the lone one does not vote
    assert lone_prior_share(np.full(100, 0.99), lone, live, 0.5) == OUTLIER_SHARE_RANGE[0]
    live[:] = False
    live[-1] = True
    assert lone_prior_share(w, lone, live, 0.25) == 0.25                    # no other live sample


def _wall_with_a_box(outliers: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A uniform grey 96×128 image; 200 exact samples of a wall at 3 m with a 1.5 m box the colour does not show
    (`outliers` False), or of the wall alone with 10 % of them scattered ×0.5 / ×1.6 (`outliers` True)."""
    rng = np.random.default_rng(0)
    rgb = np.full((96, 128, 3), 128, np.uint8)
    gt = np.full((96, 128), 3.0, np.float32)
    if not outliers:
        gt[30:60, 40:80] = 1.5
    sp = np.zeros_like(gt)
    idx = rng.choice(gt.size, 200, replace=False)
    sp.flat[idx] = gt.flat[idx]
    if outliers:
        bad = idx[:20]
        sp.flat[bad] *= np.where(np.arange(20) % 2 == 0, 0.5, 1.6).astype(np.float32)
    return rgb, sp, gt


def test_rejected_samples_that_agree_with_each_other_are_named_in_one_warning(caplog):
    """A box the image does not set apart is rejected as a whole (its samples disagree with the wall around them);
    that was silent (fewer than half rejected). One warning names the group; scattered outliers never form one."""
    from depthkit.frame import Frame
    from depthkit.robust import GROUP_MIN, agreeing_group, frame_reliability

    rgb, sp, gt = _wall_with_a_box(outliers=False)
    frame = Frame(rgb=rgb, sparse=sp, intrinsics=depthkit.Intrinsics(100.0, 100.0, 63.5, 47.5, 128, 96), name="box")
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        rel = frame_reliability(frame)
    lines = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(lines) == 1 and "rejected sparse samples lie together" in lines[0] and "(1.50 m)" in lines[0], lines
    count = frame.log["samples"]["agreeing_rejected"]
    assert GROUP_MIN <= count <= int(((sp > 0) & (gt < 2)).sum())
    rgb, sp, _ = _wall_with_a_box(outliers=True)
    rel = sample_reliability(rgb, sp)
    assert rel.rejected >= 15 and agreeing_group(rel) is None  # the planted ones, each on its own
