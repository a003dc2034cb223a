import numpy as np
import pytest

from depthkit.errors import DataError
from depthkit.propagation import barrier_steps, geodesic_filter, guided_plane_fit, recursive_sum


def test_recursive_sum_matches_brute_force(rng):
    x = rng.normal(size=(3, 7, 2))
    decay = rng.uniform(0.2, 0.9, size=(3, 6))
    out = recursive_sum(x, decay, axis=1)
    for r in range(3):
        for i in range(7):
            ref = sum(x[r, j] * np.prod(decay[r, min(i, j):max(i, j)]) for j in range(7))
            assert np.allclose(out[r, i], ref)


def test_planes_are_reproduced_without_ridge(rng):
    h, w = 40, 50
    vv, uu = np.mgrid[0:h, 0:w]
    plane = 2.0 + 0.01 * uu - 0.015 * vv
    sp = np.zeros((h, w), np.float32)
    idx = rng.choice(h * w, 30, replace=False)
    sp.flat[idx] = plane.flat[idx]
    rgb = rng.integers(0, 255, size=(h, w, 3), dtype=np.uint8)   # texture must not matter for a plane
    d = guided_plane_fit(rgb, sp, ridge=0.0, clamp=False, exact=False)
    assert np.abs(d - plane).max() < 1e-3


def test_colour_edge_keeps_two_depths_apart():
    h, w = 30, 60
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:, 30:] = 220
    rgb[:, :30] = 30
    sp = np.zeros((h, w), np.float32)
    sp[5::10, 5:26:10] = 1.0      # near object on the dark side
    sp[5::10, 35:56:10] = 4.0     # far wall on the bright side
    d = guided_plane_fit(rgb, sp)
    assert np.abs(d[:, :29] - 1.0).max() < 0.05
    assert np.abs(d[:, 31:] - 4.0).max() < 0.05


def test_label_barrier_separates_identical_colours():
    h, w = 30, 60
    rgb = np.full((h, w, 3), 128, np.uint8)
    labels = np.ones((h, w), np.int32)
    labels[:, 30:] = 2
    sp = np.zeros((h, w), np.float32)
    sp[5::10, 5:26:10] = 1.0
    sp[5::10, 35:56:10] = 4.0
    no_bar = guided_plane_fit(rgb, sp, ridge=1.0)
    bar = guided_plane_fit(rgb, sp, ridge=1.0, labels=labels, barrier=5.0)
    def err(d):
        return np.abs(d[:, 27:29] - 1.0).mean() + np.abs(d[:, 31:33] - 4.0).mean()

    assert err(bar) < 0.5 * err(no_bar)


def test_uniform_image_single_sample_and_exactness():
    rgb = np.zeros((10, 12, 3), np.uint8)       # no colour steps at all
    sp = np.zeros((10, 12), np.float32)
    sp[4, 5] = 2.5
    assert np.allclose(guided_plane_fit(rgb, sp), 2.5)
    sp[8, 1], sp[1, 10] = 1.0, 3.0
    d = guided_plane_fit(rgb, sp)
    assert np.allclose(d[sp > 0], sp[sp > 0], atol=1e-5)
    assert d.min() >= 1.0 and d.max() <= 3.0


def test_no_samples_is_a_data_error():
    with pytest.raises(DataError):
        guided_plane_fit(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4)))


def test_barrier_steps_shapes():
    lab = np.array([[1, 1, 2], [1, 1, 2]])
    bh, bv = barrier_steps(labels=lab)
    assert bh.tolist() == [[0, 1], [0, 1]] and bv.tolist() == [[0, 0, 0]]
    assert barrier_steps() is None
    x = np.ones((2, 3, 1))
    assert geodesic_filter(x, bh, bv, sigma_s=5.0).shape == (2, 3, 1)


def test_cross_validated_ridge_keeps_steep_planes(rng):
    from depthkit.propagation import RIDGE_CANDIDATES, choose_ridge  # noqa: F401

    h, w = 60, 80
    vv, uu = np.mgrid[0:h, 0:w]
    steep = 1.0 + 0.08 * vv          # a floor seen at a grazing angle: 1 m .. 5.7 m
    sp = np.zeros((h, w), np.float32)
    idx = rng.choice(h * w, 60, replace=False)
    sp.flat[idx] = steep.flat[idx]
    info: dict = {}
    d = guided_plane_fit(np.zeros((h, w, 3), np.uint8), sp, info=info)
    assert info["ridge"] == 0.0
    assert np.abs(d - steep)[5:-5, 5:-5].max() < 0.05
    damped = guided_plane_fit(np.zeros((h, w, 3), np.uint8), sp, ridge=0.2, exact=False, clamp=False)
    assert np.abs(damped - steep).mean() > np.abs(d - steep).mean()


def _two_planes(rng, n: int = 400):
    """A 60×80 two-segment frame (a tilted floor below a wall): rgb, labels, depth, sample rows/cols."""
    h, w = 60, 80
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    depth = np.where(vv < 30, 4.0 + 0.01 * uu, 1.5 + 0.05 * (60 - vv))
    labels = np.where(vv < 30, 1, 2).astype(np.int32)
    rgb = np.where(labels[..., None] == 1, 180, 60).astype(np.uint8).repeat(3, -1)
    idx = rng.choice(h * w, n, replace=False)
    return rgb, labels, depth, idx


def test_noisy_samples_choose_a_smoother_kernel_exact_ones_keep_theirs():
    rng = np.random.default_rng(3)
    rgb, labels, depth, idx = _two_planes(rng)
    exact = np.zeros(depth.shape, np.float32)
    exact.flat[idx] = depth.flat[idx]
    info_plain: dict = {}
    info_smooth: dict = {}
    plain = guided_plane_fit(rgb, exact, labels=labels, shrink=True, info=info_plain)
    smooth = guided_plane_fit(rgb, exact, labels=labels, shrink=True, smooth=True, info=info_smooth)
    assert info_smooth["smoothing"] == 0 and np.array_equal(plain, smooth)   # exact input: nothing changes
    noisy = exact.copy()
    noisy.flat[idx] *= (1.0 + 0.1 * rng.standard_normal(idx.size)).astype(np.float32)
    info_plain, info_smooth = {}, {}
    plain = guided_plane_fit(rgb, noisy, labels=labels, shrink=True, info=info_plain)
    smooth = guided_plane_fit(rgb, noisy, labels=labels, shrink=True, smooth=True, info=info_smooth)
    assert info_plain["shrink"] < 1.0 and info_smooth["smoothing"] > 0
    err_plain, err_smooth = np.abs(plain - depth).mean(), np.abs(smooth - depth).mean()
    raw = np.abs(noisy.flat[idx] - depth.flat[idx]).mean()
    assert err_smooth < 0.8 * err_plain and err_smooth < 0.5 * raw


def _ground_plane(h: int = 60, w: int = 120, f: float = 100.0, height: float = 1.5):
    """Depth (H×W metres) of a camera-height-`height` ground plane below a horizon at row 0: z = f·h / (v + 3).

    A scene plane is linear in 1/z across the image, not in z: far rows are strongly convex in z.
    """
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    return f * height / (vv + 3.0)


def test_inverse_depth_cross_validation_sees_perspective():
    from depthkit.propagation import GeodesicKernel, correction_errors

    rng = np.random.default_rng(5)
    depth = _ground_plane()
    idx = rng.choice(depth.size, 900, replace=False)
    rows, cols = np.unravel_index(idx, depth.shape)
    z = depth[rows, cols]
    kernel = GeodesicKernel.for_image(np.zeros(depth.shape + (3,), np.uint8), depth.shape, idx.size)
    in_depth = correction_errors(kernel, rows, cols, z, np.ones(z.size), 0.0)
    inverse = correction_errors(kernel, rows, cols, z, np.ones(z.size), 0.0, inverse=True)
    assert in_depth.shape == inverse.shape == (z.size, 11)
    # a plane in 1/z is reproduced exactly by an inverse-depth plane fit: held-out errors (metres) vanish
    assert inverse.mean(0).min() < 1e-4 < 0.01 * in_depth.mean(0).min()   # float32 filtering: ~1e-6 relative


def test_cross_validation_errors_are_in_sample_order_and_repeats_average_the_splits():
    from depthkit.propagation import GeodesicKernel, correction_errors

    rng = np.random.default_rng(7)
    h, w = 40, 60
    rows, cols = rng.integers(0, h, 120), rng.integers(0, w, 120)
    keep = np.unique(rows * w + cols, return_index=True)[1]
    rows, cols = rows[keep], cols[keep]
    z = 2.0 + 0.01 * cols + 0.02 * rows                              # one plane, fitted exactly by every fit
    bad = 17
    z[bad] *= 1.6                                                     # one wrong sample
    kernel = GeodesicKernel.for_image(np.zeros((h, w, 3), np.uint8), (h, w), z.size)
    splits = [correction_errors(kernel, rows, cols, z, np.ones(z.size), 0.0, seed=k) for k in range(3)]
    for e in splits:   # row i is sample i's error, whichever half it fell in
        assert int(np.argmax(e[:, 0])) == bad
    np.testing.assert_allclose(correction_errors(kernel, rows, cols, z, np.ones(z.size), 0.0, repeats=3),
                               np.mean(splits, 0))
    assert not np.allclose(splits[0], splits[1])                      # the seeds split differently


def test_adapt_takes_inverse_depth_on_a_perspective_plane_and_stays_exact():
    rng = np.random.default_rng(6)
    depth = _ground_plane()
    sp = np.zeros(depth.shape, np.float32)
    idx = rng.choice(depth.size, 900, replace=False)
    sp.flat[idx] = depth.flat[idx]
    rgb = np.full(depth.shape + (3,), 90, np.uint8)
    info_plain: dict = {}
    info_adapt: dict = {}
    plain = guided_plane_fit(rgb, sp, shrink=True, smooth=True, info=info_plain)
    adapted = guided_plane_fit(rgb, sp, shrink=True, smooth=True, adapt=True, edge_fill=0.5, info=info_adapt,
                               spread=True)
    assert not info_plain["inverse"] and info_adapt["inverse"]
    assert np.abs(adapted - depth).mean() < 0.2 * np.abs(plain - depth).mean()
    assert np.allclose(adapted.flat[idx], sp.flat[idx], rtol=1e-4)        # still through every sample
    assert info_adapt["plane_spread"].shape == depth.shape and np.isfinite(info_adapt["plane_spread"]).all()


def test_adapt_keeps_the_default_fit_on_sparse_indoor_like_input():
    rng = np.random.default_rng(3)
    rgb, labels, depth, idx = _two_planes(rng, n=120)
    sp = np.zeros(depth.shape, np.float32)
    sp.flat[idx] = depth.flat[idx]
    info: dict = {}
    guided_plane_fit(rgb, sp, labels=labels, shrink=True, smooth=True, adapt=True, info=info)
    # depth planes are exact here (planes in z across the image): no alternative beats them by a standard error
    assert not info["inverse"] and info["smoothing"] == 0


def test_edge_fill_keeps_residuals_on_their_side_of_a_segment_edge():
    rng = np.random.default_rng(4)
    rgb, labels, depth, idx = _two_planes(rng, n=300)
    bumpy = depth + np.where(labels == 1, 0.3 * np.sin(np.arange(depth.shape[1]) / 4.0)[None, :], 0.0)
    sp = np.zeros(depth.shape, np.float32)
    sp.flat[idx] = bumpy.flat[idx]
    linear = guided_plane_fit(rgb, sp, labels=labels, shrink=True)
    edge = guided_plane_fit(rgb, sp, labels=labels, shrink=True, edge_fill=0.5)
    assert np.allclose(edge.flat[idx], sp.flat[idx], atol=1e-4)
    floor = labels == 2
    assert np.abs(edge - bumpy)[floor].mean() <= np.abs(linear - bumpy)[floor].mean()


def test_scaled_kernel_equals_the_rebuilt_one(rng):
    from depthkit.propagation import GeodesicKernel

    rgb = rng.integers(0, 255, size=(30, 40, 3), dtype=np.uint8)
    labels = (np.arange(40)[None, :] // 10).repeat(30, 0)
    built = GeodesicKernel.for_image(rgb, (30, 40), 50, spacing=0.5, labels=labels)
    scaled = GeodesicKernel.for_image(rgb, (30, 40), 50, labels=labels).scaled(0.5)
    assert scaled.sigma_s == pytest.approx(built.sigma_s)
    assert np.array_equal(scaled.step_h, built.step_h) and np.allclose(scaled.uu, built.uu)
    x = rng.normal(size=(30, 40, 2)).astype(np.float32)
    assert np.allclose(scaled.filter(x), built.filter(x), atol=1e-5)


def test_weighted_mean_fill_is_a_kernel_mean_that_stays_inside_its_segment():
    from depthkit.propagation import GeodesicKernel, weighted_mean_fill

    labels = np.where(np.arange(40)[None, :] < 20, 1, 2).repeat(30, 0)
    kernel = GeodesicKernel.for_image(np.zeros((30, 40, 3), np.uint8), (30, 40), 4, labels=labels, barrier=20.0)
    rows, cols = np.array([10, 20, 10, 20]), np.array([5, 12, 28, 35])
    out = weighted_mean_fill(kernel, rows, cols, np.array([1.0, 1.0, 3.0, 3.0]), np.ones(4))
    assert out.shape == (30, 40)
    assert np.allclose(out[:, :18], 1.0, atol=0.05) and np.allclose(out[:, 22:], 3.0, atol=0.05)
