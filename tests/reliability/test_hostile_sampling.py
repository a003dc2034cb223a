"""Hostile sparse-input simulation settings (`--noise`, samplers, protocols): each case was accepted with a silently
wrong result, or refused with a line that named the wrong value, before.

The frames are built here, a few pixels large, or are the shipped samples/room; a refusal is one line naming
`--noise`, exit 2, and no --out left.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cli_result import one_line
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames

from depthkit.camera import Intrinsics
from depthkit.cli.main import main
from depthkit.datasets import open_dataset
from depthkit.errors import UsageError
from depthkit.noise import apply_noise, parse_noise

ROOM = Path(__file__).resolve().parents[2] / "samples" / "room.yaml"
H, W = 16, 20
GT = np.where(np.arange(W)[None, :] < 10, 1.0, 2.0).astype(np.float32).repeat(H, 0)
K = Intrinsics(20.0, 20.0, 10.0, 8.0, W, H)
SP = np.where((np.arange(H)[:, None] % 3 == 0) & (np.arange(W)[None, :] % 3 == 0), GT, 0.0).astype(np.float32)


def run_room(tmp_path: Path, *extra: str):
    args = ["-q", "run", str(ROOM), "--no-meshes", "--no-preview", "--set", "deform.iterations=1",
            "--out", str(tmp_path / "out"), *extra]
    return CliRunner().invoke(main, args)


@pytest.mark.parametrize("text", ["relative:0_05", "relative:1_0", "relative:\u0661", "outliers:\uff10.1"])
def test_a_parameter_that_is_not_an_ascii_decimal_is_refused(text):
    """float() reads "0_05" as 5 and "1_0" as 10 (σ 100 times the 0.05 meant), and Arabic-Indic or full-width digits
    as numbers: all were accepted. depthkit takes ASCII decimals only."""
    raw = text.split(":", 1)[1]
    with pytest.raises(UsageError, match=rf"^--noise {text.split(':')[0]}: parameters must be numbers, got '{raw}'$"):
        parse_noise(text)
    assert parse_noise(" Relative : +5e-2 ").text == "relative:0.05"  # spaces, case, a sign and an exponent still do


def test_the_recorded_noise_text_is_the_value_applied():
    """`NoiseSpec.text` wrote 6 significant digits: outliers:0.9999999 was recorded as outliers:1, which the frame's
    own parse then refused ('expected a fraction in [0, 1), got 1': exit 2 for an accepted value), and
    relative:0.05000001 was applied and recorded as relative:0.05 (the resume key could not tell the two apart)."""
    assert parse_noise("outliers:0.9999999").text == "outliers:0.9999999"
    assert parse_noise("relative:0.05000001").text == "relative:0.05000001"
    assert parse_noise("relative:0.05000001").models[0].params == (0.05000001,)
    assert parse_noise("parallax:0.08").text == "parallax:0:-0.08:0"  # short values stay short
    for text in ("outliers:0.9999999", "relative:0.05000001", "quantize:1.0000001e-06"):
        assert parse_noise(parse_noise(text).text) == parse_noise(text)
    with pytest.raises(UsageError, match=r"expected an offset in metres within ±10, got 10\.0000001$"):
        parse_noise("parallax:10.0000001")  # the message named the value as 10


def test_an_outlier_fraction_just_below_one_runs_and_is_recorded_as_given(tmp_path):
    res = run_room(tmp_path, "--samples", "40", "--noise", "outliers:0.9999999")
    assert res.exit_code == 0, res.output
    sampling = json.loads((tmp_path / "out" / "metrics.json").read_text())["sampling"]
    assert sampling == {"sampler": "random", "samples": 40, "seed": 0, "noise": "outliers:0.9999999"}


@pytest.mark.parametrize("text", ["relative:0.5,parallax:0.1", "outliers:0.5,parallax", "parallax,parallax:0.2"])
def test_parallax_after_another_model_is_refused(text):
    """parallax resamples the samples from the ground truth: a model before it was applied and then thrown away
    (relative:0.5,parallax:0.1 gave exactly parallax:0.1's samples, and outliers' mask marked the wrong pixels)."""
    with pytest.raises(UsageError, match=r"^--noise: parallax must be the first model, and only once \(it is model 2"):
        parse_noise(text)
    first = apply_noise(SP, "parallax:0.1", seed=0, gt=GT, intrinsics=K)
    after = apply_noise(SP, "parallax:0.1,relative:0.5", seed=0, gt=GT, intrinsics=K)  # first: the others apply
    assert not np.array_equal(first, after) and np.array_equal(first > 0, after > 0)


def test_parallax_after_another_model_is_one_line_at_the_command_line(tmp_path):
    one_line(run_room(tmp_path, "--samples", "40", "--noise", "relative:0.05,parallax:0.1"), 2,
             "--noise: parallax must be the first model")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["evaluate", "batch"])
def test_a_negative_seed_is_refused_by_evaluate_and_batch(tmp_path, command):
    """evaluate/batch --seed -1 ran, exit 0, recording seed -1, with the samples of seed 2**64 - 1 (the per-frame seed
    read -1 as its low 64 bits); run --seed -1 and the Python API refuse it."""
    ds = write_gradient_frames(tmp_path / "ds", 1, 12, 9)
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    res = CliRunner().invoke(main, ["-q", command, str(tmp_path / "linear.yaml"), "--dataset", str(ds), "--samples",
                                    "5", "--seed", "-1", "--out", str(tmp_path / "out")])
    one_line(res, 2, "--seed", "-1 is out of range: expected at least 0")
    assert not (tmp_path / "out").exists()
    sample = open_dataset(ds)[0]
    with pytest.raises(UsageError, match=r"^seed: expected an integer ≥ 0, got -1$"):
        sample.to_frame(samples=5, seed=-1)
    assert sample.to_frame(samples=5, seed=2**64 - 1).aux["sampling"]["seed"] == 2**64 - 1


def test_run_refuses_a_seed_that_seeds_nothing(tmp_path):
    """run --seed 7 with the pipeline's own sparse input (no --sampler, --samples or --noise): exit 0, the seed
    ignored and recorded nowhere (metrics.json sampling: null)."""
    one_line(run_room(tmp_path, "--seed", "7"), 2,
             "--seed 7: seeds --sampler, --samples or --noise, and none was given")
    assert not (tmp_path / "out").exists()
