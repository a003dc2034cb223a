"""Hostile but valid frames through the geometry stages (project, triangulate, deform, rasterize), real Open3D.

Before: a prediction 20 times too shallow (a network's output in the wrong unit, a prior far off) met by exact
samples was "corrected" by nothing: Open3D's ARAP result, which meets every sample, was taken for a collapse (any
vertex whose depth left [0.1, 10] × its start counted as one), the component was reverted, and `deform.gmd` (and
`deform.smd` with the paper's `align: none, sampleless: keep`) gave back the prediction, 95 % off every sample,
exit 0. The collapse window now widens to the depth ratios the anchors ask for.
"""
from __future__ import annotations

import numpy as np
import pytest

import depthkit
from depthkit.camera import Intrinsics
from depthkit.deformation import collapsed
from depthkit.plugin import Plugin
from depthkit.registry import REGISTRIES

H, W = 36, 48
K = Intrinsics(40.0, 40.0, 23.5, 17.5, W, H)
_V, _U = np.mgrid[0:H, 0:W]
TRUTH = (2.0 + 0.3 * np.sin(_U / 6.0) + 0.2 * np.cos(_V / 5.0)).astype(np.float32)
RGB = np.dstack([_U * 5, _V * 7, np.full_like(_U, 90)]).astype(np.uint8)
SPARSE = np.zeros((H, W), np.float32)
_PICK = np.random.default_rng(1).choice(H * W, 60, replace=False)
SPARSE.ravel()[_PICK] = TRUTH.ravel()[_PICK]


@pytest.fixture
def predicts():
    """`predicts(depth)`: a third-party predict plugin named `fixed` that writes `depth` as the prediction."""
    made = []

    def make(depth: np.ndarray) -> str:
        cls = type("Fixed", (Plugin,), {"name": "fixed", "provides": ("depth_pred",), "requires": (),
                                        "run": lambda self, f: setattr(f, "depth_pred", depth.copy()),
                                        "__module__": __name__})
        made.append(REGISTRIES["predict"].register(cls))
        return "fixed"

    yield make
    for cls in made:
        REGISTRIES[cls.stage]._plugins.pop(cls.name)


def mesh_pipeline(predict: str, deform: str, step: int = 1, **params) -> list[dict]:
    return [{"stage": "predict", "plugin": predict}, {"stage": "project", "plugin": "pinhole"},
            {"stage": "triangulate", "plugin": "grid", "params": {"step": step}},
            {"stage": "deform", "plugin": deform, "params": params},
            {"stage": "rasterize", "plugin": "raycast"}]


@pytest.mark.parametrize(("deform", "params"), [
    ("gmd", {}), ("gmd", {"robust": False}), ("smd", {"align": "none", "sampleless": "keep", "robust": False})])
def test_samples_asking_for_twenty_times_the_predicted_depth_are_met(predicts, deform, params) -> None:
    """Before: every vertex counted as collapsed, the mesh was reverted, the depth was the prediction (rel. error
    0.95 everywhere, samples included), exit 0. (`step: 1`, the paper's per-pixel mesh: every sample is a vertex.)"""
    name = predicts(TRUTH / 20.0)
    r = depthkit.complete(RGB, SPARSE, K, mesh_pipeline(name, deform, **params))
    log = r.frame.log["deform"]
    assert log["collapsed_vertices"] == 0 and log["components_failed"] == 0
    rel = np.abs(r.depth - TRUTH) / TRUTH
    assert np.isfinite(r.depth).all() and rel.max() < 0.15
    assert np.abs(r.depth.ravel()[_PICK] - SPARSE.ravel()[_PICK]).max() < 1e-4  # every sample met


def test_the_collapse_window_follows_the_anchors_and_still_catches_a_drift_to_the_origin() -> None:
    before = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.1, 1.0]])
    deeper = before * 20.0
    assert collapsed(before, deeper).all()  # without anchors: the fixed [0.1, 10] window
    assert not collapsed(before, deeper, np.array([20.0, 19.0])).any()
    drift = before * np.array([[1.0], [1e-3], [20.0]])
    assert collapsed(before, drift, np.array([20.0])).tolist() == [False, True, False]
    assert collapsed(before, before * 0.05, np.array([np.nan, 0.0])).all()  # no usable anchor ratio: [0.1, 10]
