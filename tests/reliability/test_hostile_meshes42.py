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
  does not exist; it names the architectures depthkit has.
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
