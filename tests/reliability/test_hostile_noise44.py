"""Hostile noise models and sampler settings (round 44): each case was a defect before, through the command line in
process (CliRunner) or the Python API; a refusal is one line naming the option or argument, no --out left and the
inputs unchanged.

- `parse_noise` / `apply_noise` / `complete(noise=...)` given a `NoiseSpec` built by hand took it unchecked:
  `NoiseModel("relative", (-5.0,))` was applied (samples 28 m off on a 2 m plane), a `"bogus"` model ran as no noise
  and was recorded as `bogus:1`, `NoiseModel("parallax", (0.1,))` put the sensor at (0.1, 0.1, 0.1) m; a hand-built
  spec is now checked as its text is (the same one-line UsageErrors) and parallax's one height reads as documented;
- `parallax:0` was recorded as `parallax:0:-0:0` and `relative:-0` as `relative:-0` (one setting, two texts in the
  summaries and the resume key): a zero is recorded as 0;
- `depthkit.complete(seed=7)` without `noise` was taken and seeded nothing (`run --seed 7` without --noise is refused):
  now a UsageError naming `seed`; seed=N with noise, and no seed at all, run as before;
- `run --sparse F --noise none --seed 7`, `run --sparse F --sampler dataset --seed 7` and `evaluate/batch --sampler
  dataset --seed 7` (no --samples, no --noise) ran, exit 0, the seed recorded and changing nothing: now one line
  naming --seed, exit 2; `run --noise none` alone records no sampling, as no --noise does (it recorded a dataset
  sampler and seed 0);
- `train --resume --noise B` (or another --sampler) on a run trained with noise A went on without a word: the new
  epochs were validated on other samples than the old ones (best.pt compared the two) and metrics.json recorded noise
  B for every epoch; now one line naming `noise` (or `sampler`), exit 2, the run folder unchanged;
- `batch --jobs 2 --sampler dataset --noise N` (noise on real samples: allowed, and said in one line) printed the
  note once per worker process, bare (no "depthkit: ") and even under -q: now once, by the driver;
- `run --noise stereo:10` whose noisy samples overflow depth.png: "the samples reach 180 m", naming no --noise (the
  cause): now "the samples (after --noise stereo:10) reach 180 m";
- `batch` without --sampler/--samples on a dataset with its own samples (sparse/, velodyne_raw) recorded sampler
  random in summary.json (the frames' metrics.json: dataset) and took a --seed that seeded nothing: it records
  dataset, and --seed alone is refused as above.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from api_frame import GT, LIN, RGB, SP, K
from cli_frames import digest, invoke, refused
from tiny_inputs import write_gradient_frames

import depthkit
from depthkit.errors import UsageError
from depthkit.noise import NoiseModel, NoiseSpec, apply_noise, parse_noise


@pytest.fixture(scope="module")
def frame(tmp_path_factory) -> Path:
    """rgb.png, sparse.png, gt.png and K.json of the shared 32x24 API frame."""
    from depthkit.io.images import write_depth_png, write_png

    root = tmp_path_factory.mktemp("noise44")
    write_png(root / "rgb.png", RGB)
    write_depth_png(root / "sparse.png", SP, scale=1000.0)
    write_depth_png(root / "gt.png", GT, scale=1000.0)
    (root / "K.json").write_text(json.dumps({"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "width": K.width,
                                             "height": K.height}))
    return root


def run(tmp_path: Path, frame: Path, *extra: object) -> list:
    return ["run", tmp_path / "linear.yaml", "--rgb", frame / "rgb.png", "--intrinsics", frame / "K.json", "--gt",
            frame / "gt.png", "--no-meshes", "--no-preview", "--out", tmp_path / "out", *extra]


# -- (1) a NoiseSpec built by hand ---------------------------------------------------------------------------------
@pytest.mark.parametrize("model,needle", [
    (NoiseModel("relative", (-5.0,)), "--noise relative: expected a number ≥ 0 and at most 10, got -5"),
    (NoiseModel("bogus", (1.0,)), "--noise: unknown model 'bogus'"),
    (NoiseModel("relative", (float("nan"),)), "--noise relative: parameters must be numbers, got 'nan'"),
    (NoiseModel("relative", ("x",)), "--noise: expected a NoiseSpec of NoiseModel(name, numbers) models"),  # type: ignore[arg-type]
])
def test_a_hand_built_noise_spec_is_checked_as_its_text_is(model, needle):
    """relative:-5 was applied (28 m off), 'bogus' ran as no noise and was recorded as bogus:1."""
    spec = NoiseSpec((model,))
    with pytest.raises(UsageError) as err:
        apply_noise(SP, spec, seed=0)
    assert str(err.value).startswith(needle), err.value
    with pytest.raises(UsageError):
        depthkit.complete(RGB, SP, K, LIN, noise=spec)  # type: ignore[arg-type]


def test_a_hand_built_parallax_height_is_a_height_above_the_camera():
    """NoiseModel('parallax', (0.1,)) put the sensor at (0.1, 0.1, 0.1) m (numpy broadcast the one value); it is now
    0.1 m above the camera, as parallax:0.1 is."""
    spec = NoiseSpec((NoiseModel("parallax", (0.1,)),))
    assert parse_noise(spec).text == "parallax:0:-0.1:0"
    by_hand = apply_noise(SP, spec, seed=0, gt=GT, intrinsics=K)
    assert np.array_equal(by_hand, apply_noise(SP, "parallax:0.1", seed=0, gt=GT, intrinsics=K))
    assert not np.array_equal(by_hand, apply_noise(SP, "parallax:0.1:0.1:0.1", seed=0, gt=GT, intrinsics=K))
    assert parse_noise(parse_noise("relative:0.1,outliers")) == parse_noise("relative:0.1,outliers:0.05")


def test_a_zero_parameter_is_recorded_as_zero_not_minus_zero():
    """parallax:0 (a sensor at the camera) was recorded as parallax:0:-0:0 and relative:-0 as relative:-0: the same
    setting under two texts, so summaries and the resume key told parallax:0 and parallax:0:0:0 apart."""
    assert parse_noise("parallax:0").text == "parallax:0:0:0"
    assert parse_noise("parallax:0") == parse_noise("parallax:0:0:0") == parse_noise("parallax:-0:0:-0")
    assert parse_noise("relative:-0").text == "relative:0"


# -- (2) complete(seed=...) without noise ----------------------------------------------------------------------------
def test_complete_refuses_a_seed_without_noise():
    """seed=7 alone was taken and changed nothing."""
    with pytest.raises(UsageError, match=r"^seed=7: seeds the noise models only, and no noise was given"):
        depthkit.complete(RGB, SP, K, LIN, seed=7)
    with pytest.raises(UsageError, match=r"^seed=0: seeds the noise models only"):
        depthkit.complete(RGB, SP, K, LIN, seed=0, noise="none")
    plain = depthkit.complete(RGB, SP, K, LIN)
    assert np.array_equal(plain.frame.sparse, SP) and "sampling" not in plain.frame.aux
    seeded = depthkit.complete(RGB, SP, K, LIN, noise="relative:0.05", seed=7).frame
    assert seeded.aux["sampling"]["seed"] == 7
    assert np.array_equal(seeded.sparse, apply_noise(SP, "relative:0.05", seed=7))
    default = depthkit.complete(RGB, SP, K, LIN, noise="relative:0.05").frame
    assert default.aux["sampling"]["seed"] == 0 and np.array_equal(default.sparse, apply_noise(SP, "relative", 0))


# -- (3) a --seed that seeds nothing --------------------------------------------------------------------------------
@pytest.mark.parametrize("extra,needle", [
    (["--noise", "none", "--seed", "7"], "--seed 7: seeds --sampler, --samples or --noise, and none was given"),
    (["--sampler", "dataset", "--seed", "7"], "--seed 7: seeds --samples or --noise, and without them the samples"),
])
def test_run_refuses_a_seed_that_seeds_nothing(tmp_path, frame, extra, needle):
    refused(tmp_path, frame, 2, run(tmp_path, frame, "--sparse", frame / "sparse.png", *extra), needle)


def test_run_with_noise_none_records_no_sampling_and_a_seeded_subset_still_runs(tmp_path, frame):
    """--noise none recorded {'sampler': 'dataset', 'seed': 0} for the samples as given."""
    assert invoke(tmp_path, *run(tmp_path, frame, "--sparse", frame / "sparse.png", "--noise", "none")).exit_code == 0
    assert "sampling" not in json.loads((tmp_path / "out" / "metrics.json").read_text())
    args = run(tmp_path, frame, "--sparse", frame / "sparse.png", "--sampler", "dataset", "--seed", "7", "--samples",
               "5", "--overwrite")
    assert invoke(tmp_path, *args).exit_code == 0
    sampling = json.loads((tmp_path / "out" / "metrics.json").read_text())["sampling"]
    assert sampling == {"sampler": "dataset", "samples": 5, "seed": 7}


@pytest.mark.parametrize("command", ["batch", "evaluate"])
def test_batch_and_evaluate_refuse_a_seed_for_the_dataset_samples_as_given(tmp_path, command):
    """--sampler dataset --seed 3 on a dataset with its own sparse input: exit 0, the seed ignored."""
    ds = write_gradient_frames(tmp_path / "ds", 1)
    (ds / "sparse").mkdir()
    (ds / "depth" / "0000.png").rename(ds / "sparse" / "0000.png")
    write_gradient_frames(tmp_path / "gt", 1)
    (tmp_path / "gt" / "depth" / "0000.png").rename(ds / "depth" / "0000.png")
    extra = ["--no-meshes"] if command == "batch" else []
    refused(tmp_path, ds, 2, [command, tmp_path / "linear.yaml", "--dataset", ds, "--sampler", "dataset", "--seed",
                              "3", "--out", tmp_path / "out", *extra], "--seed 3: seeds --samples or --noise")


def test_batch_records_the_dataset_sampler_when_the_frames_take_the_datasets_own_samples(tmp_path):
    """batch without --sampler or --samples on a dataset with sparse/: summary.json said sampler random (samples
    null) while every frame's metrics.json said dataset; both say dataset now, and --seed alone is refused there."""
    ds = write_gradient_frames(tmp_path / "ds", 1)
    import shutil

    shutil.copytree(ds / "depth", ds / "sparse")
    args = ["batch", tmp_path / "linear.yaml", "--dataset", ds, "--no-meshes", "--out", tmp_path / "out"]
    refused(tmp_path, ds, 2, [*args, "--seed", "3"], "--seed 3: seeds --samples or --noise")
    assert invoke(tmp_path, *args).exit_code == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())["sampling"]
    frame = json.loads((tmp_path / "out" / "0000" / "metrics.json").read_text())["sampling"]
    assert summary["sampler"] == frame["sampler"] == "dataset" and summary["samples"] is frame["samples"] is None


def test_samples_that_noise_took_past_depth_png_say_it_was_the_noise(tmp_path, frame):
    """stereo:10 took 4 m samples to 180 m; the line said "the samples reach 180.061 m", as of a sensor's input, and
    named no --noise; it now says "the samples (after --noise stereo:10)"."""
    refused(tmp_path, frame, 1, run(tmp_path, frame, "--samples", "20", "--noise", "stereo:10"),
            "depth.png holds at most 65.53 m at this scale, but the samples (after --noise stereo:10) reach")


# -- (4) train --resume with another noise or sampler ------------------------------------------------------------------
TRAIN = {"model": {"name": "ednet", "variant": 32, "base_width": 4}, "loss": "l1", "edges": None, "crop": [48, 32],
         "samples": 30, "val_samples": 30, "batch_size": 2, "epochs": 1, "optimizer": "sgd", "lr": 0.003,
         "device": "cpu", "progress": False, "seed": 0, "threads": 1, "noise": "relative:0.05"}


def test_train_resume_with_another_noise_or_sampler_is_refused(tmp_path):
    """--resume --noise outliers:0.5 on a relative:0.05 run trained on, validating the new epochs on other samples."""
    ds = write_gradient_frames(tmp_path / "frames", 4, 48, 36)
    config = tmp_path / "train.yaml"
    config.write_text(yaml.safe_dump({**TRAIN, "data": str(ds)}))
    out = tmp_path / "r"
    assert invoke(tmp_path, "train", config, "--out", out).exit_code == 0
    before = digest(out)
    for extra, needle in ((["--noise", "outliers:0.5"], "noise: the run in "),
                          (["--noise", "none"], "--resume would go on with none"),
                          (["--sampler", "keypoints", "--noise", "relative:0.05"], "sampler: the run in ")):
        line = refused(tmp_path, ds, 2, ["train", config, "--out", out, "--resume", "--set", "epochs=2", *extra],
                       needle)
        assert "was trained with" in line and "init: " in line
        assert digest(out) == before
    from depthkit.training.config import load_config
    from depthkit.training.trainer import _check_same_samples

    saved = {"noise": "relative:0.05", "sampler": {"sampler": "random"}}
    same = load_config(config, {"noise": "relative:5e-2"}, {"noise": "--noise relative:5e-2"})
    _check_same_samples(out / "last.pt", same, saved)  # the same noise, written otherwise: no refusal
    _check_same_samples(out / "last.pt", load_config(config), {})  # a checkpoint older than the check: no refusal


# -- (5) the note on noise over real samples, once per run ---------------------------------------------------------
def test_noise_on_the_datasets_own_samples_is_said_once_with_two_workers(tmp_path, capfd, caplog):
    """--jobs 2 printed the note once per worker process, bare (no 'depthkit: ' prefix: Python's lastResort handler)
    and even under -q; the driver now says it once, through depthkit's logging, and the workers are hushed."""
    import logging
    import shutil

    ds = write_gradient_frames(tmp_path / "ds", 2)
    shutil.copytree(ds / "depth", ds / "sparse")
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        done = invoke(tmp_path, "batch", tmp_path / "linear.yaml", "--dataset", ds, "--sampler", "dataset", "--noise",
                      "relative:0.04", "--no-meshes", "--jobs", "2", "--out", tmp_path / "out")
    assert done.exit_code == 0, done.output
    assert "on the data's own samples" not in capfd.readouterr().err  # the workers' own stderr
    said = [r.getMessage() for r in caplog.records if "on the data's own samples" in r.getMessage()]
    assert said == ["--noise relative:0.04 on the data's own samples (--sampler dataset, or --sparse): they are real "
                    "sensor input already; the noise is added on top of theirs"], said
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["sampling"]["noise"] == "relative:0.04" and summary["frames"] == 2, summary
