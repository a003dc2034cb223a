import numpy as np
from scipy import ndimage

from depthkit.camera import Intrinsics
from depthkit.frame import Frame
from depthkit.registry import get


def _frame(labels: np.ndarray) -> Frame:
    h, w = labels.shape
    sparse = np.zeros((h, w), np.float32)
    sparse[0, 0] = 1.0
    return Frame(rgb=np.zeros((h, w, 3), np.uint8), sparse=sparse,
                 intrinsics=Intrinsics(100.0, 100.0, w / 2, h / 2, w, h), labels=labels)


def test_edges_follow_label_changes_whatever_the_ids():
    lab = np.ones((40, 50), np.int32)
    lab[:, 25:] = 2            # a step of one id
    lab[10:30, 5:15] = 900      # a large id inside
    f = _frame(lab)
    get("edge", "canny")()(f)
    e = f.edges
    assert e.dtype == bool
    change = np.zeros_like(e)
    change[:, 1:] |= lab[:, 1:] != lab[:, :-1]
    change[1:, :] |= lab[1:, :] != lab[:-1, :]
    near_change = ndimage.binary_dilation(change, iterations=1)
    assert e[near_change].sum() > 0.5 * change.sum()
    assert not e[~ndimage.binary_dilation(change, iterations=2)].any()
    assert e[:, 24:27].any(axis=1)[3:-3].all()   # the id-1 step is found on every row


def test_one_label_has_no_edges():
    f = _frame(np.full((20, 20), 3, np.int32))
    get("edge", "canny")()(f)
    assert not f.edges.any()


def test_real_label_image(nyu_dir):
    from depthkit.io.images import read_labels as rl

    lab = rl(nyu_dir / "label13" / "0001.png")[::2, ::2][6:234, 8:312]
    f = _frame(np.ascontiguousarray(lab))
    get("edge", "canny")()(f)
    change = np.zeros(lab.shape, bool)
    change[1:, :] |= lab[1:, :] != lab[:-1, :]
    change[:, 1:] |= lab[:, 1:] != lab[:, :-1]
    recall = (ndimage.binary_dilation(f.edges) & change).sum() / change.sum()
    assert recall > 0.9
