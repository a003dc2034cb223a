import numpy as np
from stage_frames import make_frame, two_halves

from depthkit.registry import get


def test_boundary_is_exact_and_grows_with_width():
    labels, _, _ = two_halves((10, 20))
    f = make_frame((10, 20), labels=labels)
    get("edge", "boundary")()(f)
    assert np.flatnonzero(f.edges.any(0)).tolist() == [9, 10]
    get("edge", "boundary")(width=3)(f)
    assert np.flatnonzero(f.edges.any(0)).tolist() == [7, 8, 9, 10, 11, 12]
    assert f.edges.all(0)[7:13].all()


def test_single_label_has_no_boundary():
    f = make_frame((8, 8), labels=np.ones((8, 8), np.int32))
    get("edge", "boundary")()(f)
    assert not f.edges.any()
