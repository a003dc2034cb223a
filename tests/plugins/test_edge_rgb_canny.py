import numpy as np
import pytest
from stage_frames import make_frame

from depthkit.errors import UsageError
from depthkit.registry import get


def test_finds_a_colour_step_and_nothing_on_flat_images():
    rgb = np.zeros((30, 40, 3), np.uint8)
    rgb[:, 20:] = 200
    f = make_frame(rgb=rgb)
    get("edge", "rgb-canny")()(f)
    cols = np.flatnonzero(f.edges.any(0))
    assert f.edges.sum() >= 25 and cols.min() >= 18 and cols.max() <= 21
    get("edge", "rgb-canny")(relative=False, low=50, high=150)(f)
    assert f.edges[:, 18:22].any(1).all()
    flat = make_frame(rgb=np.full((20, 20, 3), 90, np.uint8))
    get("edge", "rgb-canny")()(flat)
    assert not flat.edges.any()


def test_bad_thresholds():
    with pytest.raises(UsageError, match="must not exceed"):
        get("edge", "rgb-canny")(low=0.9, high=0.5)(make_frame())
    with pytest.raises(UsageError, match="quantiles"):
        get("edge", "rgb-canny")(low=10, high=20)(make_frame())
