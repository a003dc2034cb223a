"""predict.ednet / predict.ma: a checkpoint alone is enough; wrong checkpoints are one-line errors."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from depthkit.camera import Intrinsics
from depthkit.errors import DataError
from depthkit.frame import Frame
from depthkit.metrics import compute_metrics
from depthkit.models.checkpoint import save_checkpoint
from depthkit.models.inference import SHIPPED_EDNET
from depthkit.models.net import DepthCompletionNet
from depthkit.registry import get


def _frame(h=45, w=61, seed=0):
    rng = np.random.default_rng(seed)
    gt = np.linspace(1.0, 4.0, h * w, dtype=np.float32).reshape(h, w)
    sparse = np.zeros_like(gt)
    idx = rng.choice(h * w, 40, replace=False)
    sparse.flat[idx] = gt.flat[idx]
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return Frame(rgb=rgb, sparse=sparse, intrinsics=Intrinsics(50.0, 50.0, w / 2, h / 2, w, h), gt=gt)


@pytest.fixture
def checkpoints(tmp_path):
    torch.manual_seed(0)
    ed = save_checkpoint(tmp_path / "ed.pt",
                         DepthCompletionNet({"name": "ednet", "base_width": 4, "in_channels": 5, "residual": True}))
    ma = save_checkpoint(tmp_path / "ma.pt", DepthCompletionNet({"name": "ma", "layers": 18}))
    return ed, ma


def test_ednet_plugin_runs_any_size_from_checkpoint_alone(checkpoints):
    ed, _ = checkpoints
    frame = _frame()
    get("predict", "ednet")(checkpoint=str(ed), device="cpu")(frame)
    assert frame.depth_pred.shape == (45, 61) and frame.depth_pred.dtype == np.float32
    # an untrained residual model returns its prior (robust linear interpolation): exact at the trusted samples
    from depthkit.models.prior import build_prior, compute_prior

    model, _ = load_model_fresh(ed)
    prior = compute_prior(build_prior(model.prior), frame.rgb, frame.sparse, frame.intrinsics)
    assert np.allclose(frame.depth_pred, prior, atol=1e-5)
    u, v, z = frame.sample_pixels
    assert np.count_nonzero(np.isclose(frame.depth_pred[v, u], z, atol=1e-5)) >= 0.9 * z.size
    assert frame.log["ednet_checkpoint"] == str(ed)


def test_ma_plugin_and_wrong_architecture(checkpoints):
    ed, ma = checkpoints
    frame = _frame(seed=1)
    get("predict", "ma")(checkpoint=str(ma), device="cpu")(frame)
    assert frame.depth_pred.shape == (45, 61) and np.all(frame.depth_pred >= 0)
    with pytest.raises(DataError) as err:
        get("predict", "ma")(checkpoint=str(ed), device="cpu")(_frame())
    assert str(ed) in str(err.value) and "predict.ednet" in str(err.value)


def test_missing_checkpoint_names_the_file(tmp_path):
    with pytest.raises(DataError, match="nope.pt"):
        get("predict", "ednet")(checkpoint=str(tmp_path / "nope.pt"))(_frame())


@pytest.mark.data
@pytest.mark.skipif(not SHIPPED_EDNET.is_file(), reason="the shipped model is not in this checkout")
def test_shipped_model_beats_the_sample_mean_on_a_real_frame(nyu_dir):
    from depthkit.datasets import open_dataset

    frame = open_dataset(nyu_dir, limit=1)[0].to_frame(samples=200, seed=0)
    get("predict", "ednet")(device="cpu")(frame)
    _, _, z = frame.sample_pixels
    constant = np.full_like(frame.gt, z.mean())
    assert compute_metrics(frame.depth_pred, frame.gt)["mae"] < compute_metrics(constant, frame.gt)["mae"]


@pytest.mark.skipif(not SHIPPED_EDNET.is_file(), reason="the shipped model is not in this checkout")
def test_shipped_model_was_trained_by_the_shipped_config():
    """samples/nyu-ednet-train.yaml reproduces the shipped checkpoint's architecture and loss."""
    from depthkit.models.checkpoint import read_checkpoint
    from depthkit.models.net import normalise_spec
    from depthkit.training.config import load_config

    cfg = load_config(SHIPPED_EDNET.parents[1] / "nyu-ednet-train.yaml")
    stored = read_checkpoint(SHIPPED_EDNET)
    assert normalise_spec(cfg.model) == normalise_spec(stored["spec"])
    for key in ("loss", "alpha", "lr", "optimizer", "samples", "batch_size", "seed"):
        assert stored["config"][key] == getattr(cfg, key), key


GUIDED_PRIOR = [{"stage": "segment", "plugin": "felzenszwalb"},
                {"stage": "predict", "plugin": "guided", "params": {"use": "labels"}}]


@pytest.fixture
def guided_checkpoint(tmp_path):
    torch.manual_seed(0)
    spec = {"name": "ednet", "base_width": 4, "in_channels": 5, "residual": True, "confidence": True,
            "prior": GUIDED_PRIOR}
    return save_checkpoint(tmp_path / "guided.pt", DepthCompletionNet(spec))


def _pipeline(*stages):
    from depthkit.pipeline import Pipeline

    return Pipeline.from_data(list(stages))


def test_a_model_takes_the_prior_the_pipeline_feeds_it_and_refuses_another(guided_checkpoint):
    ed = {"stage": "predict", "plugin": "ednet", "params": {"checkpoint": str(guided_checkpoint), "device": "cpu"}}
    seg = {"stage": "segment", "plugin": "felzenszwalb"}
    guided = {"stage": "predict", "plugin": "guided", "params": {"use": "labels"}}
    fed = _pipeline(seg, guided, ed).run(_frame())
    alone = _pipeline(seg, guided).run(_frame())
    # an untrained residual model returns its prior: the guided prediction the pipeline fed it
    assert np.allclose(fed.depth_pred, alone.depth_pred, atol=1e-5)
    assert fed.aux["ednet_confidence"].shape == (45, 61)
    # with no predictor before it, the model computes the prior it was trained with itself
    own = _pipeline(ed).run(_frame())
    assert np.allclose(own.depth_pred, alone.depth_pred, atol=1e-5)
    # another predictor, or the same one with other parameters: one line naming both
    for feeding in ({"stage": "predict", "plugin": "linear"},
                    {"stage": "predict", "plugin": "guided", "params": {"use": "labels", "spacing": 2.0}}):
        with pytest.raises(DataError) as err:
            _pipeline(seg, feeding, ed).run(_frame())
        msg = str(err.value)
        assert "\n" not in msg and str(guided_checkpoint) in msg
        assert "trained on the prior segment.felzenszwalb(" in msg and "predict.guided(" in msg
        assert f"feeds it predict.{feeding['plugin']}(" in msg
    # the right predictor fed labels from another segmenter setting: refused too, naming the segmenter
    with pytest.raises(DataError, match=r"labels from segment.felzenszwalb\(min_size=50, scale=100"):
        _pipeline({"stage": "segment", "plugin": "felzenszwalb", "params": {"scale": 100}}, guided, ed).run(_frame())


def test_checkpoints_without_a_prior_key_keep_the_linear_prior(checkpoints):
    from depthkit.models.checkpoint import read_checkpoint

    ed, _ = checkpoints
    raw = torch.load(ed, weights_only=False)
    del raw["spec"]["prior"], raw["spec"]["confidence"]  # as written before the prior key existed
    torch.save(raw, ed)
    model, _ = load_model_fresh(ed)
    # the linear prior, resolved with today's defaults (robust: untrusted samples are not interpolated)
    assert model.prior == [{"stage": "predict", "plugin": "linear", "params": {"robust": True}}]
    frame = _pipeline({"stage": "predict", "plugin": "linear"}, {"stage": "predict", "plugin": "ednet",
                       "params": {"checkpoint": str(ed), "device": "cpu"}}).run(_frame())
    assert frame.depth_pred.shape == (45, 61) and read_checkpoint(ed)["spec"].get("prior") is None


def load_model_fresh(path):
    from depthkit.models.checkpoint import load_model

    return load_model(path)


def test_bad_checkpoint_files_and_devices_are_refused_before_any_stage(tmp_path):
    import pickle

    from depthkit.errors import UsageError
    from depthkit.pipeline import Pipeline

    class Evil:
        def __reduce__(self):
            return (open, (str(tmp_path / "PWNED"), "w"))

    (tmp_path / "evil.pt").write_bytes(pickle.dumps(Evil(), protocol=2))
    (tmp_path / "empty.pt").write_bytes(b"")
    rng = np.random.default_rng(0)
    sp = np.zeros((24, 32), np.float32)
    sp[rng.integers(0, 24, 30), rng.integers(0, 32, 30)] = 2.0

    def run(**params):
        f = Frame(rgb=np.zeros((24, 32, 3), np.uint8), sparse=sp, intrinsics=Intrinsics(30, 30, 15.5, 11.5, 32, 24))
        Pipeline.from_data([{"stage": "segment", "plugin": "felzenszwalb"},
                            {"stage": "predict", "plugin": "ednet", "params": params}]).run(f)
    for name, needle in (("evil.pt", "unreadable or corrupt"), ("empty.pt", "unreadable or corrupt")):
        with pytest.raises(DataError, match=needle):
            run(checkpoint=str(tmp_path / name), device="cpu")
    assert not (tmp_path / "PWNED").exists()  # weights_only: the pickle's code never ran
    with pytest.raises(UsageError, match="is a folder, not a file"):
        run(checkpoint=str(tmp_path), device="cpu")
    for device in ("cudaX", "gpu", "0"):  # cudaX passed the 'startswith cuda' check on a CUDA machine
        with pytest.raises(UsageError, match="expected auto, cpu, cuda or cuda:N"):
            run(device=device)
