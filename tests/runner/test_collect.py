"""`iter_frames`: each finished frame back to the driver, in dataset order, on any backend."""
from __future__ import annotations

import numpy as np
import pytest

from depthkit.datasets import open_dataset
from depthkit.errors import UsageError
from depthkit.pipeline import Pipeline
from depthkit.runner import RunSpec, iter_frames, parse_jobs


def _spec(nyu_dir, limit=3, stages=None):
    ds = open_dataset(nyu_dir, limit=limit)
    pipe = Pipeline.from_data(stages or [{"stage": "predict", "plugin": "linear"}])
    return RunSpec(ds, pipe.resolved_data(), {"samples": 100, "seed": 0},
                   available=("gt", "intrinsics", "rgb", "sparse"), task="collect",
                   collect=("depth", "rgb", "intrinsics", "aux"))


def test_serial_and_pool_give_the_same_frames_in_dataset_order(nyu_dir) -> None:
    spec = _spec(nyu_dir)
    serial = list(iter_frames(spec))
    pooled = list(iter_frames(spec, jobs=2))
    assert [r.name for r in serial] == [r.name for r in pooled] == spec.dataset.names
    for a, b in zip(serial, pooled, strict=True):
        assert a.ok and b.ok
        assert a.depth.shape == a.rgb.shape[:2] and a.depth.dtype == np.float32
        assert np.array_equal(a.depth, b.depth) and np.array_equal(a.rgb, b.rgb)
        assert a.intrinsics == b.intrinsics
        assert 0.5 < float(np.median(a.depth[a.depth > 0])) < 10.0  # NYU rooms: metres, not mm


@pytest.mark.parametrize("bad", ["0", "-1", "two", "1.5", ""])
def test_bad_jobs_is_a_usage_error(bad) -> None:
    with pytest.raises(UsageError, match="--jobs"):
        parse_jobs(bad)
