"""Hostile `depthkit train` configs and datasets (round 44), real tiny trainings (CliRunner and the Python API, 48x36
frames, one epoch): each case was a defect before (the docstring of each test says how).

- `crop` larger than the frames (the shipped 304x228 on 48x36 frames, or a crop fitting some frames of a dataset of
  mixed sizes but not the others): exit 0, "trained 1 epoch(s); best val_mae 7.1": every crop was mostly black
  padding without ground truth, the network trained and was validated on it without a word. Now one line naming
  `crop`, the frame and its size, exit 2, no --out left and the dataset unchanged;
- `val_fraction` 0.2 (the default) on a dataset of one scene (a TUM sequence, a one-frame folder): a scene is never
  split, so nothing was held out; the run trained without validation ("best n/a", best.pt by the training loss)
  without a word. Now one warning line says so and how to say it on purpose (val_fraction: 0), which stays silent;
- `max_minutes` stopping a run before its last epoch, with `progress: false` (or -q): the only line was "trained 1
  epoch(s); best …", as of a finished run of 1 epoch. It says "trained 1 epoch(s) of 3 (stopped by max_minutes …;
  raise it and --resume to train on)" now, and `train()`'s result has `stopped`;
- `init:` (or --resume) from a checkpoint of the other model (Ma et al.'s ResNet for an EDNet config) or another
  base_width: "its model spec differs from the config's 'model'", naming neither side. The line names the keys that
  differ and both values ("name ma there, ednet in the config"; "base_width 4 there, 8 in the config").
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest
import yaml
from cli_frames import digest
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames, write_sequence

from depthkit.cli.main import main

CONFIG = {"model": {"name": "ednet", "variant": 32, "base_width": 4}, "loss": "l1", "edges": None,
          "crop": [48, 32], "samples": 30, "batch_size": 2, "epochs": 1, "optimizer": "sgd", "lr": 0.003,
          "device": "cpu", "progress": False, "seed": 0, "threads": 1}


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """Four 48x36 frames of tilted planes, each its own scene."""
    return write_gradient_frames(tmp_path_factory.mktemp("train44") / "frames", 4)


def _config(tmp_path: Path, data: Path, **extra: object) -> Path:
    path = tmp_path / "train.yaml"
    path.write_text(yaml.safe_dump({**CONFIG, "data": str(data), **extra}))
    return path


def cli(*args: object, quiet: bool = True):
    return CliRunner().invoke(main, [*(["-q"] if quiet else []), *map(str, args)], catch_exceptions=False)


def _mixed(tmp_path: Path, data: Path) -> Path:
    """`data` with its first two frames replaced by 64x48 ones (per-frame intrinsics)."""
    import shutil

    mixed = tmp_path / "mixed"
    shutil.copytree(data, mixed)
    big = write_gradient_frames(tmp_path / "big", 2, 64, 48)
    meta = json.loads((mixed / "intrinsics.json").read_text())
    meta["frames"] = {}
    for stem in ("0000", "0001"):
        for kind in ("rgb", "depth"):
            shutil.copy(big / kind / f"{stem}.png", mixed / kind / f"{stem}.png")
        meta["frames"][stem] = {"fx": 40.0, "fy": 40.0, "cx": 31.5, "cy": 23.5, "width": 64, "height": 48}
    (mixed / "intrinsics.json").write_text(json.dumps(meta))
    return mixed


@pytest.mark.parametrize("mixed", [False, True])
def test_a_crop_larger_than_the_frames_is_refused(data, tmp_path, mixed) -> None:
    """Was exit 0: the crops padded with black (no ground truth there) and trained on."""
    ds = _mixed(tmp_path, data) if mixed else data
    crop = [64, 48] if mixed else [304, 228]
    before, out = digest(ds), tmp_path / "out"
    line = one_line(cli("train", _config(tmp_path, ds, crop=crop), "--out", out), 2,
                    f"crop [{crop[0]}, {crop[1]}]: larger than frame", "(48x36)", "at most [48, 36]")
    assert not out.exists() and digest(ds) == before, line


def test_a_mixed_size_dataset_trains_on_a_crop_within_every_frame(data, tmp_path) -> None:
    out = tmp_path / "out"
    assert cli("train", _config(tmp_path, _mixed(tmp_path, data)), "--out", out).exit_code == 0
    assert json.loads((out / "metrics.json").read_text())["epochs"][0]["val_mae"] > 0


def test_val_fraction_on_one_scene_says_nothing_was_held_out(tmp_path, caplog) -> None:
    """Was silent: a TUM sequence (one scene) trained without validation, best.pt by the training loss."""
    from depthkit.training.trainer import train

    seq, _ = write_sequence(tmp_path, 4)
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        result = train({**CONFIG, "data": str(seq), "out_dir": str(tmp_path / "run")})
    said = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(said) == 1 and "val_fraction 0.2 holds out no frame" in said[0] and "are one scene" in said[0], said
    assert "set val_fraction: 0" in said[0] and result["last_epoch"] == 1
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        train({**CONFIG, "data": str(seq), "out_dir": str(tmp_path / "quiet"), "val_fraction": 0})
    assert not [r for r in caplog.records if "val_fraction" in r.getMessage()]


def test_the_cli_warns_once_for_a_one_frame_dataset(tmp_path, caplog) -> None:
    ds = write_gradient_frames(tmp_path / "one", 1)
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        res = cli("train", _config(tmp_path, ds), "--out", tmp_path / "out", quiet=False)
    said = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert res.exit_code == 0 and len(said) == 1 and "the 1 frame(s) of" in said[0], (res.output, said)


def test_a_max_minutes_stop_is_said_in_the_summary_line(data, tmp_path) -> None:
    """Was "trained 1 epoch(s); best …" for a config of 3 epochs cut by max_minutes."""
    out = tmp_path / "out"
    res = cli("train", _config(tmp_path, data, epochs=3, max_minutes=1e-7), "--out", out)
    assert res.exit_code == 0 and "trained 1 epoch(s) of 3 (stopped by max_minutes 1e-07" in res.stdout, res.stdout
    assert "--resume to train on" in res.stdout
    assert json.loads((out / "metrics.json").read_text())["finished"] is False
    full = cli("train", _config(tmp_path, data), "--out", tmp_path / "full")
    assert full.stdout.startswith("trained 1 epoch(s); best") and "stopped" not in full.stdout


@pytest.mark.parametrize(("model", "said"), [
    ({"name": "ma", "layers": 18}, "(name ednet there, ma in the config;"),
    ({"name": "ednet", "variant": 32, "base_width": 8}, "(base_width 4 there, 8 in the config)"),
])
def test_init_from_another_architecture_names_what_differs(data, tmp_path, model, said) -> None:
    """Was "its model spec differs from the config's 'model' (init needs the same architecture)" only."""
    first = tmp_path / "first"
    assert cli("train", _config(tmp_path, data), "--out", first).exit_code == 0
    out = tmp_path / "out"
    cfg = _config(tmp_path, data, model=model, init=str(first / "best.pt"))
    one_line(cli("train", cfg, "--out", out), 1, f"checkpoint {first / 'best.pt'}: its model spec differs", said,
             "init needs the same architecture")
    assert not out.exists()
