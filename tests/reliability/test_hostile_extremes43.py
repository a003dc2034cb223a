"""Numeric and geometric extremes through `depthkit.complete` and `depthkit run` (round 43): each case was a defect
before (the docstring of each test says how), through the command line in process (CliRunner) or the Python API; a
refusal is one line naming the option, no --out left and the inputs unchanged.

- `run --samples 20 --seed <a 401-digit number>` ("a whole number ≥ 0, of any size"): "internal error
  (OverflowError: int too large to convert to float)" from the option reader's finiteness check, which every whole
  option (`--samples`, `--limit`, `--max-pixels`, ...) ran through a float; whole numbers of any size are read now
  (the seed draws its samples and is recorded);
- intrinsics with the principal point on the image's left or top border (cx or cy = -0.5, where pixel 0 starts in
  the pixel-centre convention: the right half of a frame cropped at cx = 319.5 has cx = -0.5): refused as "lies
  outside the 48x36 image", while cx = W, half a pixel beyond the right border, was taken; -0.5 .. W is taken now
  and the line for a point outside says that range (and `--max-side` keeps -0.5, where it clamped to 0);
- `predict.ednet` (and `samples/nyu-ednet.yaml`) on samples 1 mm and 100 m deep: the network's correction, scaled
  by the sample median, went below the near depth and was clamped to 0, so 607 of 1728 pixels of the "dense" map had
  no depth (holes in the meshes and the final depth), without a word; those pixels keep the prior's depth now, with
  one warning line saying how many (a model without a prior: the warning says they have no depth);
- `predict.colorization` on a 1x1 image (`depthkit.complete`, or `evaluate --set predict=colorization` on 1x1
  frames): numpy's "RuntimeWarning: invalid value encountered in divide" on stderr (a pixel without neighbours got
  0/0 weights); no warning now, the depth is the sample's;
- samples no two of which agree (8 drawn log-uniformly over 1 µm .. 1 km): the robust check rejected all 8 with
  "8 of 8 sparse samples disagree with the others and are not trusted; completing from the 0 left", then the
  predictor failed with "guided: no trusted sparse samples to propagate" (two lines, no way out); with no majority
  to call the others wrong, all are used as given now, with one warning line saying so;
- `run --sampler random` (or `keypoints`) with no `--samples`, on a frame of fewer than 200 pixels
  with valid ground truth: "sampling: asked for 200 samples but the ground truth has only 9 valid pixels", though
  nobody asked for 200 and no option was named; the line names `--samples`, its default and the count that fits;
- `--noise stereo:10,...` chained ten times (or `noise=` in `complete`): the squared depths overflowed to inf/NaN and
  the line was "sparse: contains 4 NaN or infinite value(s)" (naming the user's input, which was fine), after
  numpy's overflow warnings in the Python API; one line naming `--noise` and the model that overflowed, exit 2.
"""
from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path

import numpy as np
import pytest
from cli_frames import digest, invoke, refused
from cli_result import one_line

import depthkit
from depthkit.camera import Intrinsics
from depthkit.errors import DataError, UsageError
from depthkit.io.images import write_png

H, W = 36, 48
V, U = np.mgrid[0:H, 0:W]
GT = (2.0 + 0.02 * U + 0.01 * V).astype(np.float32)
RGB = np.dstack([U * 5, V * 7, np.full_like(U, 90)]).astype(np.uint8)


def write_frame(folder: Path, **camera: float) -> Path:
    """`folder` with rgb.png, gt.npy (a tilted plane 2..3 m) and k.json (`camera` overrides fx, fy, cx, cy)."""
    folder.mkdir()
    write_png(folder / "rgb.png", RGB)
    np.save(folder / "gt.npy", GT)
    k = {"fx": 40.0, "fy": 40.0, "cx": W / 2 - 0.5, "cy": H / 2 - 0.5, **camera, "width": W, "height": H}
    (folder / "k.json").write_text(json.dumps(k))
    return folder


def run_args(tmp_path: Path, inp: Path, *extra: str) -> list:
    return ["run", tmp_path / "linear.yaml", "--rgb", inp / "rgb.png", "--intrinsics", inp / "k.json",
            "--gt", inp / "gt.npy", "--out", tmp_path / "out", *extra]


# -- (1) a whole-number option of more digits than a float holds ----------------------------------------------------
def test_a_seed_of_any_size_draws_its_samples(tmp_path):
    """Was "internal error (OverflowError: int too large to convert to float)"."""
    inp = write_frame(tmp_path / "in")
    seed = "1" + "0" * 400
    done = invoke(tmp_path, *run_args(tmp_path, inp, "--samples", "20", "--seed", seed))
    assert done.exit_code == 0, done.output
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["samples"] == 20 and str(metrics["sampling"]["seed"]) == seed
    assert np.all(np.isfinite(np.load(tmp_path / "out" / "depth.npy")))


def test_a_whole_option_of_any_size_is_checked_against_its_own_range(tmp_path):
    inp = write_frame(tmp_path / "in")
    refused(tmp_path, inp, 2, run_args(tmp_path, inp, "--sampler", "lidar", "--beams", "9" * 400), "--beams",
            "1..4096")


# -- (2) the principal point on the image border --------------------------------------------------------------------
@pytest.mark.parametrize(("cx", "cy"), [(-0.5, -0.5), (-0.5, H - 0.5), (W - 0.5, -0.5), (W, H)])
def test_a_principal_point_on_the_image_border_is_inside(cx, cy):
    """cx = -0.5 (the left border of pixel 0) was "lies outside the 48x36 image"; cx = W was already taken."""
    k = Intrinsics(40.0, 40.0, cx, cy, W, H)
    assert (k.cx, k.cy) == (cx, cy)


@pytest.mark.parametrize(("cx", "cy"), [(-0.51, 10.0), (10.0, -0.51), (W + 0.01, 10.0), (10.0, H + 0.01)])
def test_a_principal_point_beyond_the_border_is_refused_with_the_range(cx, cy):
    with pytest.raises(DataError, match=rf"lies outside the 48x36 image \(expected cx in -0.5..{W}, cy in -0.5..{H}\)"):
        Intrinsics(40.0, 40.0, cx, cy, W, H)


@pytest.mark.parametrize(("shrink", "cx", "cy"), [((), -0.5, H - 0.5), (("--max-side", "24"), -0.5, H / 2 - 0.5)])
def test_run_takes_a_frame_cropped_at_its_principal_point(tmp_path, shrink, cx, cy):
    """--max-side kept a principal point at -0.5 only by clamping it to 0 (half a pixel off) when -0.5 was refused."""
    inp = write_frame(tmp_path / "in", cx=-0.5, cy=H - 0.5)
    done = invoke(tmp_path, *run_args(tmp_path, inp, "--samples", "60", *shrink))
    assert done.exit_code == 0, done.output
    k = json.loads((tmp_path / "out" / "intrinsics.json").read_text())
    assert (k["cx"], k["cy"]) == (cx, cy)


# -- (3) a learned correction deeper than the depth -----------------------------------------------------------------
def test_ednet_keeps_the_prior_where_its_correction_leaves_no_depth(caplog):
    """Samples 1 mm and 100 m deep: 607 of the 1728 pixels were 0 (no depth), without a word."""
    near = np.where(U < W // 2, 1e-3, 100.0).astype(np.float32)
    sparse = np.zeros((H, W), np.float32)
    idx = np.random.default_rng(0).choice(H * W, 200, replace=False)
    sparse.flat[idx] = near.flat[idx]
    rgb = np.dstack([(U * 8) % 256, (V * 10) % 256, np.full_like(U, 90)]).astype(np.uint8)
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        result = depthkit.complete(rgb, sparse, Intrinsics(100.0, 100.0, W / 2 - 0.5, H / 2 - 0.5, W, H),
                                   [{"stage": "predict", "plugin": "ednet"}])
    assert np.all(result.depth > 0) and np.all(np.isfinite(result.depth))
    lines = [r.getMessage() for r in caplog.records if "the network's depth is 0 or below" in r.getMessage()]
    assert len(lines) == 1 and lines[0].startswith("frame: predict.ednet: checkpoint "), lines
    assert " of 1728 pixels " in lines[0] and lines[0].endswith("they keep the prior's depth")


def test_a_model_without_a_prior_says_its_pixels_have_no_depth(caplog):
    from depthkit.models.inference import keep_prior_where_lost

    depth = np.array([[0.0, 2.0], [0.0, 3.0]], np.float32)
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        out = keep_prior_where_lost({"depth": depth}, "f: predict.ma: checkpoint m.pt")
        kept = keep_prior_where_lost({"depth": depth, "prior": np.array([[1.0, 2.0], [0.0, 3.0]], np.float32)}, "f")
    assert out is depth and kept.tolist() == [[1.0, 2.0], [0.0, 3.0]]
    assert caplog.messages == [
        "f: predict.ma: checkpoint m.pt: the network's depth is 0 or below at 2 of 4 pixels (a correction larger than "
        "the depth there: samples spanning orders of magnitude?); they have no depth",
        "f: the network's depth is 0 or below at 2 of 4 pixels (a correction larger than the depth there: samples "
        "spanning orders of magnitude?); they keep the prior's depth (1 without one have no depth)"]
    caplog.clear()
    assert keep_prior_where_lost({"depth": GT}, "f") is GT and not caplog.messages  # a positive map: no word


# -- (4) colorization on a one-pixel image ---------------------------------------------------------------------------
def test_colorization_of_a_one_pixel_image_warns_nothing():
    """Was numpy's "RuntimeWarning: invalid value encountered in divide" (0/0 neighbour weights)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = depthkit.complete(np.full((1, 1, 3), 90, np.uint8), np.array([[2.5]], np.float32),
                                   {"fx": 1.0, "fy": 1.0, "cx": 0.0, "cy": 0.0},
                                   [{"stage": "predict", "plugin": "colorization"}])
    assert result.depth.tolist() == [[2.5]]


# -- (5) noise models whose depths overflow --------------------------------------------------------------------------
STEREO10 = ",".join(["stereo:10"] * 10)


def test_chained_stereo_noise_that_overflows_is_refused_naming_noise():
    """Was "sparse: contains 41 NaN or infinite value(s)", after numpy's overflow warnings."""
    sparse = np.zeros((H, W), np.float32)
    sparse[::3, ::3] = GT[::3, ::3]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(UsageError, match=r"^--noise stereo:10,.*: model \d+ \(stereo:10\) takes sample depths "
                                             r"beyond 3.4e\+38 m \(no float32 depth\); give smaller parameters"):
            depthkit.complete(RGB, sparse, Intrinsics(40.0, 40.0, 23.5, 17.5, W, H), "nyu", noise=STEREO10)
    from depthkit.noise import apply_noise

    noisy = apply_noise(sparse, "stereo:10,stereo:10", seed=3)  # large but finite: taken, as before
    assert np.all(np.isfinite(noisy)) and np.array_equal(noisy > 0, sparse > 0)


def test_run_refuses_overflowing_noise_in_one_line(tmp_path):
    inp = write_frame(tmp_path / "in")
    before = digest(inp)
    line = one_line(invoke(tmp_path, *run_args(tmp_path, inp, "--samples", "50", "--noise", STEREO10)), 2,
                    f"--noise {STEREO10}: model ", "(stereo:10) takes sample depths beyond")
    assert "sparse" not in line and not (tmp_path / "out").exists() and digest(inp) == before


# -- (6) samples no two of which agree -------------------------------------------------------------------------------
#: The 40x30 colour gradient the scattered samples lie on.
GRADIENT = np.dstack([(U[:30, :40] * 8) % 256, (V[:30, :40] * 10) % 256, np.full((30, 40), 90)]).astype(np.uint8)


def scattered(n: int) -> np.ndarray:
    """30x40 sparse map of `n` samples log-uniform over 1 µm .. 1 km (seed 2: the robust check trusts none)."""
    rng = np.random.default_rng(2)
    sparse = np.zeros((30, 40), np.float32)
    pixels = rng.choice(1200, n, replace=False)
    sparse.flat[pixels] = np.exp(rng.uniform(np.log(1e-6), np.log(1e3), n))
    return sparse


@pytest.mark.parametrize("n", [8, 20])
def test_samples_none_of_which_agree_are_used_as_given(n, caplog):
    """Was "n of n sparse samples disagree ...; completing from the 0 left", then "guided: no trusted sparse
    samples to propagate"."""
    sparse = scattered(n)
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        result = depthkit.complete(GRADIENT, sparse, Intrinsics(40.0, 40.0, 19.5, 14.5, 40, 30), "nyu")
    assert np.all(np.isfinite(result.depth)) and np.all(result.depth > 0)
    assert result.frame.log["samples"]["rejected"] == 0
    lines = [m for m in caplog.messages if "sparse samples" in m]
    assert len(lines) == 1 and lines[0].startswith(f"frame: none of the {n} sparse samples agrees with the others ")
    assert lines[0].endswith(f"so none can be told wrong; all {n} are used as given (check the sensor or its depth "
                             "scale)"), lines


def test_samples_known_to_be_wrong_stay_rejected_when_none_agree():
    from depthkit.robust import sample_reliability

    sparse = scattered(8)
    prior = np.ones(sparse.shape, np.float32)
    prior[np.nonzero(sparse)[0][0], np.nonzero(sparse)[1][0]] = 0.0  # one known bad (an SfM point of prior 0)
    rel = sample_reliability(GRADIENT, sparse, prior=prior)
    assert rel.info["untold"] and rel.rejected == 1 and rel.weight[0] == 0.0 and np.all(rel.weight[1:] == 0.5)
    assert sample_reliability(GRADIENT, sparse).weight.tolist() == [0.5] * 8


# -- (7) the default sample count on a frame smaller than it ---------------------------------------------------------
@pytest.mark.parametrize("sampler", ["random", "keypoints"])
def test_the_default_sample_count_on_a_small_frame_names_samples(tmp_path, sampler):
    """Was "sampling: asked for 200 samples but the ground truth has only 9 valid pixels"."""
    inp = tmp_path / "in"
    inp.mkdir()
    write_png(inp / "rgb.png", RGB[:3, :3])
    np.save(inp / "gt.npy", GT[:3, :3])
    (inp / "k.json").write_text(json.dumps({"fx": 3.0, "fy": 3.0, "cx": 1.0, "cy": 1.0, "width": 3, "height": 3}))
    args = run_args(tmp_path, inp, "--sampler", sampler)
    refused(tmp_path, inp, 1, args, f"--samples: the default of 200 samples is more than the 9 pixels with valid "
                                    f"ground truth of {inp / 'gt.npy'}; pass --samples 9 or fewer")
    done = invoke(tmp_path, *run_args(tmp_path, inp, "--samples", "9"))
    assert done.exit_code == 0, done.output
