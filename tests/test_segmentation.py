import numpy as np
import pytest

from depthkit.camera import Intrinsics, backproject
from depthkit.errors import DataError, UsageError
from depthkit.segmentation import (
    label_boundaries,
    merge_coplanar,
    merge_small,
    objects_from_classes,
    parse_label_names,
    relabel_sequential,
    segment_planes,
    split_at_jumps,
    split_components,
)


def test_relabel_sequential_keeps_zero_and_order():
    lab = np.array([[7, 7, 0], [3, 9, 3]])
    assert relabel_sequential(lab).tolist() == [[1, 1, 0], [2, 3, 2]]


def test_split_components_and_min_size():
    lab = np.array([[1, 0, 1, 1], [0, 0, 0, 0], [2, 2, 0, 5]])
    obj, parent = split_components(lab, min_size=2)
    assert sorted(parent.values()) == [1, 2]        # the single-pixel pieces are dropped
    assert obj[0, 0] == 0 and obj[0, 2] == obj[0, 3] > 0 and obj[2, 0] == obj[2, 1] > 0
    obj8, parent8 = split_components(np.eye(3, dtype=int), connectivity=2)
    assert len(parent8) == 1


def test_label_boundaries_width():
    lab = np.zeros((5, 8), int)
    lab[:, 4:] = 1
    assert label_boundaries(lab).any(0).tolist() == [0, 0, 0, 1, 1, 0, 0, 0]
    assert label_boundaries(lab, width=2).any(0).tolist() == [0, 0, 1, 1, 1, 1, 0, 0]


def test_merge_small_absorbs_specks():
    lab = np.ones((10, 10), int)
    lab[4, 4] = 2
    out = merge_small(lab, min_size=3)
    assert np.unique(out).tolist() == [1]


def test_label_names_from_file_and_mapping(tmp_path):
    f = tmp_path / "n.json"
    f.write_text('{"classes": {"1": "bed", "2": "books"}}')
    assert parse_label_names({2: "book"}, str(f)) == {1: "bed", 2: "book"}
    with pytest.raises(DataError):
        parse_label_names(None, str(tmp_path / "nope.json"))
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(DataError):
        parse_label_names(None, str(tmp_path / "bad.json"))
    with pytest.raises(UsageError):
        parse_label_names({"x": "y"})


def test_objects_from_classes():
    cls = np.array([[4, 0, 4], [4, 0, 4]])
    obj, names = objects_from_classes(cls, {4: "chair"}, components=False)
    assert names == {4: "chair"} and obj.max() == 4
    obj, names = objects_from_classes(cls, {4: "chair"}, components=True)
    assert names == {1: "chair", 2: "chair"}


def _scene():
    """Left: floor-like tilted plane; right: a fronto-parallel box 1 m away; 30×40 pixels."""
    h, w = 30, 40
    k = Intrinsics(40.0, 40.0, 20.0, 15.0, w, h)
    vv, uu = np.mgrid[0:h, 0:w]
    depth = np.where(uu < 20, 3.0, 1.0).astype(np.float64)
    labels = np.where(uu < 10, 1, np.where(uu < 20, 2, 3))   # the wall is cut in two colour segments
    return k, depth, labels


def test_segment_planes_and_merge_coplanar():
    k, depth, labels = _scene()
    pts = backproject(depth, k)
    normals, centroids = segment_planes(labels, pts)
    assert np.allclose(np.abs(normals[1:, 2]), 1.0, atol=1e-6)
    merged = merge_coplanar(labels, depth, pts, jump=0.03, angle=10)
    assert merged[0, 0] == merged[0, 15] != merged[0, 30]


def test_split_at_jumps():
    k, depth, _ = _scene()
    one = np.ones(depth.shape, int)
    out = split_at_jumps(one, depth, jump=0.1, min_size=5)
    assert out[0, 0] != out[0, 39] and len(np.unique(out)) == 2
    assert split_at_jumps(one, np.ones_like(depth)).max() == 1


def split_components_reference(labels, connectivity=1, min_size=1):
    """One scipy.ndimage.label per class, ids class by class (the way split_components used to work)."""
    from scipy import ndimage

    out = np.zeros(labels.shape, np.int32)
    parent, nxt = {}, 1
    for cls in np.unique(labels):
        if cls <= 0:
            continue
        comp, n = ndimage.label(labels == cls, structure=ndimage.generate_binary_structure(2, connectivity))
        sizes = np.bincount(comp.ravel(), minlength=n + 1)
        for c in range(1, n + 1):
            if sizes[c] >= min_size:
                out[comp == c] = nxt
                parent[nxt] = int(cls)
                nxt += 1
    return out, parent


@pytest.mark.parametrize("connectivity, min_size", [(1, 1), (2, 1), (1, 3)])
def test_split_components_numbers_like_one_label_per_class(connectivity, min_size):
    from scipy import ndimage

    rng = np.random.default_rng(connectivity + min_size)
    for _ in range(5):
        lab = ndimage.zoom(rng.integers(-1, 6, (9, 13)), 2, order=0)
        lab[rng.random(lab.shape) < 0.1] = rng.integers(0, 6)
        got = split_components(lab, connectivity, min_size)
        ref = split_components_reference(lab, connectivity, min_size)
        assert np.array_equal(got[0], ref[0]) and got[1] == ref[1] and got[0].dtype == np.int32
