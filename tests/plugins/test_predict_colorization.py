import numpy as np
import pytest
from stage_frames import make_frame

from depthkit.colorization import colorize_fill
from depthkit.errors import DataError
from depthkit.registry import get


def test_depth_stays_on_its_side_of_a_grey_edge():
    rgb = np.zeros((20, 30, 3), np.uint8)
    rgb[:, 15:] = 200
    sp = np.zeros((20, 30), np.float32)
    sp[5, 3], sp[15, 10], sp[4, 20], sp[16, 27] = 1.0, 1.0, 3.0, 3.0
    f = make_frame(rgb=rgb, sparse=sp)
    get("predict", "colorization")()(f)
    assert np.abs(f.depth_pred[:, :14] - 1.0).max() < 0.05
    assert np.abs(f.depth_pred[:, 16:] - 3.0).max() < 0.05


def test_soft_samples_and_uniform_image():
    sp = np.zeros((8, 8), np.float32)
    sp[1, 1], sp[6, 6] = 1.0, 2.0
    d = colorize_fill(np.zeros((8, 8, 3), np.uint8), sp, alpha=1.0)
    assert d.min() >= 1.0 and d.max() <= 2.0 and d[1, 1] < d[6, 6]
    with pytest.raises(DataError):
        colorize_fill(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4)))
