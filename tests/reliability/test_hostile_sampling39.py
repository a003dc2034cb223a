"""Hostile sampling settings, TUM associations, `sfm` and `pipelines show` leftovers (round 39): each case was a
defect before (the docstring of each test says how), through the command line in process (CliRunner) or the Python
API; a refusal is one line naming the option, file or argument, no --out left and the inputs unchanged.

- `--sampler dataset` on a TUM sequence (or any dataset without its own sparse input): the line said "expected
  velodyne_raw/ or sparse/", folders a TUM sequence never has; it now says what fits the dataset kind (for TUM: a
  point map with --sparse-map, posed by groundtruth.txt or --poses);
- a hand-written TUM `associations.txt` pairing RGB and depth 5 s apart (associate.py pairs within 20 ms) was read
  without a word: it is now read with one warning (how many pairs, the largest gap and its line);
- `depthkit sfm` on a COLMAP folder (`images/` + `sparse/0/`) said "found 0 images": it now reads its `images/`;
- `pipelines show room.yml` (no such file, another extension), `ROOM` or `rom`: the line listed the shipped names
  but did not say which one was meant; it now suggests `room`;
- `--protocol kitti` on a TUM sequence was taken and never applied (640x480 frames, exit 0): refused as 'ma' is;
- `evaluate --depth-png-scale S` or `--color-max M` without `--save-images`: ignored, exit 0 (evaluate writes no
  depth PNG or colour map then): refused, exit 2;
- `evaluate --dataset COLMAP --gt DIR --gt-scale 0` (nan, -1): "depth PNG: expected a depth scale", naming no
  option: the line now starts "--gt-scale:";
- Python API: `sample_keypoints` of an H×W×1 image or a 0×0 ground truth was OpenCV's "Bad number of channels" /
  "!_src.empty()" error, of a uint16 image its values modulo 256; `sample_lidar(azimuth_step=1e-300)` numpy's
  "Maximum allowed size exceeded"; `depthkit.complete(seed=-1)` was taken where --seed refuses it.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from api_frame import LIN, RGB, SP, H, K, W
from cli_frames import refused
from cli_result import one_line
from click.testing import CliRunner
from colmap_frame import write_two_image_model
from tiny_inputs import write_gradient_frames, write_sequence

import depthkit
from depthkit.cli.main import main
from depthkit.datasets import open_dataset
from depthkit.errors import DataError, UsageError


def batch(tmp_path: Path, dataset: Path, *extra) -> list:
    return ["batch", tmp_path / "linear.yaml", "--dataset", dataset, "--no-meshes", "--out", tmp_path / "out", *extra]


# -- (1) --sampler dataset on a dataset without its own sparse input ---------------------------------------------
def test_sampler_dataset_on_a_tum_sequence_names_the_point_map_not_velodyne(tmp_path):
    """Was "has no sparse input of its own (expected velodyne_raw/ or sparse/ …)" for a TUM sequence, which gets its
    samples from a point map (--sparse-map MAP --poses …) or a sampler; a frame folder still hears sparse/."""
    seq, _ = write_sequence(tmp_path)
    line = refused(tmp_path, seq, 1, batch(tmp_path, seq, "--sampler", "dataset"),
                   "--sampler dataset:", "TUM RGB-D sequence", "--sparse-map MAP.ply", "--poses FILE",
                   "--sampler random, lidar or keypoints")
    assert "velodyne" not in line
    folder = write_gradient_frames(tmp_path / "ds", 2)
    line = refused(tmp_path, folder, 1, batch(tmp_path, folder, "--sampler", "dataset"), "expected a sparse/ folder")
    assert "velodyne" not in line and "--sparse-map" not in line
    with pytest.raises(DataError, match=r"^--sampler dataset: .* \(a TUM RGB-D sequence holds dense depth only\); "
                                        r"project a point map with --sparse-map"):
        open_dataset(seq)[0].to_frame(sampler="dataset")


# -- (2) associations.txt pairs far apart in time -----------------------------------------------------------------
def test_an_association_list_of_far_apart_pairs_is_read_with_one_warning(tmp_path, caplog):
    """RGB and depth stamps 5 s apart were paired without a word (associate.py pairs within 0.02 s); a warning, not a
    refusal, since associate.py's --max_difference and --offset write such lists on purpose."""
    seq, _ = write_sequence(tmp_path, 3)
    rgb = [ln.split() for ln in (seq / "rgb.txt").read_text().splitlines()]
    (seq / "rgb.txt").unlink()
    (seq / "depth.txt").unlink()
    rows = [f"{t} {f} {float(t) + (5.0 if i == 1 else 0.015 * i):.6f} depth/{t}.png" for i, (t, f) in enumerate(rgb)]
    (seq / "associations.txt").write_text("\n".join(rows) + "\n")
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        ds = open_dataset(seq)
    assert len(ds) == 3
    far = [r.getMessage() for r in caplog.records if "apart" in r.getMessage()]
    assert len(far) == 1 and "2 of 3 pairs are more than 20 ms apart (largest 5.000 s, line 2)" in far[0], far
    caplog.clear()
    (seq / "associations.txt").write_text("\n".join(f"{t} {f} {t} depth/{t}.png" for t, f in rgb) + "\n")
    with caplog.at_level(logging.WARNING, logger="depthkit"):
        open_dataset(seq)
    assert "apart" not in caplog.text


# -- (3) sfm on a COLMAP folder ----------------------------------------------------------------------------------
def test_sfm_reads_the_images_of_a_colmap_folder(tmp_path):
    """`depthkit sfm` on images/ + sparse/0/ was "sfm needs at least 2 images, found 0": it looked at the top level
    only. It now takes images/ (the model is not used). The two flat grey images then reach mapping, which registers
    nothing: one line, no --out left."""
    from depthkit.sfm import list_source

    root = tmp_path / "colmap"
    root.mkdir()
    write_two_image_model(root)
    source = list_source(root)
    assert source.kind == "colmap" and [i.name for i in source.images] == ["f0.png", "f1.png"]
    refused(tmp_path, root, 1, ["sfm", root, "--out", tmp_path / "out"], "mapping registered no image",
            "phase map: 2 images")


# -- (4) pipelines show: the shipped name meant -------------------------------------------------------------------
@pytest.mark.parametrize(("name", "start"), [
    ("room.yml", "'room.yml' is a path (no file there), not a shipped pipeline name; did you mean 'room'"),
    ("nyu-objects.JSON", "'nyu-objects.JSON' is a path (no file there), not a shipped pipeline name; did you mean "
                         "'nyu-objects'"),
    ("ROOM", "unknown shipped pipeline 'ROOM'; did you mean 'room' (`depthkit pipelines show room`)?"),
    ("rom", "unknown shipped pipeline 'rom'; did you mean 'room'"),
])
def test_pipelines_show_suggests_the_shipped_name(tmp_path, monkeypatch, name, start):
    """Was "'room.yml' is a path (no file there) …" or "unknown shipped pipeline 'ROOM'" with every shipped name
    and no word on the one meant."""
    monkeypatch.chdir(tmp_path)
    line = one_line(CliRunner().invoke(main, ["-q", "pipelines", "show", name]), 2, start)
    assert line.endswith("nyu-objects, nyu, room")
    assert "did you mean" not in one_line(CliRunner().invoke(main, ["-q", "pipelines", "show", "xyz"]), 2)


# -- protocols ---------------------------------------------------------------------------------------------------
def test_protocol_kitti_on_a_tum_sequence_is_refused(tmp_path):
    """Was accepted, exit 0, with the frames at their own size: the KITTI crop was never applied (open_tum refused
    'ma' only)."""
    seq, _ = write_sequence(tmp_path)
    refused(tmp_path, seq, 2, batch(tmp_path, seq, "--samples", "5", "--protocol", "kitti"),
            "protocol 'kitti' is the KITTI 1216x352 crop; TUM sequences are used as stored (use auto or none)")
    with pytest.raises(UsageError, match=r"protocol 'kitti' is the KITTI 1216x352 crop"):
        open_dataset(seq, protocol="kitti")


# -- evaluate: image options without --save-images ---------------------------------------------------------------
@pytest.mark.parametrize(("extra", "start"), [
    (["--depth-png-scale", "256"], "--depth-png-scale: sets the per-frame images of --save-images"),
    (["--color-max", "5", "--depth-png-scale", "256"], "--depth-png-scale, --color-max: set the per-frame images"),
    (["--color-max", "0"], "--color-max: expected a positive number of metres, got 0"),
])
def test_evaluate_image_options_without_save_images_are_refused(tmp_path, extra, start):
    """--depth-png-scale and --color-max were taken and ignored by evaluate without --save-images (exit 0, the
    summary as without them); a bad value is still named first."""
    ds = write_gradient_frames(tmp_path / "ds", 2)
    refused(tmp_path, ds, 2, ["evaluate", tmp_path / "linear.yaml", "--dataset", ds, "--samples", "5",
                              "--out", tmp_path / "out", *extra], "depthkit: error: " + start)


# -- Python API twins ----------------------------------------------------------------------------------------------
def test_api_sampler_arrays_and_settings_are_named():
    """Each was a raw exception (OpenCV's cv2.error, numpy's ValueError) or a silently wrong result before."""
    from depthkit.sampling import sample_keypoints, sample_lidar

    gt = np.full((H, W), 2.0, np.float32)
    grey = np.random.default_rng(0).integers(0, 256, (H, W, 1)).astype(np.uint8)  # H×W×1 noise: FAST corners
    assert np.count_nonzero(sample_keypoints(grey, gt, 5)) == 5
    with pytest.raises(DataError, match=r"^rgb: expected an H×W×3 uint8 image array \(0\.\.255\), got uint16 values "
                                        r"60000\.\.60000$"):
        sample_keypoints(np.full((H, W, 3), 60000, np.uint16), gt, 5)
    with pytest.raises(DataError, match=r"^sampling: expected an H×W ground truth, got shape \(0, 0\)$"):
        sample_keypoints(np.zeros((0, 0, 3), np.uint8), np.zeros((0, 0)), 1)
    with pytest.raises(UsageError, match=r"^azimuth_step: expected degrees in \[0\.001, 10\), got 1e-300$"):
        sample_lidar(gt, K, azimuth_step=1e-300)
    with pytest.raises(UsageError, match=r"^seed: expected an integer ≥ 0, got -1$"):
        depthkit.complete(RGB, SP, K, LIN, seed=-1, noise="outliers:0.1")


# -- evaluate --gt-scale on a COLMAP model ------------------------------------------------------------------------
@pytest.mark.parametrize("value", ["0", "nan", "-1"])
def test_a_bad_gt_scale_for_a_colmap_model_names_the_option(tmp_path, value):
    """Was "depth PNG: expected a depth scale: …", naming neither --gt-scale nor the value's owner."""
    from depthkit.io.images import write_depth_png

    root = tmp_path / "colmap"
    root.mkdir()
    write_two_image_model(root)
    (root / "gt").mkdir()
    for name in ("f0", "f1"):
        write_depth_png(root / "gt" / f"{name}.png", np.full((36, 48), 2.5, np.float32))
    refused(tmp_path, root, 2, ["evaluate", tmp_path / "linear.yaml", "--dataset", root, "--gt", root / "gt",
                                "--gt-scale", value, "--out", tmp_path / "out"],
            "depthkit: error: --gt-scale: expected a depth scale: a positive number or one of", f"got '{value}'")
