import numpy as np

from depthkit.interpolation import linear_fill
from depthkit.metrics import compute_metrics
from depthkit.pipeline import Pipeline


def test_guided_beats_linear_on_a_real_frame(nyu_dir):
    from depthkit.datasets import open_dataset

    s = open_dataset(nyu_dir, limit=2)[1]
    frame = s.to_frame(samples=200, seed=0)
    Pipeline.from_data([{"stage": "segment", "plugin": "felzenszwalb"},
                        {"stage": "predict", "plugin": "guided"}]).run(frame)
    u, v, z = frame.sample_pixels
    lin = compute_metrics(linear_fill(u, v, z, frame.shape), frame.gt)
    ours = compute_metrics(frame.depth_pred, frame.gt)
    assert ours["mae"] < lin["mae"] and ours["rmse"] < lin["rmse"]
    assert frame.log["guided"]["barriers"] == "labels"
    assert frame.log["guided"]["shrink"] == 1.0  # exact samples: the residuals are signal, passed through in full
    tu, tv, tz = frame.trusted_pixels
    assert tz.size >= 0.97 * z.size  # nearly every exact sample is trusted
    assert np.allclose(frame.depth_pred[tv, tu], tz, atol=1e-4)  # and the map passes through each trusted one


def test_guided_without_segments_and_with_edges(rng):
    from depthkit.camera import Intrinsics
    from depthkit.frame import Frame

    h, w = 24, 32
    sp = np.zeros((h, w), np.float32)
    sp.flat[rng.choice(h * w, 12, replace=False)] = rng.uniform(1, 3, 12)
    rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    f = Frame(rgb=rgb, sparse=sp, intrinsics=Intrinsics(30.0, 30.0, 16, 12, w, h))
    Pipeline.from_data([{"stage": "predict", "plugin": "guided"}]).run(f)
    assert f.log["guided"]["barriers"] == "none" and f.depth_pred.shape == (h, w)
    f.edges = np.zeros((h, w), bool)
    f.edges[:, 16] = True
    Pipeline.from_data([{"stage": "predict", "plugin": "guided", "params": {"use": "edges"}}]).run(f)
    assert f.log["guided"]["barriers"] == "edges"


def test_use_labels_without_labels_is_one_line_error(rng):
    import pytest

    from depthkit.camera import Intrinsics
    from depthkit.errors import DataError
    from depthkit.frame import Frame

    sp = np.zeros((8, 8), np.float32)
    sp[2, 2] = 1.0
    f = Frame(rgb=np.zeros((8, 8, 3), np.uint8), sparse=sp, intrinsics=Intrinsics(8.0, 8.0, 4, 4, 8, 8))
    from depthkit.errors import UsageError
    from depthkit.registry import get

    with pytest.raises(DataError, match="no labels"):  # the plugin called on its own
        get("predict", "guided")(use="labels")(f)
    with pytest.raises(UsageError, match="use=labels needs labels, which no earlier stage provides"):
        Pipeline.from_data([{"stage": "predict", "plugin": "guided", "params": {"use": "labels"}}]).run(f)
    with pytest.raises(UsageError, match="use=edges needs edges"):  # refused before any stage runs (validate too)
        Pipeline.from_data([{"stage": "segment", "plugin": "felzenszwalb"},
                            {"stage": "predict", "plugin": "guided", "params": {"use": "edges"}}]).build()
