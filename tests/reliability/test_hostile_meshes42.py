"""Hostile geometry on the mesh path and hostile checkpoints for the learned predictors (round 42), real Open3D and
torch: each case was a defect before (the docstring of each test says how); a refusal is one line naming the file
and what was wrong, with no --out left and the inputs unchanged.

- `triangulate.delaunay` after `project.pinhole background: none` on a label map of zeros only (no object, so no
  point): "internal error (ValueError: zip() argument 2 is longer than argument 1)"; it makes no mesh, and the
  run ends on the rasterizer's fallback as `triangulate.grid` does;
- a checkpoint whose floating-point weights are stored as integers, booleans or complex numbers loaded (torch
  casts silently) and the run failed on "depth_pred: contains 1728 NaN or infinite value(s)" or ran with the
  imaginary parts dropped; a BatchNorm running_var below 0 loaded and gave the same NaN line; both are refused
  when the checkpoint is read, naming the file and the tensor;
- finite weights that overflow float32 on the frame gave "depth_pred: contains N NaN or infinite value(s)", naming
  no checkpoint; the line names predict.ednet's checkpoint and the frame;
- a checkpoint of a model depthkit does not know (`spec.name: unet`) said "use predict.unet for it", a plugin that
  does not exist; it names the architectures depthkit has;
- `predict.file` of a float .npy in millimetres, or a millimetre PNG read at `scale: 1`: the prediction was taken
  as 2407 m (--max-depth bounds the samples only) and the run failed on "depth.png: ... do not fit a uint16 PNG;
  pass --depth-png-scale 27.2 or less" (exit 0 with it, every depth 1000 times too deep); predict.file has a
  `max_depth` (default 1000 m, like --max-depth) and refuses such a file in one line naming it, at validate too.
  A prediction of zeros only said "predict.file: depth_pred: every pixel is 0"; it names the file;
- a model spec's `normalisation` (in a checkpoint or a train config) with `depth_scale: .nan` (or 1e300) passed
  the `<= 0` check: every prediction NaN, and `depthkit train` said "training diverged ...; lower lr"; `rgb_std`
  of two numbers was "internal error (RuntimeError: shape '[1, 3, 1, 1]' is invalid for input of size 2)", and
  zeros, NaN or inf there were taken. Each is refused naming the key (a checkpoint's spec: the file too);
- a prediction 20 to 1000 times too deep met by exact samples (`deform.gmd` as it comes, `deform.smd` with the
  paper's `align: none`): ARAP keeps metric size, so pulling the mesh 20 times nearer crumpled it (vertices behind
  the camera), the component was reverted as collapsed and the depth was the prediction, 19 times off at every
  sample, exit 0 without a word (round 41 fixed the opposite, a prediction too shallow). Such a component is
  solved again from its start scaled along the rays by the anchors' median ratio: every sample met;
- a checkpoint without a depthkit version (None, or a number) said "written by depthkit None, ...; retrain or use
  depthkit None"; `format_version: true` was taken for version 1. Both are refused as altered files;
- `run --max-side` shrinks the RGB, samples, ground truth and --labels, but a `predict.file` prediction or a
  `segment.labels path:` image of the input size was refused: "predict.file: pred.npy is 48x36, the image is
  24x18" (the user's image is 48x36). They are shrunk the same way (nearest); a file of another size still is
  refused, the line saying the size before --max-side;
- `checkpoint: ~/models/x.pt` (or predict.file's `path`) in a pipeline file said "file ~/models/x.pt not found",
  the file being there: no shell expands the '~'. The line says so and gives the full path;
- a mesh component ARAP failed or collapsed on was kept as predicted with a note in metrics.json only; deform.smd
  and deform.gmd now say it in one warning line per frame;
- a learned predictor's depth a median 4x off the samples at their own pixels (an untrained checkpoint) went on
  without a word; the ratio is in metrics.json, and beyond 2x either way it is one warning line.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from api_frame import RGB, SP, K
from cases import write_frame
from cli_frames import digest
from cli_result import one_line
from click.testing import CliRunner

import depthkit
from depthkit.cli.main import main
from depthkit.errors import DataError
from depthkit.meshing import delaunay_triangles
from depthkit.models.checkpoint import save_checkpoint
from depthkit.models.net import DepthCompletionNet


@pytest.fixture(scope="module")
def frame(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("meshes42") / "in"
    write_frame(folder)
    return folder


def run(frame: Path, pipe: Path, out: Path, *extra: str):
    return CliRunner().invoke(main, ["-q", "run", str(pipe), "--rgb", str(frame / "rgb.png"), "--sparse",
                                     str(frame / "sparse.csv"), "--intrinsics", str(frame / "k.json"),
                                     "--out", str(out), *extra])


# -- (1) Delaunay of no object at all ----------------------------------------------------------------------------
@pytest.mark.parametrize("triangulate", ["delaunay", "grid"])
@pytest.mark.parametrize("rasterize", ["raycast", "vertices"])
def test_delaunay_of_a_frame_without_any_object_pixel_makes_no_mesh(triangulate, rasterize):
    """Was an internal error (zip of no object id with one empty run of pixels) for delaunay; grid made no mesh."""
    pipe = [{"stage": "segment", "plugin": "labels"}, {"stage": "predict", "plugin": "linear"},
            {"stage": "project", "plugin": "pinhole", "params": {"background": "none"}},
            {"stage": "triangulate", "plugin": triangulate}, {"stage": "deform", "plugin": "smd"},
            {"stage": "rasterize", "plugin": rasterize}]
    result = depthkit.complete(RGB, SP, K, pipe, labels=np.zeros(SP.shape, np.int32))
    assert result.meshes == {} and np.isfinite(result.depth).all() and (result.depth > 0).all()
    assert np.allclose(result.depth, result.frame.depth_pred)  # nothing deformed: the prediction
    assert delaunay_triangles(np.full((3, 4), -1), np.ones((3, 4))) == {}


# -- (2) checkpoints that load but cannot predict ----------------------------------------------------------------
@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    model = DepthCompletionNet({"name": "ednet", "variant": 32, "base_width": 4})
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "good.pt", model)


def edited(good: Path, folder: Path, edit) -> Path:
    data = torch.load(good, weights_only=True)
    edit(data)
    path = folder / "edited.pt"
    torch.save(data, path)
    return path


def as_dtype(dtype):
    return lambda d: d.update(state_dict={k: v.to(dtype) if v.is_floating_point() else v
                                          for k, v in d["state_dict"].items()})


def negative_variance(d) -> None:
    key = next(k for k in d["state_dict"] if k.endswith("running_var"))
    d["state_dict"][key] = -torch.ones_like(d["state_dict"][key])


@pytest.mark.parametrize(("edit", "needle"), [
    (as_dtype(torch.int64), "rgb_mean is stored as int64, not as floating-point numbers (float32 in the 'ednet'"),
    (as_dtype(torch.bool), "rgb_mean is stored as bool, not as floating-point numbers"),
    (as_dtype(torch.complex64), "rgb_mean is stored as complex64, not as floating-point numbers"),
    (negative_variance, "net.stem.1.running_var holds negative variances, which no training run writes"),
    (lambda d: d["spec"].update(name="unet"), "holds a 'unet' model, not 'ednet' (depthkit knows ednet, ma only)"),
])
def test_a_checkpoint_that_would_predict_nan_is_refused_when_read(frame, checkpoint, tmp_path, edit, needle):
    """Was: the checkpoint loaded and the run ended on "depth_pred: contains 1728 NaN or infinite value(s)" (int,
    bool, negative variances), ran with the imaginary parts dropped (complex) or said "use predict.unet"."""
    bad = edited(checkpoint, tmp_path, edit)
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"- {{stage: predict, plugin: ednet, checkpoint: '{bad}', device: cpu}}\n")
    before = digest(frame), bad.read_bytes()
    line = one_line(run(frame, pipe, tmp_path / "out"), 1, f"checkpoint {bad}: ", needle)
    assert "use predict.unet" not in line
    assert not (tmp_path / "out").exists() and (digest(frame), bad.read_bytes()) == before
    assert one_line(CliRunner().invoke(main, ["-q", "validate", str(pipe)]), 1) == line  # before any frame


def test_half_precision_weights_still_load_and_predict(frame, checkpoint, tmp_path):
    bad = edited(checkpoint, tmp_path, as_dtype(torch.float16))
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"- {{stage: predict, plugin: ednet, checkpoint: '{bad}', device: cpu}}\n")
    done = run(frame, pipe, tmp_path / "out", "--no-meshes")
    assert done.exit_code == 0, done.output
    assert np.isfinite(np.load(tmp_path / "out" / "depth.npy")).all()


def test_weights_that_overflow_on_the_frame_name_the_checkpoint(checkpoint, tmp_path):
    """Finite weights ×1e38 give inf: was "predict.ednet: depth_pred: contains 768 NaN or infinite value(s)"."""
    def overflow(d) -> None:
        key = next(k for k, v in d["state_dict"].items() if k.endswith("weight") and v.ndim == 4)
        d["state_dict"][key] = d["state_dict"][key] * 1e38

    bad = edited(checkpoint, tmp_path, overflow)
    with pytest.raises(DataError, match=rf"^predict\.ednet: checkpoint {bad}: the network's prediction holds \d+ NaN "
                                        r"or infinite value\(s\) on frame frame"):
        depthkit.complete(RGB, SP, K, [{"stage": "predict", "plugin": "ednet",
                                        "params": {"checkpoint": str(bad), "device": "cpu"}}])


# -- (3) predict.file in the wrong unit ----------------------------------------------------------------------------
def millimetre_npy(path: Path, gt: np.ndarray) -> None:
    np.save(path, (gt * 1000).astype(np.float32))


def millimetre_png_read_at_scale_1(path: Path, gt: np.ndarray) -> None:
    import cv2

    cv2.imwrite(str(path), np.round(gt * 1000).astype(np.uint16))


@pytest.mark.parametrize(("name", "write", "params", "needle"), [
    ("mm.npy", millimetre_npy, "", "is above max_depth 1000 m (a float .npy holds metres"),
    ("pred.png", millimetre_png_read_at_scale_1, ", scale: 1",
     "is above max_depth 1000 m (read as PNG value / 1, see parameter 'scale')"),
])
def test_a_prediction_file_deeper_than_max_depth_is_refused_naming_it(frame, tmp_path, name, write, params, needle):
    """Was exit 1 on "frame in: depth.png: 1728 pixel(s) up to 2407.000 m do not fit a uint16 PNG at scale 1000 ...;
    pass --depth-png-scale 27.2 or less", naming neither the prediction nor its unit (and exit 0 with that option,
    every depth 1000 times too deep); --max-depth bounds the samples only."""
    import cv2

    gt = cv2.imread(str(frame / "gt.png"), cv2.IMREAD_UNCHANGED) / 1000.0
    pred = tmp_path / name
    write(pred, gt)
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"- {{stage: predict, plugin: file, path: '{pred}'{params}}}\n")
    before = digest(frame), pred.read_bytes()
    line = one_line(run(frame, pipe, tmp_path / "out", "--no-meshes"), 1, f"predict.file: {pred}: depth 2", needle,
                    "check its unit (millimetres?) or scale, or raise max_depth")
    assert one_line(CliRunner().invoke(main, ["-q", "validate", str(pipe)]), 1) == line
    assert not (tmp_path / "out").exists() and (digest(frame), pred.read_bytes()) == before
    done = run(frame, pipe, tmp_path / "out", "--no-meshes", "--set", "predict.max_depth=5000",
               "--depth-png-scale", "10")
    assert done.exit_code == 0, done.output  # a deep scene on purpose: max_depth raised
    assert np.allclose(np.load(tmp_path / "out" / "depth.npy"), gt * 1000, rtol=1e-3)


def test_a_prediction_file_of_zeros_names_the_file(frame, tmp_path):
    """Was "predict.file: depth_pred: every pixel is 0 (no depth anywhere)"."""
    pred = tmp_path / "zero.npy"
    np.save(pred, np.zeros((36, 48), np.float32))
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"- {{stage: predict, plugin: file, path: '{pred}'}}\n")
    one_line(run(frame, pipe, tmp_path / "out"), 1, f"predict.file: {pred} holds no depth (every pixel is 0")
    assert not (tmp_path / "out").exists()


# -- (4) a model spec's normalisation --------------------------------------------------------------------------
NORMALISATIONS = [
    ({"depth_scale": float("nan")}, "depth_scale must be a positive number of metres up to 1e+06, or 'median', got "
                                    "nan"),
    ({"depth_scale": 1e300}, "depth_scale must be a positive number of metres up to 1e+06"),
    ({"rgb_std": [1, 1]}, "rgb_std must be three finite numbers (R, G, B), each above 0, got [1, 1]"),
    ({"rgb_std": [0.2, 0.0, 0.2]}, "rgb_std must be three finite numbers (R, G, B), each above 0"),
    ({"rgb_mean": [0.5, float("inf"), 0.5]}, "rgb_mean must be three finite numbers (R, G, B), got [0.5, inf, 0.5]"),
]


@pytest.mark.parametrize(("norm", "needle"), NORMALISATIONS)
def test_a_checkpoint_spec_with_a_bad_normalisation_is_refused(frame, checkpoint, tmp_path, norm, needle):
    """Was NaN predictions ("depth_pred: contains 1728 NaN or infinite value(s)") for depth_scale NaN or 1e300, an
    internal error for rgb_std of two numbers; the weights' rgb_* buffers hid zeros and inf."""
    bad = edited(checkpoint, tmp_path, lambda d: d["spec"]["normalisation"].update(norm))
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"- {{stage: predict, plugin: ednet, checkpoint: '{bad}', device: cpu}}\n")
    one_line(run(frame, pipe, tmp_path / "out"), 1, f"checkpoint {bad}: invalid model spec (model.normalisation: ",
             needle)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("norm", "needle"), NORMALISATIONS[::2])
def test_a_train_config_with_a_bad_normalisation_is_refused_before_any_work(tmp_path, norm, needle):
    """Was "training diverged at epoch 1, step 1 of 1: the loss is nan; ... lower lr" (depth_scale NaN) and an
    internal error (rgb_std of two numbers)."""
    import yaml
    from tiny_inputs import write_gradient_frames

    data = write_gradient_frames(tmp_path / "frames", 2)
    config = tmp_path / "t.yaml"
    config.write_text(yaml.safe_dump({"data": str(data), "model": {"name": "ednet", "base_width": 4,
                                                                   "normalisation": norm},
                                      "crop": [48, 32], "epochs": 1, "device": "cpu", "progress": False}))
    out = tmp_path / "run"
    one_line(CliRunner().invoke(main, ["-q", "train", str(config), "--out", str(out)]), 2,
             f"{config}: model.normalisation: ", needle)
    assert not out.exists()


# -- (5) a prediction far too deep ---------------------------------------------------------------------------------
@pytest.mark.parametrize("factor", [20.0, 250.0])
@pytest.mark.parametrize("deform", ["{type: deform.gmd}",
                                    "{type: deform.smd, align: none, sampleless: keep, robust: false}"])
def test_samples_asking_for_a_twentieth_of_the_predicted_depth_are_met(frame, tmp_path, factor, deform):
    """Was exit 0 with the prediction as the depth (rel. error 19 / 249 at every pixel, samples included): the
    ARAP result was taken for a collapse and reverted."""
    import cv2

    gt = cv2.imread(str(frame / "gt.png"), cv2.IMREAD_UNCHANGED) / 1000.0
    np.save(tmp_path / "deep.npy", (gt * factor).astype(np.float32))
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"- {{type: segment.labels}}\n- {{type: predict.file, path: '{tmp_path / 'deep.npy'}'}}\n"
                    f"- {{type: project.pinhole}}\n- {{type: triangulate.grid, step: 1}}\n- {deform}\n"
                    "- {type: rasterize.raycast}\n")
    done = run(frame, pipe, tmp_path / "out", "--labels", str(frame / "labels.png"), "--depth-png-scale", "50")
    assert done.exit_code == 0, done.output
    depth = np.load(tmp_path / "out" / "depth.npy")
    assert np.isfinite(depth).all() and (np.abs(depth - gt) / gt).max() < 0.01


# -- (6) a checkpoint's version fields -----------------------------------------------------------------------------
@pytest.mark.parametrize(("edit", "needle"), [
    (lambda d: d.update(depthkit_version=None), "'depthkit_version' must be the version that wrote it (text such as "
                                                "0.1.0), got 'None'; the file was altered or damaged"),
    (lambda d: d.update(depthkit_version=0.1), "'depthkit_version' must be the version that wrote it"),
    (lambda d: d.pop("depthkit_version"), "'depthkit_version' must be the version that wrote it"),
    (lambda d: d.update(format_version=True), "format version True, this depthkit reads version 1"),
])
def test_a_checkpoint_with_a_broken_version_field_is_refused(checkpoint, tmp_path, edit, needle):
    """Was "written by depthkit None, this is depthkit 0.1.0 ...; retrain or use depthkit None" (and True as 1)."""
    from depthkit.models.checkpoint import read_checkpoint

    bad = edited(checkpoint, tmp_path, edit)
    with pytest.raises(DataError) as err:
        read_checkpoint(bad)
    assert str(err.value).startswith(f"checkpoint {bad}: ") and needle in str(err.value)
    assert "depthkit None" not in str(err.value)


# -- (7) --max-side and the plugins' own files ------------------------------------------------------------------------
def test_a_prediction_and_a_label_image_of_the_input_size_follow_max_side(frame, tmp_path):
    """Were "predict.file: pred.npy is 48x36, the image is 24x18" and "segment.labels: labels.png is 48x36, ...",
    exit 1, though --labels of the same file is shrunk with the image."""
    import cv2

    gt = cv2.imread(str(frame / "gt.png"), cv2.IMREAD_UNCHANGED) / 1000.0
    np.save(tmp_path / "pred.npy", gt.astype(np.float32))
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"- {{type: segment.labels, path: '{frame / 'labels.png'}'}}\n"
                    f"- {{type: predict.file, path: '{tmp_path / 'pred.npy'}'}}\n"
                    "- {type: project.pinhole}\n- {type: triangulate.grid}\n- {type: deform.smd}\n"
                    "- {type: rasterize.raycast}\n")
    done = run(frame, pipe, tmp_path / "out", "--max-side", "24")
    assert done.exit_code == 0, done.output
    depth = np.load(tmp_path / "out" / "depth.npy")
    assert depth.shape == (18, 24) and np.isfinite(depth).all()
    assert np.abs(depth - gt[1::2, 1::2]).max() < 0.02  # the plane, at the shrunk pixels' centres
    assert len(list((tmp_path / "out" / "objects").glob("*.ply"))) == 2  # the two label halves
    np.save(tmp_path / "pred.npy", np.ones((20, 30), np.float32))
    one_line(run(frame, pipe, tmp_path / "out2", "--max-side", "24"), 1,
             f"predict.file: {tmp_path / 'pred.npy'} is 30x20, the image is 24x18 (48x36 before --max-side)")
    assert not (tmp_path / "out2").exists()


# -- (8) a '~' in a plugin's file parameter --------------------------------------------------------------------------
@pytest.mark.parametrize("param", ["{stage: predict, plugin: ednet, checkpoint: ~/m/x.pt, device: cpu}",
                                   "{stage: predict, plugin: file, path: ~/m/x.pt}"])
def test_a_home_relative_file_parameter_says_that_no_shell_expanded_it(tmp_path, monkeypatch, param):
    """Was "parameter 'checkpoint': file ~/m/x.pt not found", the file being there."""
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "x.pt").write_bytes(b"x")
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"- {param}\n")
    one_line(CliRunner().invoke(main, ["-q", "validate", str(pipe)]), 2, "file ~/m/x.pt not found ('~' is not "
             f"expanded in a pipeline file, --set or -p; write {tmp_path / 'm' / 'x.pt'})")


# -- (9) a component ARAP leaves where it was is said on stderr --------------------------------------------------------
def test_a_component_kept_as_predicted_is_one_warning_line(caplog):
    """Was silent: the note "ARAP collapsed ...; component kept" went to metrics.json only, and the run's depth there
    was the prediction, not the samples'. An anchor behind the camera (no solve can meet it) stands for any such
    component; a component that is met says nothing."""
    import logging

    from depthkit.deformation import DeformStats, arap_by_component

    n = 12
    u, v = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    vertices = np.stack([u.ravel() * 0.1 - 0.5, v.ravel() * 0.1 - 0.5, np.ones(n * n)], 1)
    cells = [(r * n + c) for r in range(n - 1) for c in range(n - 1)]
    triangles = np.array([t for i in cells for t in ([i, i + 1, i + n], [i + 1, i + n + 1, i + n])])
    anchors = np.array([0, n * n - 1])
    for depth, failed in ((0.5, 0), (-1.0, 1)):
        caplog.clear()
        targets = vertices[anchors].copy()
        targets[0, 2] = depth
        stats = DeformStats()
        arap_by_component(vertices, triangles, anchors, targets, stats=stats)
        with caplog.at_level(logging.WARNING, logger="depthkit"):
            stats.warn_failed("f: deform.smd")
        lines = [r.getMessage() for r in caplog.records]
        assert stats.components_failed == failed and len(lines) == failed, lines
    assert lines[0].startswith("f: deform.smd: 1 anchored mesh component(s) kept as predicted, not moved onto their "
                               "samples (ARAP collapsed ")


# -- (10) a network whose depth is far off the samples -----------------------------------------------------------------
def test_an_untrained_network_far_off_the_samples_is_one_warning_line(frame, checkpoint, tmp_path, caplog):
    """Was silent: an untrained (or badly trained) network's depth, a median many times the samples' at their own
    pixels, went on through the mesh path without a word (a tiny model's 62 m on NYU became 472 m). The ratio is
    in metrics.json; beyond 2x either way it is one warning line naming the checkpoint."""
    import json

    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"- {{type: predict.ednet, checkpoint: '{checkpoint}'}}\n")
    with caplog.at_level("WARNING", logger="depthkit"):
        done = run(frame, pipe, tmp_path / "out")
    assert done.exit_code == 0, done.output
    ratio = json.loads((tmp_path / "out" / "metrics.json").read_text())["log"]["ednet_sample_ratio"]
    said = [r.getMessage() for r in caplog.records if "times the samples' at their pixels" in r.getMessage()]
    assert not 0.5 <= ratio <= 2.0 and len(said) == 1 and f"checkpoint {checkpoint}" in said[0], (ratio, said)
