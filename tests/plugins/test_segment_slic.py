import numpy as np
from stage_frames import make_frame

from depthkit.registry import get


def test_superpixels_cover_the_image_and_respect_a_colour_edge(rng):
    rgb = np.zeros((40, 60, 3), np.uint8)
    rgb[:, :30] = (230, 30, 30)
    rgb[:, 30:] = (30, 30, 230)
    f = make_frame(rgb=rgb)
    get("segment", "slic")(n_segments=12)(f)
    lab = f.labels
    assert lab.min() >= 1 and 4 <= lab.max() <= 30
    assert np.array_equal(np.unique(lab), np.arange(1, lab.max() + 1))
    left, right = set(np.unique(lab[:, :28])), set(np.unique(lab[:, 32:]))
    assert not (left & right)


def test_uniform_image_works():
    f = make_frame(rgb=np.full((20, 20, 3), 7, np.uint8))
    get("segment", "slic")(n_segments=4)(f)
    assert f.labels.min() >= 1
