import numpy as np
from stage_frames import make_frame

from depthkit.registry import get


def test_two_colour_halves_give_two_objects():
    rgb = np.zeros((40, 60, 3), np.uint8)
    rgb[:, 30:] = (200, 40, 40)
    rgb[:, :30] = (20, 180, 60)
    f = make_frame(rgb=rgb)
    get("segment", "felzenszwalb")(scale=100, min_size=50)(f)
    assert f.labels.dtype == np.int32 and f.labels.min() >= 1
    assert len(np.unique(f.labels[:, :26])) == 1 and len(np.unique(f.labels[:, 34:])) == 1
    assert f.labels[0, 0] != f.labels[0, -1]


def test_uniform_image_is_one_object():
    f = make_frame(rgb=np.full((30, 30, 3), 128, np.uint8))
    get("segment", "felzenszwalb")()(f)
    assert np.unique(f.labels).tolist() == [1]
