import numpy as np

from depthkit.camera import Intrinsics
from depthkit.frame import Frame
from depthkit.registry import get


def test_voronoi_fill_matches_brute_force(rng):
    h, w = 30, 40
    sparse = np.zeros((h, w), np.float32)
    idx = rng.choice(h * w, 25, replace=False)
    sparse.flat[idx] = rng.uniform(0.5, 5.0, 25).astype(np.float32)
    f = Frame(rgb=np.zeros((h, w, 3), np.uint8), sparse=sparse, intrinsics=Intrinsics(50.0, 50.0, 20, 15, w, h))
    get("predict", "nearest")(robust=False)(f)  # random depths: every sample kept, whatever it looks like
    v, u = np.divmod(idx, w)
    gv, gu = np.mgrid[0:h, 0:w]
    d2 = (gu[..., None] - u) ** 2 + (gv[..., None] - v) ** 2
    dmin = d2.min(-1)
    # every pixel's value is that of one of its nearest samples
    ok = (d2 == dmin[..., None]) & (np.isclose(sparse.flat[idx], f.depth_pred[..., None]))
    assert ok.any(-1).all()
    assert np.array_equal(f.depth_pred.flat[idx], sparse.flat[idx])


def test_single_sample_fills_everything():
    sparse = np.zeros((5, 6), np.float32)
    sparse[2, 3] = 2.5
    f = Frame(rgb=np.zeros((5, 6, 3), np.uint8), sparse=sparse, intrinsics=Intrinsics(5.0, 5.0, 3, 2, 6, 5))
    get("predict", "nearest")()(f)
    assert np.all(f.depth_pred == np.float32(2.5))
