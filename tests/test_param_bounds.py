"""Numeric plugin parameters are bounded where the algorithm stops being meaningful or safe.

A hostile sweep of every plugin's numbers (1e308, 1e30, 0, 2**31, 1e20) found values that crashed
inside NumPy/skimage/Open3D (an OverflowError, "Maximum allowed size exceeded", a ZeroDivisionError)
or ran for minutes. Each such parameter now has a bound: the value just past it is a UsageError
naming the parameter, and the bound itself runs.
"""
from __future__ import annotations

import numpy as np
import pytest

from depthkit.camera import Intrinsics
from depthkit.errors import UsageError
from depthkit.frame import Frame
from depthkit.pipeline import Pipeline

MESH = [{"stage": "project", "plugin": "pinhole"}, {"stage": "triangulate", "plugin": "grid"},
        {"stage": "deform", "plugin": "smd"}, {"stage": "rasterize", "plugin": "raycast"}]
#: (stages with the bound set, the value past the bound)
CASES = [
    ([{"stage": "segment", "plugin": "felzenszwalb", "params": {"sigma": 100.0, "min_size": 10**9}},
      {"stage": "predict", "plugin": "guided"}], ("segment", "sigma", 1e30)),
    ([{"stage": "segment", "plugin": "felzenszwalb"}, {"stage": "edge", "plugin": "canny", "params": {"sigma": 100.0}},
      {"stage": "predict", "plugin": "linear"}], ("edge", "sigma", 1e308)),
    ([{"stage": "edge", "plugin": "rgb-canny", "params": {"blur": 100.0}}, {"stage": "predict", "plugin": "linear"}],
     ("edge", "blur", 1e30)),
    ([{"stage": "predict", "plugin": "guided", "params": {"spacing": 10.0, "ridge": 1e6}}],
     ("predict", "spacing", 100.0)),
    ([{"stage": "segment", "plugin": "felzenszwalb"}, {"stage": "predict", "plugin": "guided"}, *MESH[:2],
      {"stage": "deform", "plugin": "smd", "params": {"snap_radius": 1000.0}}, MESH[3]],
     ("deform", "snap_radius", 1e308)),
]


def frame() -> Frame:
    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:24, 0:32]
    rgb = np.dstack([u * 8, v * 10, np.full_like(u, 90)]).astype(np.uint8)
    sparse = np.zeros((24, 32), np.float32)
    r, c = rng.integers(0, 24, 30), rng.integers(0, 32, 30)
    sparse[r, c] = 2.0 + 0.02 * c + 0.01 * r
    return Frame(rgb=rgb, sparse=sparse, intrinsics=Intrinsics(40.0, 40.0, 15.5, 11.5, 32, 24))


@pytest.mark.parametrize("stages,past", CASES, ids=[f"{s}.{p}" for _, (s, p, _) in CASES])
def test_the_bound_runs_and_the_value_past_it_is_one_usage_error(stages, past) -> None:
    pipe = Pipeline.from_data(stages)
    f = frame()
    pipe.run(f)
    assert f.depth_pred is not None and np.all(np.isfinite(f.depth_pred))
    stage, name, value = past
    bad = [{**s, "params": {**s.get("params", {}), name: value}} if s["stage"] == stage else s for s in stages]
    with pytest.raises(UsageError, match=f"parameter '{name}' must be ≤"):
        Pipeline.from_data(bad).build()
