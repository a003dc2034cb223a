"""depthkit.kernels: the numpy twins and the compiled loops give the same bits, and both match plain references."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from depthkit import kernels
from depthkit import kernels_numba as compiled


def idw_reference(pu, pv, logr, h, w, k, min_dist=0.5):
    """Brute force: every pixel's k nearest points (ties: lower index first), weights 1/max(d, min_dist)^2."""
    gv, gu = np.mgrid[0:h, 0:w]
    d2 = (gu.ravel()[:, None] - pu[None]) ** 2 + (gv.ravel()[:, None] - pv[None]) ** 2
    order = np.lexsort((np.broadcast_to(np.arange(len(pu)), d2.shape), d2), axis=1)[:, :k]
    dk = np.take_along_axis(d2, order, 1)
    wgt = 1.0 / np.maximum(dk, min_dist ** 2)
    return np.exp((wgt * logr[order]).sum(1) / wgt.sum(1)).reshape(h, w)


def idw_points(rng, h, w, n, kind):
    """n points on an h×w frame: distinct pixels, anywhere (also outside), or a coarse lattice with repeats (ties)."""
    if kind == "pixels":  # many equal distances: the lower index wins
        idx = rng.choice(h * w, n, replace=False)
        return (idx % w).astype(float), (idx // w).astype(float)
    if kind == "float":
        return rng.uniform(-3, w + 3, n), rng.uniform(-3, h + 3, n)
    return rng.integers(0, 5, n).astype(float) * 3, rng.integers(0, 4, n).astype(float) * 3  # repeated points


@pytest.mark.parametrize("h, w, n, k, kind",
                         [(23, 31, 40, 8, "pixels"), (23, 31, 40, 8, "float"), (17, 9, 5, 5, "pixels"),
                          (40, 12, 1, 1, "float"), (30, 30, 300, 8, "pixels"),
                          (20, 25, 30, 8, "lattice"), (1, 1, 1, 1, "pixels")])
def test_idw_log_field_is_the_exact_k_nearest_weighted_mean(h, w, n, k, kind):
    rng = np.random.default_rng(n + k)
    pu, pv = idw_points(rng, h, w, n, kind)
    logr = rng.normal(0, 0.1, n)
    ref = idw_reference(pu, pv, logr, h, w, k)
    got = whole_field(pu, pv, logr, h, w, k)
    assert np.allclose(got, ref, rtol=1e-12, atol=0)  # the reference sums pairwise: not the same bits
    assert np.array_equal(kernels.idw_log_field_numpy(pu, pv, logr, h, w, k, 0.5), got)


def random_field(rng, trial: int, side: int, points: int, neighbours: int):
    """(h, w, k, pu, pv, logr) of a random frame of up to `side` pixels a side and `points` points, kinds in turn."""
    h, w = (int(a) for a in rng.integers(1, side, 2))
    n = int(min(rng.integers(1, points), h * w))
    k = int(rng.integers(1, min(n, neighbours) + 1))
    pu, pv = idw_points(rng, h, w, n, ("pixels", "float", "lattice")[trial % 3])
    return h, w, k, pu, pv, rng.normal(0, 0.3, n)


def whole_field(pu, pv, logr, h, w, k):
    """The compiled kernel over every pixel (an all-True mask)."""
    return compiled.idw_log_field(pu, pv, logr, h, w, k, 0.5, np.ones((h, w), bool))


def test_idw_log_field_twins_agree_bit_for_bit_on_random_frames():
    rng = np.random.default_rng(7)
    for trial in range(40):
        h, w, k, pu, pv, logr = random_field(rng, trial, 50, 150, 12)
        logr[rng.random(logr.size) < 0.1] = 0.0  # exact ratios of 1
        a = whole_field(pu, pv, logr, h, w, k)
        b = kernels.idw_log_field_numpy(pu, pv, logr, h, w, k, 0.5)
        assert np.array_equal(a, b), (trial, h, w, logr.size, k)


def test_idw_log_field_twins_agree_on_a_sample_sized_frame():
    """320×240 with 300 samples on pixels (the shipped room's size): many boundary ties, one re-query round."""
    rng = np.random.default_rng(3)
    pu, pv = idw_points(rng, 240, 320, 300, "pixels")
    logr = rng.normal(0, 0.1, 300)
    assert np.array_equal(kernels.idw_log_field_numpy(pu, pv, logr, 240, 320, 8, 0.5),
                          whole_field(pu, pv, logr, 240, 320, 8))


def test_idw_log_field_on_a_mask_gives_the_whole_fields_bits_there():
    rng = np.random.default_rng(11)
    for trial in range(12):
        h, w, k, pu, pv, logr = random_field(rng, trial, 60, 120, 9)
        mask = rng.random((h, w)) < (0.02, 0.3, 0.9)[trial % 3]
        whole = whole_field(pu, pv, logr, h, w, k)
        for part in (compiled.idw_log_field(pu, pv, logr, h, w, k, 0.5, mask),
                     kernels.idw_log_field_numpy(pu, pv, logr, h, w, k, 0.5, mask)):
            assert np.array_equal(part[mask], whole[mask]), trial
            assert np.isnan(part[~mask]).all()


def _stacked_lines(x, decay, axis):
    """The reference: both directions side by side as lines, y[i] += d[i-1]·y[i-1], then causal + anti-causal − x."""
    if axis == 1:
        x, decay = x.transpose(1, 0, 2), decay.T
    n, m = x.shape[:2]
    y = np.concatenate([x, x[::-1]], axis=1)
    d = np.concatenate([decay, decay[::-1]], axis=1)[..., None]
    for i in range(1, n):
        y[i] += d[i - 1] * y[i - 1]
    out = y[:, :m] + y[::-1, m:]
    out -= x
    return out.transpose(1, 0, 2) if axis == 1 else out


def test_two_sided_sum_twins_match_the_stacked_lines_form_bit_for_bit():
    rng = np.random.default_rng(1)
    for shape, dtype in (((13, 7, 3), np.float32), ((40, 22, 9), np.float32), ((9, 4, 2), np.float64),
                         ((1, 5, 3), np.float32), ((6, 1, 1), np.float64)):
        x = rng.random(shape).astype(dtype)
        for axis in (0, 1):
            dshape = (shape[0] - 1, shape[1]) if axis == 0 else (shape[0], shape[1] - 1)
            d = rng.uniform(0.2, 1.0, dshape).astype(dtype)
            ref = _stacked_lines(x, d, axis)
            assert np.array_equal(compiled.two_sided_sum(x, d, axis), ref), (shape, axis)
            assert np.array_equal(kernels.two_sided_sum_numpy(x, d, axis), ref), (shape, axis)


def test_triangle_components_numbers_like_scipy():
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(2)
    for n, t in ((1, 0), (9, 2), (400, 150), (3000, 2500)):
        tri = rng.integers(0, n, (t, 3)).astype(np.int64)
        rows = np.concatenate([tri[:, 0], tri[:, 1], tri[:, 2]])
        cols = np.concatenate([tri[:, 1], tri[:, 2], tri[:, 0]])
        ref = connected_components(coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n)), directed=False)[1]
        got = compiled.triangle_components(n, tri.reshape(-1, 3))
        assert np.array_equal(got, ref)
        twin = kernels.triangle_components_numpy(n, tri)
        assert twin.dtype == got.dtype and np.array_equal(twin, got)
    assert kernels.triangle_components_numpy(0, np.zeros((0, 3), np.int64)).shape == (0,)


def lattice_reference(pu, pv, pg, qu, qv, qg, radius):
    """Brute force over all points: nearest same-group point within radius, ties to the lower index."""
    out = np.full(qu.size, -1, dtype=np.int64)
    for q in range(qu.size if radius >= 0 else 0):
        d2 = (pu - qu[q]) ** 2 + (pv - qv[q]) ** 2
        ok = np.flatnonzero((pg == qg[q]) & (d2 <= radius * radius))
        if ok.size:
            out[q] = ok[np.lexsort((ok, d2[ok]))[0]]
    return out


def test_nearest_on_lattice_twins_agree_with_brute_force():
    rng = np.random.default_rng(5)
    for trial in range(120):
        w, h = (int(a) for a in rng.integers(1, 30, 2))
        n = int(rng.integers(0, w * h + 1))
        cells = rng.choice(w * h, n, replace=False)
        pu, pv = (cells % w).astype(np.int64), (cells // w).astype(np.int64)
        pg = rng.integers(0, 3, n).astype(np.int64)
        q = int(rng.integers(0, 200))
        qc = rng.integers(0, w * h, q)
        qu, qv, qg = (qc % w).astype(np.int64), (qc // w).astype(np.int64), rng.integers(0, 3, q).astype(np.int64)
        radius = float(rng.choice([0.0, 1.0, 1.5, 2.0, 3.0, 4.2, 5.0, 8.0, 16.0, -1.0]))
        a = compiled.nearest_on_lattice(pu, pv, pg, qu, qv, qg, radius, w, h)
        b = kernels.nearest_on_lattice_numpy(pu, pv, pg, qu, qv, qg, radius, w, h)
        assert np.array_equal(a, b), trial
        assert np.array_equal(b, lattice_reference(pu, pv, pg, qu, qv, qg, radius)), trial


def test_nearest_on_lattice_two_points_on_one_pixel_ask_the_caller_to_fall_back():
    p = np.array([2, 2], dtype=np.int64)
    args = (p, p, np.zeros(2, np.int64), np.array([0, 1], np.int64), np.array([0, 1], np.int64), np.zeros(2, np.int64),
            3.0, 5, 5)
    assert compiled.nearest_on_lattice(*args).tolist() == kernels.nearest_on_lattice_numpy(*args).tolist() == [-2, -2]


def test_choice_of_kernel(monkeypatch):
    monkeypatch.setattr(kernels, "_forced", None)
    big = kernels.COMPILED_PIXELS
    assert kernels.compiled_for(big) and kernels.compiled_for(10)  # this test module has loaded the compiled ones
    kernels.use_compiled(False)
    assert not kernels.compiled_for(big)
    kernels.use_compiled(True)
    assert kernels.compiled_for(10)
    monkeypatch.setattr(kernels, "_unavailable", True)  # numba missing: the twins, whatever was asked
    assert not kernels.compiled_for(big)


def test_a_small_frame_never_imports_numba_and_a_large_one_does():
    code = (
        "import sys, numpy as np\n"
        "from depthkit import kernels\n"
        "rng = np.random.default_rng(0)\n"
        "pu, pv = rng.uniform(0, 99, 50), rng.uniform(0, 79, 50)\n"
        "kernels.idw_log_field(pu, pv, rng.normal(0, .1, 50), 80, 100, 8, 0.5)\n"
        "y = np.ones((80, 200, 3), np.float32); kernels.two_sided_sum(y, np.full((79, 200), .5, np.float32), 0)\n"
        "small = 'numba' in sys.modules\n"
        "kernels.idw_log_field(pu, pv, rng.normal(0, .1, 50), 640, 640, 8, 0.5)\n"
        "print(small, 'numba' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False", "True"]


def test_stable_order_twins_give_numpys_stable_argsort():
    rng = np.random.default_rng(5)
    for _ in range(30):
        n = int(rng.integers(0, 400))
        values = rng.integers(0, int(rng.integers(1, 50)), n) * int(rng.choice([1, 7]))
        ref = np.argsort(values, kind="stable")
        assert np.array_equal(compiled.counting_order(values.astype(np.int64), int(values.max(initial=0)) + 1), ref)
        assert np.array_equal(kernels.stable_order_numpy(values), ref)
        assert np.array_equal(kernels.stable_order(values), ref)
    wide = np.array([5, -3, 2**40, 5])  # negative and huge ids: the numpy sort
    assert np.array_equal(kernels.stable_order(wide), np.argsort(wide, kind="stable"))


def test_a_numba_that_refuses_its_environment_falls_back_to_the_twins() -> None:
    """NUMBA_NUM_THREADS=0 makes `import numba` raise ValueError: one warning, the numpy twins, no internal error."""
    import os

    code = ("import logging, sys; logging.basicConfig(stream=sys.stderr, format='%(message)s')\n"
            "from depthkit import kernels; print(kernels._compiled() is None)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "NUMBA_NUM_THREADS": "0"})
    assert done.returncode == 0 and done.stdout.strip() == "True", done.stderr
    assert "numba cannot be loaded (ValueError: Number of threads specified must be > 0." in done.stderr
