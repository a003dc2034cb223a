"""Valid but extreme inputs: each test is a case that once gave a wrong result or failed on good input.

Tiny, long-thin and tall images, label ids beyond what a 16-bit PNG holds, very few samples.
Every test runs in-process on small arrays (the file takes a few CPU-seconds).
"""
from __future__ import annotations

import logging

import numpy as np
import pytest

import depthkit
from depthkit.metrics import compute_metrics


def _strip(w: int, h: int, n: int = 20, seed: int = 0):
    """A plane along a long strip (depth 1..3 m along its length), flat grey, `n` exact samples."""
    yy, xx = np.mgrid[0:h, 0:w]
    t = (xx if w >= h else yy) / (max(w, h) - 1)
    gt = (1.0 + 2.0 * t).astype(np.float32)
    idx = np.random.default_rng(seed).choice(w * h, n, replace=False)
    sparse = np.zeros((h, w), np.float32)
    sparse.flat[idx] = gt.flat[idx]
    return np.full((h, w, 3), 128, np.uint8), sparse, gt


def test_a_prior_on_a_tall_image_gets_a_valid_placeholder_camera():
    # compute_prior's stand-in camera had f = width: 1 px on a 1x1500 image, below Intrinsics' floor of
    # 1/1000 of the longer side, so predict.ednet (prior-fed) died with "focal length fx=1 px is outside the
    # sane range 1.5..1.5e+06" on a frame whose own camera was fine
    from depthkit.models.prior import build_prior, compute_prior

    rgb, sparse, gt = _strip(1, 1500, n=15)
    prior = compute_prior(build_prior([{"stage": "predict", "plugin": "linear", "params": {}}]), rgb, sparse)
    assert prior.shape == (1500, 1) and np.all(np.isfinite(prior)) and prior.min() > 0
    assert compute_metrics(prior, gt)["mae"] < 0.1  # a nearest-sample fill along the column


def test_kernel_spacing_on_a_strip_follows_the_strip():
    from depthkit.propagation import GeodesicKernel

    rgb = np.full((3, 4000, 3), 128, np.uint8)
    # 20 samples on 4000x3 lie ~200 px apart along the strip; sqrt(H*W/N) = 24.5 px left them without neighbours
    assert GeodesicKernel.for_image(rgb, (3, 4000), 20).sigma_s == pytest.approx(200.0)
    assert GeodesicKernel.for_image(rgb.transpose(1, 0, 2), (4000, 3), 20).sigma_s == pytest.approx(200.0)
    # ordinary frames keep sqrt(H*W/N) exactly (the benchmarks' kernel)
    grey = np.full((228, 304, 3), 128, np.uint8)
    assert GeodesicKernel.for_image(grey, (228, 304), 200).sigma_s == np.sqrt(228 * 304 / 200)


@pytest.mark.parametrize("size", [(4000, 3), (3, 4000)])
def test_a_long_strip_is_completed_as_well_as_its_samples_allow(size):
    w, h = size
    rgb, sparse, gt = _strip(w, h)
    result = depthkit.complete(rgb, sparse, {"fx": 3600.0, "fy": 3600.0, "cx": w / 2, "cy": h / 2}, "nyu", gt=gt)
    assert result.frame.log["samples"]["rejected"] == 0
    mae = compute_metrics(result.depth, gt)["mae"]
    assert mae < 0.01, mae  # was 0.021 (4000x3) and 0.013 (3x4000) with the 2-D spacing; linear: 0.008 / 0.005
    assert np.all(np.isfinite(result.depth)) and result.depth.min() >= 1.0 - 1e-6 and result.depth.max() <= 3.0 + 1e-6


def test_label_ids_above_65535_survive_the_output_folder(tmp_path, caplog):
    from depthkit.io.images import read_labels
    from depthkit.io.outputs import write_outputs

    rgb, sparse, _ = _strip(48, 32, n=60)
    labels = np.ones((32, 48), np.int32)
    labels[8:20, 10:30] = 70000
    labels[:6, :6] = 80000
    result = depthkit.complete(rgb, sparse, {"fx": 40.0, "fy": 40.0, "cx": 24.0, "cy": 16.0}, "room", labels=labels)
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        write_outputs(result.frame, tmp_path / "out", kind="run", config={})
    out = tmp_path / "out"
    # a uint16 PNG clipped both to 65535: one object in labels.png and in a rerun, three PLYs beside it
    assert not (out / "labels.png").exists() and not (out / "gt_labels.png").exists()
    for name in ("labels.npy", "gt_labels.npy"):
        assert set(np.unique(read_labels(out / name)).tolist()) == {1, 70000, 80000}
    assert caplog.text.count("above 65535") == 2
    assert "labels: gt_labels.npy" in (out / "pipeline.yaml").read_text()
    assert {p.name.split("_")[1].split(".")[0] for p in (out / "objects").glob("*.ply")} == {"1", "70000", "80000"}


def test_label_ids_up_to_65535_stay_a_png(tmp_path):
    from depthkit.io.images import read_labels, write_labels

    labels = np.array([[0, 1], [65535, 7]], np.int32)
    path = write_labels(tmp_path, "labels", labels)
    assert path.name == "labels.png" and np.array_equal(read_labels(path), labels)


def test_a_label_npy_is_checked_like_a_label_png(tmp_path):
    from depthkit.errors import DataError
    from depthkit.io.images import read_labels

    np.save(tmp_path / "f.npy", np.ones((2, 2), np.float32))
    np.save(tmp_path / "neg.npy", -np.ones((2, 2), np.int32))
    with pytest.raises(DataError, match="integer ids"):
        read_labels(tmp_path / "f.npy")
    with pytest.raises(DataError, match="≥ 0"):
        read_labels(tmp_path / "neg.npy")


def test_sub_pixel_points_on_either_image_border_are_inside():
    from depthkit.errors import DataError
    from depthkit.io.points import points_to_sparse

    # the image spans -0.5..W-0.5; u = -0.5 was kept (pixel 0) but u = W-0.5 refused as outside (rint: W)
    pts = np.array([[-0.5, 0, 1.0], [5.5, 0, 2.0], [-0.49, 3.5, 3.0], [5.49, 3.49, 4.0], [2, -0.5, 5.0]])
    m = points_to_sparse(pts, (4, 6))
    assert (m[0, 0], m[0, 5], m[3, 0], m[3, 5], m[0, 2]) == (1.0, 2.0, 3.0, 4.0, 5.0)
    for bad in ([6.0, 0, 1.0], [-0.51, 0, 1.0], [0, 3.51, 1.0]):
        with pytest.raises(DataError, match="lies outside the 6x4 image"):
            points_to_sparse(np.array([bad]), (4, 6))


def test_dense_samples_triangulate_each_cross_validation_half_once():
    # every pixel a sample (320x240): choose_fit's 7 candidates each re-triangulated both halves of 38,400
    # samples (16 Delaunay builds, 35 of the frame's 42 s); now the halves are triangulated once, same numbers
    from depthkit.interpolation import linear_fill_at
    from depthkit.propagation import GeodesicKernel, correction_errors

    rng = np.random.default_rng(0)
    h, w = 24, 32
    rows, cols = (a.ravel() for a in np.mgrid[0:h, 0:w])
    depth = 1.0 + 0.01 * cols + 0.02 * rows + 0.001 * rng.random(rows.size)
    kernel = GeodesicKernel.for_image(np.full((h, w, 3), 128, np.uint8), (h, w), rows.size)
    tris: dict = {}
    weight = np.ones(rows.size)
    for inverse in (False, True):
        plain = correction_errors(kernel, rows, cols, depth, weight, 0.05, inverse=inverse)
        shared = correction_errors(kernel, rows, cols, depth, weight, 0.05, inverse=inverse, triangulations=tris)
        assert np.array_equal(plain, shared)
    assert len(tris) == 2
    u, v = cols[::3], rows[::3]
    assert np.array_equal(linear_fill_at(u, v, depth[::3], cols, rows),
                          linear_fill_at(u, v, depth[::3], cols, rows, {}))


def test_conflicting_points_on_one_pixel_are_averaged_and_the_warning_says_how_far_apart(caplog):
    from depthkit.io.points import points_to_sparse

    pts = np.array([[3, 1, 3.878], [3.2, 0.9, 1.0], [0, 0, 2.0], [0.1, 0, 2.02]])
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        m = points_to_sparse(pts, (2, 5), "s.csv")
    assert m[1, 3] == pytest.approx(2.439) and m[0, 0] == pytest.approx(2.01)  # averaged, as before
    assert caplog.text.count("fell on a pixel") == 1
    assert "the widest, 1 .. 3.878 m at (u=3, v=1), became 2.439 m" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        points_to_sparse(pts[2:], (2, 5), "s.csv")  # 2 % apart: noise, not a conflict
    assert "fell on a pixel" in caplog.text and "widest" not in caplog.text
