"""Hostile `depthkit train` runs, resumes and configs, in process (CliRunner, tiny folders): each was a defect.

- a learning rate that blows the weights up in one step wrote last.pt (validation mae NaN) and said "trained 1
  epoch(s); best n/a" with exit 0: a NaN checkpoint as a success;
- a checkpoint whose training state is damaged (best, rows, RNG, optimiser groups) was an internal error on
  --resume, and --resume silently kept the checkpoint's lr, lr_step, momentum… over the config's (--set lr=…
  after a divergence did nothing); another optimiser was a KeyError;
- `lr: 1e-3` (PyYAML's YAML 1.1 reads it as text) was refused as "got '1e-3'"; epochs 10**12 ran for ever;
  noise parallax passed the config check and failed on the first batch, saying the dataset had no depth;
- metrics.json of a run stopped early (Ctrl-C, max_minutes) looked like a finished one;
- a frame error in a DataLoader worker (workers: 1) came out as torch's "Caught DataError in DataLoader worker
  process 0." and the worker's traceback; seed -1 (config) and run --seed -1 were internal errors;
- batch_size 1 dropped every batch (the rule against a last batch of one image) and "trained" with loss 0; one
  image of a crop whose deepest feature map is 1x1 (in training or bn_recalibrate) was an internal error
  (BatchNorm's ValueError);
- an edge_cache / prior_cache that is a file, or an out_dir mkdir refuses (/proc), gave a bare OSError text;
- a model of billions of parameters (base_width 1024: 30 GB of weights), or batches of 4096x4096 crops, were built
  and killed for memory.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames

from depthkit.cli.main import main

W, H = 48, 36
CONFIG = {"model": {"name": "ednet", "variant": 32, "base_width": 4}, "loss": "l1", "edges": None,
          "crop": [48, 32], "samples": 30, "batch_size": 2, "epochs": 1, "optimizer": "sgd", "lr": 0.003,
          "device": "cpu", "progress": False, "seed": 0, "threads": 1}


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """Four 48x36 frames of tilted planes (rgb/, depth/ in mm, intrinsics.json)."""
    ds = write_gradient_frames(tmp_path_factory.mktemp("hostile-train") / "frames", 4, W, H)
    return ds


@pytest.fixture(scope="module")
def config(data) -> Path:
    path = data.parent / "train.yaml"
    path.write_text(yaml.safe_dump({**CONFIG, "data": str(data)}))
    return path


@pytest.fixture(scope="module")
def run(config, tmp_path_factory) -> Path:
    """A finished one-epoch run (last.pt with its training state)."""
    out = tmp_path_factory.mktemp("run") / "r"
    assert cli("train", config, "--out", out)[0] == 0
    return out


def cli(*args: object) -> tuple[int, str]:
    res = CliRunner().invoke(main, ["-q", *map(str, args)], catch_exceptions=False)
    return res.exit_code, res.stderr


def one_line(code_err: tuple[int, str], code: int, needle: str) -> str:
    lines = [line for line in code_err[1].splitlines() if line.strip()]
    assert code_err[0] == code and len(lines) == 1, code_err
    assert lines[0].startswith("depthkit: error:") and needle in lines[0], lines[0]
    return lines[0]


def test_a_diverging_run_stops_naming_the_step_and_saves_nothing(config, tmp_path) -> None:
    out = tmp_path / "div"
    line = one_line(cli("train", config, "--set", "lr=1e12", "--out", out), 1,
                    "training diverged at epoch 1, step 1 of 1")
    assert "no checkpoint was written" in line and not out.exists()


def test_a_frame_error_in_a_dataloader_worker_is_its_own_line(data, tmp_path) -> None:
    import shutil

    from depthkit.io.images import write_depth_png

    zero = tmp_path / "zero"
    shutil.copytree(data, zero)
    for png in (zero / "depth").iterdir():
        write_depth_png(png, np.zeros((H, W), np.float32))
    cfg = tmp_path / "zero.yaml"
    cfg.write_text(yaml.safe_dump({**CONFIG, "data": str(zero), "workers": 1}))
    line = one_line(cli("train", cfg, "--out", tmp_path / "o"), 1, "no valid ground truth inside the 48x32 crop")
    assert "Caught" not in line and "worker" not in line
    assert not (tmp_path / "o").exists()


def test_resume_from_best_pt_says_to_use_last_pt(run, config, tmp_path) -> None:
    one_line(cli("train", config, "--resume-from", run / "best.pt", "--out", tmp_path / "o"), 1,
             "resume from the run's last.pt")


def test_batch_size_one_trains(config, tmp_path) -> None:
    out = tmp_path / "b1"
    assert cli("train", config, "--set", "batch_size=1", "--out", out)[0] == 0
    assert json.loads((out / "metrics.json").read_text())["epochs"][0]["train_loss"] > 0


@pytest.mark.parametrize("setting", ["batch_size=1", "bn_recalibrate=1"])
def test_one_image_too_small_for_batchnorm_is_one_line(config, tmp_path, setting) -> None:
    out = tmp_path / "tiny"
    one_line(cli("train", config, "--set", setting, "--set", "crop=[8, 8]", "--out", out), 2,
             "the network's deepest feature map is 1x1, too small for BatchNorm")
    assert not out.exists()


def _damaged(run: Path, tmp_path: Path, edit) -> Path:
    data = torch.load(run / "last.pt", weights_only=True)
    edit(data["training_state"])
    path = tmp_path / "damaged.pt"
    torch.save(data, path)
    return path


@pytest.mark.parametrize("edit,needle", [
    (lambda ts: ts.update(best="abc"), "'best' must be a number"),
    (lambda ts: ts.update(rows="abc"), "'rows' is missing or not a list"),
    (lambda ts: ts.update(rows=[]), "0 metrics row(s) for 1 epoch(s)"),
    (lambda ts: ts.pop("torch_rng"), "'torch_rng' is missing"),
    (lambda ts: ts.update(torch_rng=torch.zeros(3, dtype=torch.uint8)), "random-generator state does not fit"),
    (lambda ts: ts.update(optimizer={"state": {}, "param_groups": []}), "optimiser state does not fit"),
])
def test_a_damaged_training_state_is_one_line_on_resume(run, config, tmp_path, edit, needle) -> None:
    bad = _damaged(run, tmp_path, edit)
    out = tmp_path / "res"
    line = one_line(cli("train", config, "--set", "epochs=2", "--resume-from", bad, "--out", out), 1, needle)
    assert str(bad) in line and not out.exists()


def test_resume_takes_the_configs_learning_rate_and_refuses_another_optimiser(run, config, tmp_path) -> None:
    import shutil

    out = tmp_path / "r"
    shutil.copytree(run, out)
    one_line(cli("train", config, "--out", out, "--resume", "--set", "epochs=2", "--set", "optimizer=adam"), 2,
             "was trained with sgd; --resume continues it with sgd")
    assert cli("train", config, "--out", out, "--resume", "--set", "epochs=2", "--set", "lr=1e-4")[0] == 0
    meta = json.loads((out / "metrics.json").read_text())
    assert [r["lr"] for r in meta["epochs"]] == [0.003, 1e-4] and meta["finished"] is True


def test_a_run_stopped_early_is_not_marked_finished(config, tmp_path) -> None:
    out = tmp_path / "early"
    assert cli("train", config, "--out", out, "--set", "epochs=3", "--set", "max_minutes=1e-9")[0] == 0
    meta = json.loads((out / "metrics.json").read_text())
    assert meta["epochs_done"] == 1 and meta["finished"] is False


@pytest.mark.parametrize("override,needle", [
    ("epochs=1000000000000", "epochs must be at most 10000"),
    ("noise=parallax:0.1", "noise: parallax is not available in training"),
    ("lr=1e-x", "lr must be a finite number > 0, got '1e-x'"),
    ("seed=-1", "seed must be an integer from 0 to 2**63 - 1"),
    ("model={name: ednet, base_width: 512}", "parameters, above the 500 M a training run allows"),
    ("crop=[4096, 4096]", "batch_size 2 of 4096x4096 crops is 34 M pixels a step, above 32 M"),
    ("seed=100000000000000000000000000", "seed must be an integer from 0"),
])
def test_config_values_refused_before_any_work(config, tmp_path, override, needle) -> None:
    out = tmp_path / "o"
    one_line(cli("train", config, "--set", override, "--out", out), 2, needle)
    assert not out.exists()


def test_an_out_dir_that_cannot_be_made_is_one_line(config) -> None:
    """/proc passes the permission check (as root) but refuses mkdir: was 'depthkit: error: /proc/…: No such file or
    directory' without naming out_dir."""
    one_line(cli("train", config, "--out", "/proc/depthkit-test-run"), 2,
             "out_dir /proc/depthkit-test-run: cannot")  # create the folder (root), or write in /proc


@pytest.mark.parametrize("key", ["edge_cache", "prior_cache"])
def test_a_cache_folder_that_is_a_file_is_one_line(config, tmp_path, key) -> None:
    """Was '…/073247a244: Not a directory' (a sub-folder's OSError, no field named) once the run had started."""
    out = tmp_path / "o"
    one_line(cli("train", config, "--set", f"{key}={config}", "--out", out), 2,
             f"{key} {config}: exists and is not a folder")
    assert not out.exists()


def test_exponent_notation_is_a_number() -> None:
    from depthkit.training.config import config_from_dict

    cfg = config_from_dict({**CONFIG, "lr": "1e-3", "weight_decay": "5E-4", "max_minutes": "1.5e+1"})
    assert (cfg.lr, cfg.weight_decay, cfg.max_minutes) == (1e-3, 5e-4, 15.0)


def test_run_refuses_a_negative_seed(tmp_path) -> None:
    room = Path(__file__).resolve().parents[2] / "samples" / "room"
    pipe = tmp_path / "lin.yaml"
    pipe.write_text("stages:\n  - {stage: predict, plugin: linear}\n")
    one_line(cli("run", pipe, "--rgb", room / "rgb.png", "--gt", room / "depth.png", "--intrinsics",
                 room / "intrinsics.json", "--samples", 50, "--seed", -1, "--out", tmp_path / "o"), 2, "--seed")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("noise,needle", [
    ("parallax:10", "no sample is left"),
    ("quantize:50", "the step is larger than every sample depth"),
])
def test_noise_that_leaves_no_information_is_one_line(tmp_path, noise, needle) -> None:
    """parallax:10 (a sensor 10 m above, seeing none of the scene) was an IndexError; quantize:50 on a 4 m room made
    every sample 50 m and succeeded."""
    room = Path(__file__).resolve().parents[2] / "samples" / "room"
    pipe = tmp_path / "lin.yaml"
    pipe.write_text("stages:\n  - {stage: predict, plugin: linear}\n")
    out = tmp_path / "out"
    one_line(cli("run", pipe, "--rgb", room / "rgb.png", "--gt", room / "depth.png", "--intrinsics",
                 room / "intrinsics.json", "--samples", 50, "--noise", noise, "--out", out), 1 if "sample is" in
             needle else 2, needle)
    assert not out.exists()
