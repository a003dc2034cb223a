"""Voxel label votes and per-object mesh cutting (depthkit.fusion.objects)."""
from __future__ import annotations

import numpy as np

from depthkit.fusion.objects import LabelVoxels, majority_per_key, split_mesh, triangle_labels


def test_majority_per_key():
    keys = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0], [1, -2, 3], [1, -2, 3]], dtype=np.int32)
    k, lab, cnt = majority_per_key(keys, np.array([5, 7, 7, 2, 2]))
    assert k.tolist() == [[0, 0, 0], [1, -2, 3]] and lab.tolist() == [7, 2] and cnt.tolist() == [2, 2]


def test_label_votes_flip_only_when_outvoted():
    store = LabelVoxels(0.1)
    p = np.array([[0.05, 0.05, 0.05]] * 3)
    store.vote(p, np.array([1, 1, 1]))
    store.vote(p[:2], np.array([2, 2]))
    assert store.lookup(p[:1])[0].tolist() == [1]  # weight 3 - 2 = 1, label 1 kept
    store.vote(p[:2], np.array([2, 2]))
    labels, weights = store.lookup(p[:1])
    assert labels.tolist() == [2] and weights.tolist() == [1.0]
    assert store.lookup(np.array([[5.0, 5.0, 5.0]]))[0].tolist() == [0]


def _reference_votes(frames, voxel):
    """The Boyer-Moore votes of `LabelVoxels`, kept in a plain dict: {voxel key: [label, weight]}."""
    from depthkit.fusion.objects import voxel_keys

    store: dict[tuple[int, int, int], list] = {}
    for points, labels in frames:
        keys, lab, cnt = majority_per_key(voxel_keys(points, voxel), labels)
        for key, la, c in zip(map(tuple, keys.tolist()), lab.tolist(), cnt.tolist(), strict=True):
            label, weight = store.get(key, [la, 0.0])
            weight = weight + c if label == la else weight - c
            store[key] = [la if weight < 0 else label, abs(weight)]
    return store


def test_label_votes_survive_the_maps_growth():
    """Votes that land after the hash map grew (and was rehashed) go to their own voxels.

    A map that starts small is rehashed several times; before the fix, votes for voxels already
    present went to the buffer slots found before the rehash, i.e. to other voxels (issue 23:
    objects changed from run to run).
    """
    rng = np.random.default_rng(0)
    frames = [(rng.uniform(0, 2, (20000, 3)), rng.integers(1, 4, 20000)) for _ in range(6)]
    store = LabelVoxels(0.02, capacity=1024)
    for points, labels in frames:
        store.vote(points, labels)
    ref = _reference_votes(frames, 0.02)
    keys = np.array(list(ref), dtype=np.int32)
    labels, weights = store.lookup_keys(keys)
    want = np.array([lab if w > 0 else 0 for lab, w in ref.values()])
    assert len(store) == len(ref) > 1024
    assert np.array_equal(labels, want) and np.allclose(weights[want > 0], [w for _, w in ref.values() if w > 0])


def test_split_mesh_by_triangle_majority():
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_box(1, 1, 1)
    v = np.asarray(mesh.vertices)
    labels = np.where(v[:, 0] < 0.5, 1, 2)
    parts = split_mesh(mesh, labels)
    assert sorted(parts) == [1, 2]
    assert sum(len(p.triangles) for p in parts.values()) == len(mesh.triangles)
    tl = triangle_labels(np.asarray(mesh.triangles), labels)
    assert len(parts[1].triangles) == int(np.sum(tl == 1))
