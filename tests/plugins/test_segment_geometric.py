import numpy as np
from stage_frames import make_frame

from depthkit.registry import get


def _wall_with_poster(h=40, w=60):
    """A tilted planar wall (depth 2..3 m) with a differently coloured poster on it."""
    rgb = np.full((h, w, 3), 180, np.uint8)
    rgb[10:30, 15:45] = (200, 30, 30)
    vv, uu = np.mgrid[0:h, 0:w]
    inv = 1 / 2.0 + (1 / 3.0 - 1 / 2.0) * uu / (w - 1)   # a plane is affine in inverse depth
    return rgb, (1 / inv).astype(np.float32)


def test_coplanar_colour_segments_merge():
    rgb, depth = _wall_with_poster()
    sparse = np.zeros(depth.shape, np.float32)
    sparse[2::6, 2::6] = depth[2::6, 2::6]
    f = make_frame(rgb=rgb, sparse=sparse)
    get("segment", "felzenszwalb")(min_size=20)(f)
    assert f.labels[20, 30] != f.labels[2, 2]          # colour alone separates the poster
    g = make_frame(rgb=rgb, sparse=sparse)
    get("segment", "geometric")(min_size=20)(g)
    assert g.labels[20, 30] == g.labels[2, 2]           # geometry says it is the same wall
    assert g.log["geometric"]["segments"] < g.log["geometric"]["colour_segments"]


def test_depth_jump_splits_a_same_coloured_object_when_a_prediction_is_given():
    h, w = 40, 60
    rgb = np.full((h, w, 3), 120, np.uint8)
    depth = np.full((h, w), 3.0, np.float32)
    depth[10:30, 10:30] = 1.0                            # a box in front, same colour as the wall
    f = make_frame(rgb=rgb, sparse=np.where(np.indices((h, w)).sum(0) % 7 == 0, depth, 0).astype(np.float32))
    f.set_depth_pred(depth)
    get("segment", "geometric")(split=0.1, min_size=20)(f)
    assert f.labels[20, 20] != f.labels[2, 2]
    assert len(np.unique(f.labels[12:28, 12:28])) == 1


def test_uniform_frame_with_one_sample():
    f = make_frame((20, 20), rgb=np.full((20, 20, 3), 50, np.uint8))
    get("segment", "geometric")()(f)
    assert np.unique(f.labels).tolist() == [1]
