import numpy as np
from stage_frames import make_frame, two_halves

from depthkit.registry import get


def test_samples_do_not_leak_across_objects():
    labels, sparse, depth = two_halves()
    f = make_frame(rgb=np.zeros((30, 60, 3), np.uint8), sparse=sparse, labels=labels)
    get("predict", "per-object")()(f)
    assert np.allclose(f.depth_pred, depth)
    assert f.log["per_object"] == {"objects_filled": 2, "objects_fallback": 0}
    lin = make_frame(rgb=np.zeros((30, 60, 3), np.uint8), sparse=sparse)
    get("predict", "linear")()(lin)
    assert np.abs(lin.depth_pred - depth).max() > 1.0   # plain interpolation blends the two


def test_sample_poor_objects_and_unlabelled_pixels_fall_back():
    labels, sparse, _ = two_halves()
    labels[:, 25:35] = 0              # an unlabelled strip
    labels[0:4, 0:4] = 3              # an object without samples
    for fallback in ("linear", "nearest", "guided"):
        f = make_frame(rgb=np.zeros((30, 60, 3), np.uint8), sparse=sparse, labels=labels)
        get("predict", "per-object")(fallback=fallback, min_samples=3)(f)
        assert f.log["per_object"]["objects_fallback"] == 1
        assert np.isfinite(f.depth_pred).all() and f.depth_pred.min() >= 1.0 - 1e-5
        assert np.allclose(f.depth_pred[10:20, 0:20], 1.0)


def test_nearest_inside_objects(rng):
    labels, sparse, depth = two_halves()
    f = make_frame(rgb=np.zeros((30, 60, 3), np.uint8), sparse=sparse, labels=labels)
    get("predict", "per-object")(method="nearest")(f)
    assert np.allclose(f.depth_pred, depth)
