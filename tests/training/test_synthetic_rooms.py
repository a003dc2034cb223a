"""Randomised synthetic rooms: deterministic, every pixel a surface at a room-like depth, trainable as a dataset."""
from __future__ import annotations

import numpy as np

from depthkit.training.synthetic_rooms import SyntheticRooms


def test_rooms_are_deterministic_and_differ_from_each_other() -> None:
    a, b = SyntheticRooms(3, width=80, height=60), SyntheticRooms(3, width=80, height=60)
    assert np.array_equal(a[1].rgb, b[1].rgb) and np.array_equal(a[1].gt, b[1].gt)
    assert not np.array_equal(a[0].gt, a[1].gt)
    assert SyntheticRooms(1, width=80, height=60, seed=1)[0].gt.tolist() != a[0].gt.tolist()
    assert [s.scene for s in (a[0], a[1], a[2])] == ["room_0000", "room_0001", "room_0002"]


def test_every_pixel_sees_a_surface_inside_the_room() -> None:
    rooms = SyntheticRooms(12, width=80, height=60)
    for i in range(len(rooms)):
        s = rooms[i]
        assert s.gt.dtype == np.float32 and np.all(s.gt > 0)
        assert 0.3 < float(np.median(s.gt)) < 9.0 and float(s.gt.max()) < 12.0   # a room, not the void
        assert len(np.unique(s.gt_labels)) >= 3                                    # floor/walls/furniture in view
        assert s.intrinsics.width == 80 and s.intrinsics.height == 60
