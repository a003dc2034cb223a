"""The prior cache: keyed by the predictor's parameters and the sample draw, K draws per frame, stale files rebuilt."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from depthkit.models.prior import resolve_prior
from depthkit.training.augment import AugmentConfig
from depthkit.training.config import config_from_dict
from depthkit.training.data import FrameBatches
from depthkit.training.priors import PriorCache, draw_count
from depthkit.training.synthetic import SyntheticDataset

# `shrink: false` keeps the exact correction at 1, so the prior passes through its samples and the tests can tell
# which samples a prior was computed with (the default's cross-validated share may take less on 10-40 samples)
GUIDED = [{"stage": "segment", "plugin": "felzenszwalb"},
          {"stage": "predict", "plugin": "guided", "params": {"use": "labels", "shrink": False}}]


def _cache(folder, stages=GUIDED, **kw):
    args = {"crop": [48, 32], "augment": AugmentConfig(), "samples": [10, 40], "draws": 3}
    args.update(kw)
    return PriorCache(resolve_prior(stages), folder, **args)


def test_cache_is_keyed_by_predictor_parameters_and_sample_draw(tmp_path):
    data = SyntheticDataset(2, width=60, height=40)
    a = _cache(tmp_path)
    assert a.build(data, [0, 1], [], progress=False) == 6  # 2 frames x K = 3 draws
    # same predictor and parameters: the same folder, everything reused
    again = _cache(tmp_path)
    assert again.folder == a.folder and again.build(data, [0, 1], []) == 0
    # another parameter of the predictor (or another predictor): another key, computed afresh
    other = _cache(tmp_path,
                   [GUIDED[0], {"stage": "predict", "plugin": "guided", "params": {"use": "labels", "spacing": 2.0}}])
    linear = _cache(tmp_path, ["predict.linear"])
    assert len({a.folder, other.folder, linear.folder}) == 3
    assert other.build(data, [0], []) == 3
    sample = data[0]
    p_a, p_other = a.entry(sample, 0).prior, other.entry(sample, 0).prior
    assert not np.allclose(p_a, p_other)
    # the sample draw is part of the key: draws differ in samples (and geometry), validation is its own draw
    d0, d1, val = a.entry(sample, 0), a.entry(sample, 1), a.entry(sample, None)
    assert not np.array_equal(d0.sparse > 0, d1.sparse > 0) and val.scale == 1.0 and val.angle_deg == 0.0
    # the guided prior passes through its samples (exact), so prior and samples belong together
    assert np.allclose(d0.prior[d0.sparse > 0], d0.sparse[d0.sparse > 0], atol=1e-4)


def test_a_cache_file_built_with_other_parameters_is_rebuilt_not_reused(tmp_path, capsys):
    data = SyntheticDataset(1, width=60, height=40)
    sample = data[0]
    good = _cache(tmp_path / "a")
    other = _cache(tmp_path / "b",
                   [GUIDED[0], {"stage": "predict", "plugin": "guided", "params": {"use": "labels", "spacing": 2.0}}])
    expected = good.entry(sample, 0).prior
    wrong = other.entry(sample, 0).prior
    # a file written with other parameters ends up where this cache looks (copied, renamed folder...)
    shutil.copy(other.path(sample.name, 0), good.path(sample.name, 0))
    fresh = _cache(tmp_path / "a")
    got = fresh.entry(sample, 0).prior
    assert fresh.rebuilt == 1 and fresh.computed == 1
    assert np.array_equal(got, expected) and not np.allclose(got, wrong)
    assert "other parameters" in capsys.readouterr().err
    # a damaged file is rebuilt the same way
    good.path(sample.name, 1).write_bytes(b"not a cache file")
    assert np.array_equal(_cache(tmp_path / "a").entry(sample, 1).prior, good.compute(sample, 1).prior)


def test_training_items_draw_among_the_k_cached_draws_and_flip_the_prior_with_the_image(tmp_path):
    data = SyntheticDataset(2, width=60, height=40)
    cfg = config_from_dict({"crop": [48, 32], "samples": [10, 40], "loss": "l1", "edges": None, "prior_draws": 2,
                            "model": {"name": "ednet", "in_channels": 5, "residual": True, "prior": GUIDED}})
    cache = _cache(tmp_path, draws=2)
    items = FrameBatches(data, [0, 1], cfg, True, None, True, cache)
    seen = set()
    for epoch in range(8):
        items.set_epoch(epoch)
        item = items[0]
        mask = item["sparse"][0].numpy() > 0
        # whatever the draw and flip, the prior is the one computed with these samples
        assert np.allclose(item["prior"][0].numpy()[mask], item["sparse"][0].numpy()[mask], atol=1e-4)
        seen.add(int(mask.sum()))
    assert cache.computed == 2 and 1 < len(seen) <= 4  # 2 draws, each maybe flipped: same counts per draw
    val = FrameBatches(data, [1], cfg, False, None, True, cache)[0]
    assert int((val["sparse"] > 0).sum()) == cfg.val_samples  # validation: Sample.to_frame's draw


def test_log_uniform_sample_counts_cover_the_range():
    rng = np.random.default_rng(0)
    counts = [draw_count([50, 500], rng, "log") for _ in range(2000)]
    assert min(counts) >= 50 and max(counts) <= 500
    assert 0.4 < np.mean(np.array(counts) < 158) < 0.6  # geometric middle of 50..500


@pytest.mark.parametrize("stages", [["predict.nope"], [{"stage": "deform", "plugin": "smd"}], ["segment.felzenszwalb"]])
def test_bad_prior_specs_are_one_line_errors(stages):
    from depthkit.errors import UsageError

    with pytest.raises(UsageError) as err:
        resolve_prior(stages)
    assert "\n" not in str(err.value)


def test_a_non_random_sampler_with_the_prior_cache_is_refused_in_one_line():
    """The prior cache draws random samples only; `sampler: lidar` with cached priors is refused, and works uncached."""
    from depthkit.errors import UsageError

    base = {"crop": [48, 32], "loss": "l1", "edges": None, "sampler": {"sampler": "lidar", "beams": 8},
            "model": {"name": "ednet", "in_channels": 5, "residual": True}}
    with pytest.raises(UsageError, match="prior_draws: 0") as err:
        config_from_dict({**base, "prior_draws": 4})
    assert "\n" not in str(err.value) and "lidar" in str(err.value)
    assert config_from_dict({**base, "prior_draws": 0}).sampler["sampler"] == "lidar"
