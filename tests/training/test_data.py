"""Scene-wise split and the batches the trainer sees."""
from __future__ import annotations

import numpy as np
import pytest

from depthkit.errors import UsageError
from depthkit.training.config import config_from_dict
from depthkit.training.data import FrameBatches, item_keys, split_by_scene
from depthkit.training.synthetic import SyntheticDataset

KEYS = [("a1", "a"), ("a2", "a"), ("b1", "b"), ("c1", "c"), ("c2", "c"), ("x", None)]


def test_split_never_cuts_a_scene():
    train, val = split_by_scene(KEYS, [], 0.3)
    scenes = lambda idx: {KEYS[i][1] for i in idx}  # noqa: E731
    assert not scenes(train) & scenes(val) and len(val) >= 0.3 * len(KEYS)
    train, val = split_by_scene(KEYS, ["b"], 0.9)
    assert val == [2] and train == [0, 1, 3, 4, 5]
    assert split_by_scene(KEYS, [], 0.0)[1] == []
    with pytest.raises(UsageError, match="zzz"):
        split_by_scene(KEYS, ["zzz"], 0.2)
    with pytest.raises(UsageError, match="nothing is left"):
        split_by_scene(KEYS[:2], ["a"], 0.2)


def test_batches_draw_exact_samples_and_repeat_per_epoch():
    ds = SyntheticDataset(4, width=60, height=40)
    cfg = config_from_dict({"crop": [48, 32], "samples": [10, 20], "loss": "l1", "edges": None,
                            "model": {"name": "ednet", "in_channels": 5, "residual": True}})
    fb = FrameBatches(ds, [0, 1], cfg, True, None, uses_prior=True)
    a = fb[0]
    assert a["rgb"].shape == (3, 32, 48) and a["prior"].shape == (1, 32, 48)
    n = int((a["sparse"] > 0).sum())
    assert 10 <= n <= 20
    assert np.array_equal(fb[0]["sparse"].numpy(), a["sparse"].numpy())  # same epoch, same draw
    fb.set_epoch(1)
    assert not np.array_equal(fb[0]["sparse"].numpy(), a["sparse"].numpy())  # a new draw each epoch
    assert item_keys(ds)[1] == ("syn0001", "synthetic_1")


def test_batches_use_the_configured_sampler():
    """`sampler: lidar` draws beams on the full frame with its intrinsics; augmentation then moves the samples."""
    ds = SyntheticDataset(2, width=60, height=40)
    base = {"crop": [48, 32], "loss": "l1", "edges": None, "augment": False, "model": {"name": "ednet"}}
    cfg = config_from_dict({**base, "sampler": {"sampler": "lidar", "beams": 8, "elevation": [-20.0, 10.0]}})
    item = FrameBatches(ds, [0], cfg, False, None, uses_prior=False)[0]
    rows = np.flatnonzero(item["sparse"][0].numpy().any(axis=1))
    assert 0 < rows.size <= 8 + 4  # beam rows (curved a little towards the image edges)
    kp = config_from_dict({**base, "samples": 12, "sampler": "keypoints"})
    assert int((FrameBatches(ds, [0], kp, False, None, uses_prior=False)[0]["sparse"] > 0).sum()) <= 12
    with pytest.raises(UsageError, match="sampler must be one of"):
        config_from_dict({**base, "sampler": "grid"})
    with pytest.raises(UsageError, match="unknown key 'bems'"):
        config_from_dict({**base, "sampler": {"sampler": "lidar", "bems": 8}})


def test_training_patches_cut_every_array_alike_and_validation_keeps_the_whole_crop():
    ds = SyntheticDataset(2, width=60, height=40)
    cfg = config_from_dict({"crop": [48, 32], "patch": [24, 16], "samples": 60, "loss": "l1", "edges": None,
                            "prior_draws": 0, "model": {"name": "ednet", "in_channels": 5, "residual": True}})
    item = FrameBatches(ds, [0], cfg, True, None, uses_prior=True)[0]
    assert {k: tuple(v.shape[-2:]) for k, v in item.items()} == {k: (16, 24) for k in item}
    mask = item["sparse"][0].numpy() > 0
    assert np.allclose(item["prior"][0].numpy()[mask], item["sparse"][0].numpy()[mask], atol=1e-5)  # same window
    assert FrameBatches(ds, [0], cfg, False, None, uses_prior=True)[0]["gt"].shape == (1, 32, 48)
    with pytest.raises(UsageError, match="patch"):
        config_from_dict({"crop": [48, 32], "patch": [64, 16]})


def test_the_edge_cache_keys_a_frame_by_its_name_and_its_pixels(tmp_path):
    """Two datasets sharing a cache folder both have a `0001`; `Kitchen` and `kitchen` are one file name on a
    case-insensitive file system: by name alone the second was served the first's edges. A 251-byte name fits."""
    from depthkit.datasets.base import Sample
    from depthkit.training.data import EdgeCache

    ds = SyntheticDataset(2, width=60, height=40)
    a, b = ds[0], ds[1]
    settings = {"segment": "felzenszwalb", "edge": "canny"}
    want_a, want_b = EdgeCache(settings).compute(a), EdgeCache(settings).compute(b)
    assert not np.array_equal(want_a, want_b)
    cache = EdgeCache(settings, tmp_path)
    as_named = [Sample(name, s.rgb, s.gt, s.intrinsics) for name, s in (("0001", a), ("0001", b), ("Kitchen", a),
                                                                         ("kitchen", b), ("é" * 125 + "k", b))]
    got = [cache.edges(s) for s in as_named]
    wanted = [want_a, want_b, want_a, want_b, want_b]
    assert [np.array_equal(g, w) for g, w in zip(got, wanted, strict=True)] == [True] * 5
    files = sorted(p.name for p in cache.folder.iterdir())  # type: ignore[union-attr]
    assert len(files) == 5 and len({f.casefold() for f in files}) == 5 and all(len(f.encode()) <= 255 for f in files)
    again = EdgeCache(settings, tmp_path)  # a new run reads them back from disk, each its own
    assert all(np.array_equal(again.edges(s), g) for s, g in zip(as_named, got, strict=True))
