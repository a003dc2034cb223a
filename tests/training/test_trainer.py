"""The trainer: overfitting 4 frames, save/load/resume, metrics files, config and device errors."""
from __future__ import annotations

import csv
import json
import time

import pytest
import torch

from depthkit.errors import DataError, UsageError
from depthkit.models.checkpoint import load_model
from depthkit.training.config import load_config
from depthkit.training.synthetic import SyntheticDataset
from depthkit.training.trainer import resolve_device, train

TINY = {"name": "ednet", "variant": 32, "base_width": 4}


def _cfg(tmp_path, **kw):
    cfg = {"out_dir": str(tmp_path / "run"), "model": TINY, "loss": "l1", "edges": None, "crop": [48, 32],
           "samples": 30, "batch_size": 4, "epochs": 2, "optimizer": "adam", "lr": 3e-3, "device": "cpu",
           "progress": False, "seed": 0}
    cfg.update(kw)
    return cfg


@pytest.mark.slow
def test_overfits_four_frames(tmp_path):
    data = SyntheticDataset(4, width=48, height=32, scenes=1)
    cfg = _cfg(tmp_path, epochs=40, batch_size=4, augment=False, val_fraction=0.0, lr=1e-2, lr_step=20, lr_gamma=0.5)
    t0 = time.perf_counter()
    result = train(cfg, dataset=data)
    seconds = time.perf_counter() - t0
    losses = [r["train_loss"] for r in result["rows"]]
    assert seconds < 120
    assert losses[-1] < losses[0] / 5, losses[::10]


def test_save_load_resume_and_metrics_files(tmp_path, capsys):
    data = SyntheticDataset(8, width=56, height=40)
    first = train(_cfg(tmp_path, epochs=2), dataset=data)
    run = tmp_path / "run"
    assert (run / "last.pt").is_file() and (run / "best.pt").is_file()
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [1, 2] and float(rows[0]["val_mae"]) > 0
    meta = json.loads((run / "metrics.json").read_text())
    assert meta["train_frames"] == 4 and meta["val_frames"] == 4 and len(meta["epochs"]) == 2  # scene-wise split
    model, info = load_model(run / "last.pt", expect="ednet")
    assert info["epoch"] == 2 and model.spec["base_width"] == 4

    resumed = train(_cfg(tmp_path, epochs=3), dataset=data, resume=True)
    assert [r["epoch"] for r in resumed["rows"]] == [1, 2, 3]
    assert resumed["rows"][:2] == first["rows"]
    # resuming reproduces an uninterrupted run exactly (same RNG, optimiser and schedule state)
    straight = train(_cfg(tmp_path, epochs=3, out_dir=str(tmp_path / "straight")), dataset=data)
    assert straight["weights_checksum"] == pytest.approx(resumed["weights_checksum"], rel=1e-6)

    with pytest.raises(DataError, match="differs"):
        train(_cfg(tmp_path, epochs=4, model={**TINY, "base_width": 8}), dataset=data, resume=True)


def test_resume_from_a_checkpoint_written_before_a_spec_key_existed(tmp_path):
    data = SyntheticDataset(4, width=48, height=32)
    train(_cfg(tmp_path, epochs=1), dataset=data)
    path = tmp_path / "run" / "last.pt"
    raw = torch.load(path, weights_only=False)
    del raw["spec"]["skips"]  # as written by depthkit before EDNet's `skips` option
    torch.save(raw, path)
    resumed = train(_cfg(tmp_path, epochs=2), dataset=data, resume=True)
    assert [r["epoch"] for r in resumed["rows"]] == [1, 2]


def test_edge_loss_five_channels_and_sample_range(tmp_path):
    data = SyntheticDataset(4, width=56, height=40)
    cfg = _cfg(tmp_path, epochs=1, loss="edge_l1", alpha=100.0, edges={"segment": "felzenszwalb", "edge": "canny"},
               samples=[10, 40], model={**TINY, "in_channels": 5, "residual": True})
    result = train(cfg, dataset=data)
    assert result["rows"][0]["train_loss"] > 0
    assert any((tmp_path / "run" / "edge_cache").rglob("*.npy"))
    model, _ = load_model(tmp_path / "run" / "best.pt")
    assert model.uses_prior and model.residual


def test_unknown_config_key_names_key_and_file(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("epochs: 2\nlearning_rate: 0.1\n")
    with pytest.raises(UsageError) as err:
        load_config(path)
    msg = str(err.value)
    assert "learning_rate" in msg and str(path) in msg and "\n" not in msg
    path.write_text("model: {name: ednet, phii: 1}\n")
    with pytest.raises(UsageError, match="phii"):
        load_config(path)
    path.write_text("augment: {scale: [1, 2], rotate: 3}\n")
    with pytest.raises(UsageError, match="rotate"):
        load_config(path)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error on a machine without CUDA")
def test_cuda_without_cuda_is_a_one_line_error(tmp_path):
    with pytest.raises(UsageError) as err:
        resolve_device("cuda")
    assert "CUDA is not available" in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(UsageError, match="cuda"):
        train(_cfg(tmp_path, device="cuda"), dataset=SyntheticDataset(4))


def test_data_key_required_without_a_dataset(tmp_path):
    with pytest.raises(UsageError, match="data"):
        train(_cfg(tmp_path))


def test_max_minutes_stops_between_epochs(tmp_path):
    result = train(_cfg(tmp_path, epochs=5, max_minutes=1e-6), dataset=SyntheticDataset(8, width=56, height=40))
    assert result["last_epoch"] == 1 and len(result["rows"]) == 1



@pytest.mark.data
@pytest.mark.slow
def test_residual_model_fits_real_frames_at_the_shipped_lr(nyu_train_dir):
    """5 channels, residual over the linear prior, Adam 3e-4 (the shipped config) fits 4 real frames.

    Regression test: at lr 1e-3 the zero-initialised head (output gain = depth_scale, 10 m)
    oscillated and the network stayed within a millimetre of its prior for 9 epochs.
    Samples are fixed here (validation-style draws); with samples redrawn every step the
    same network does not get below its prior in 160 steps (benchmarks/ednet_diagnosis.md).
    """
    from depthkit.datasets import open_dataset
    from depthkit.models.net import DepthCompletionNet
    from depthkit.training.config import config_from_dict
    from depthkit.training.data import FrameBatches
    from depthkit.training.overfit import fit_fixed_batch

    source = open_dataset(nyu_train_dir, protocol="none")
    spec = {"name": "ednet", "variant": 32, "base_width": 16, "in_channels": 5, "residual": True}
    cfg = config_from_dict({"data": "unused", "model": spec, "crop": [152, 112], "samples": 100, "augment": False})
    items = FrameBatches(source, [0, 200, 400, 600], cfg, False, None, True)
    batch = {k: torch.stack([items[i][k] for i in range(4)]) for k in ("rgb", "sparse", "gt", "prior")}
    torch.manual_seed(0)
    prior_loss, fitted = fit_fixed_batch(DepthCompletionNet(spec), batch, steps=90, lr=3e-4)  # 0.38x at 90
    assert fitted < 0.6 * prior_loss, (fitted, prior_loss)


def test_guided_prior_confidence_model_trains_from_the_shared_prior_cache(tmp_path):
    """A prior-fed model fills the cache once (K draws per frame + validation) and a second run reuses it."""
    prior = [{"stage": "segment", "plugin": "felzenszwalb"},
             {"stage": "predict", "plugin": "guided", "params": {"use": "labels"}}]
    model = {**TINY, "in_channels": 5, "residual": True, "confidence": True, "prior": prior,
             "normalisation": {"depth_scale": "median"}}
    data = SyntheticDataset(6, width=56, height=40)
    cfg = _cfg(tmp_path, epochs=2, model=model, samples=[10, 40], samples_dist="log", prior_draws=2,
               prior_cache=str(tmp_path / "cache"), loss_space="relative", confidence_weight=0.1, lr=1e-3)
    result = train(cfg, dataset=data)
    meta = json.loads((tmp_path / "run" / "metrics.json").read_text())
    folder = meta["prior_cache"]["folder"]
    assert meta["prior"][-1]["plugin"] == "guided" and len(list((tmp_path / "cache").rglob("*.d*.npz"))) == 3 * 2
    assert len(list((tmp_path / "cache").rglob("*.val.npz"))) == 3
    assert all(r["train_loss"] > 0 and r["val_mae"] > 0 for r in result["rows"])
    loaded, _ = load_model(tmp_path / "run" / "best.pt")
    assert loaded.prior == meta["prior"] and loaded.confidence
    again = train({**cfg, "out_dir": str(tmp_path / "again"), "epochs": 1}, dataset=data)
    assert json.loads((tmp_path / "again" / "metrics.json").read_text())["prior_cache"]["folder"] == folder
    assert again["rows"][0]["train_loss"] == pytest.approx(result["rows"][0]["train_loss"])


def test_bad_prior_and_sampling_settings_are_one_line_errors(tmp_path):
    for bad, match in (({"prior_draws": -1}, "prior_draws"), ({"samples_dist": "normal"}, "samples_dist"),
                       ({"samplers": {"sonar": 1}}, "sonar"), ({"confidence_weight": 0.1}, "confidence"),
                       ({"model": {**TINY, "prior": ["predict.guided"]}}, "in_channels: 5"),
                       ({"model": {**TINY, "in_channels": 5, "residual": True, "prior": ["predict.nope"]}}, "nope")):
        with pytest.raises(UsageError, match=match) as err:
            train(_cfg(tmp_path, **bad), dataset=SyntheticDataset(4))
        assert "\n" not in str(err.value)


@pytest.mark.slow
def test_blend_model_with_aux_inputs_trains_and_predicts_from_its_checkpoint(tmp_path):
    """aux_inputs reach the batches (whole-crop channels cut with the patch), the checkpoint and predict_depth."""
    import numpy as np

    from depthkit.models.inference import predict_depth
    from depthkit.models.prior import aux_inputs

    model = {**TINY, "in_channels": 5, "residual": True, "prior": ["predict.guided"], "head": "blend",
             "aux_inputs": ["linear", "nearest", "distance"], "normalisation": {"depth_scale": "median"}}
    data = SyntheticDataset(6, width=56, height=40)
    cfg = _cfg(tmp_path, epochs=1, model=model, samples=[10, 40], prior_draws=2, patch=[32, 24],
               prior_cache=str(tmp_path / "cache"), lr=1e-3)
    result = train(cfg, dataset=data)
    assert result["rows"][0]["val_mae"] > 0
    loaded, _ = load_model(tmp_path / "run" / "best.pt")
    assert loaded.aux_inputs == ["linear", "nearest", "distance"] and loaded.candidates == [0, 1]
    sample = data[0]
    frame = sample.to_frame(samples=30, seed=0)
    depth = predict_depth(loaded, frame.rgb, frame.sparse)
    assert depth.shape == frame.sparse.shape and np.all(np.isfinite(depth))
    # a training item's aux channels are those of its whole-crop samples, cut with the same patch as the rest
    from depthkit.training.config import config_from_dict
    from depthkit.training.data import FrameBatches
    from depthkit.training.priors import cache_for_config

    full = config_from_dict({**cfg, "patch": None})
    items = FrameBatches(data, [0, 1], full, True, None, True, cache_for_config(full, loaded.prior))
    item = items[0]
    np.testing.assert_array_equal(item["aux"].numpy(), aux_inputs(item["sparse"][0].numpy(), model["aux_inputs"]))


def test_init_starts_from_a_checkpoint_with_a_fresh_optimiser(tmp_path):
    data = SyntheticDataset(8, width=56, height=40)
    first = train(_cfg(tmp_path, epochs=1), dataset=data)
    init = str(tmp_path / "run" / "best.pt")
    # epoch 1 of a run started from the checkpoint begins where that checkpoint ended, so its first
    # validation differs from a run from scratch, and its own epoch count starts at 1
    tuned = train(_cfg(tmp_path, epochs=1, out_dir=str(tmp_path / "tuned"), init=init), dataset=data)
    scratch = train(_cfg(tmp_path, epochs=1, out_dir=str(tmp_path / "scratch")), dataset=data)
    assert [r["epoch"] for r in tuned["rows"]] == [1]
    assert scratch["weights_checksum"] == pytest.approx(first["weights_checksum"], rel=1e-9)
    assert tuned["weights_checksum"] != pytest.approx(scratch["weights_checksum"], rel=1e-9)
    with pytest.raises(DataError, match="init needs the same architecture") as err:
        train(_cfg(tmp_path, out_dir=str(tmp_path / "other"), init=init, model={**TINY, "base_width": 8}), dataset=data)
    assert "\n" not in str(err.value)
    with pytest.raises(DataError, match="nope.pt"):
        train(_cfg(tmp_path, out_dir=str(tmp_path / "missing"), init=str(tmp_path / "nope.pt")), dataset=data)
    with pytest.raises(UsageError, match="init"):
        train(_cfg(tmp_path, init=3), dataset=data)
