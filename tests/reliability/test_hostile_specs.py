"""Hostile pipeline specs at the command line (CliRunner, in process): pipeline files, plugin parameters, `--set` and
`validate`. Each case was accepted silently with a wrong result (a parameter ignored or changed, a stage's plugin
swapped), an internal error, or passed by `validate` and then refused by `run`, before.

A refusal is one line naming the file, stage, plugin or parameter, exit 2 (1 for a plugin file's content), the same
line from `validate` and from `run`, no --out left and the inputs unchanged.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from cases import write_frame
from cli_result import one_line
from click.testing import CliRunner

from depthkit.cli.main import main
from depthkit.pipeline import parse_value

MESH = "- {type: predict.linear}\n- {type: project.pinhole}\n- {type: triangulate.grid}\n- {type: deform.smd}\n" \
       "- {type: rasterize.raycast}\n"


@pytest.fixture(scope="module")
def frame(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("specs") / "in"
    write_frame(folder)
    (folder / "bad.bin").write_bytes(b"garbage" * 10)
    return folder


def invoke(*args) -> object:
    return CliRunner().invoke(main, [str(a) for a in args])


def digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def run(frame: Path, pipe: Path, out: Path, *extra: str):
    return invoke("run", pipe, "--rgb", frame / "rgb.png", "--sparse", frame / "sparse.csv", "--intrinsics",
                  frame / "k.json", "--labels", frame / "labels.png", "--out", out, *extra)


def refused_alike(frame: Path, tmp_path: Path, text: str, code: int, *needles: str, extra: tuple[str, ...] = ()) -> str:
    """`validate` and `run` refuse the pipeline `text` with the same one line; run leaves no --out, inputs unchanged."""
    pipe = tmp_path / "p.yaml"
    pipe.write_text(text.replace("BAD", str(frame / "bad.bin")).replace("IN", str(frame)))
    before = digest(frame), pipe.read_bytes()
    line = one_line(invoke("validate", pipe, *extra), code, *needles)
    out = tmp_path / "out"
    assert one_line(run(frame, pipe, out, *extra), code) == line
    assert not out.exists() and (digest(frame), pipe.read_bytes()) == before
    return line


def resolved(pipe: Path, *extra: str) -> str:
    """`validate`'s listing of the resolved stages (exit 0)."""
    result = invoke("validate", pipe, *extra)
    assert result.exit_code == 0, result.output
    return result.stdout


# -- pipeline file entries -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text,needles", [
    # was predict.nearest, exit 0: the stage's explicit 'plugin' silently won over its 'type'
    ("- {type: predict.linear, plugin: nearest}\n",
     ("stage 1: 'type' predict.linear and 'plugin' 'nearest' disagree",)),
    ("- {type: predict.linear, stage: segment}\n", ("'type' predict.linear and 'stage' 'segment' disagree",)),
    # was robust=True, exit 0: the PDAL-style sibling silently won over 'params'
    ("- {stage: predict, plugin: linear, params: {robust: false}, robust: true}\n",
     ("stage 1 (predict.linear): parameter 'robust' is given twice, in 'params' and beside it",)),
    # were accepted as no parameters, exit 0
    ("- {stage: predict, plugin: linear, params: []}\n", ("'params' must be a mapping", "got []")),
    ("- {stage: predict, plugin: linear, params: false}\n", ("'params' must be a mapping", "got False")),
    ("- {stage: predict, plugin: linear, params: 0}\n", ("'params' must be a mapping", "got 0")),
])
def test_a_contradictory_or_malformed_stage_entry_is_refused(frame, tmp_path, text, needles):
    line = refused_alike(frame, tmp_path, text, 2, *needles)
    assert str(tmp_path / "p.yaml") in line


def test_an_agreeing_type_and_a_null_params_still_work(tmp_path):
    pipe = tmp_path / "p.yaml"
    pipe.write_text("- {type: predict.nearest, stage: predict, plugin: nearest, params: null}\n")
    assert resolved(pipe) == "1. predict.nearest(robust=True)\n"


@pytest.mark.parametrize("inputs,needles", [
    # depth_scale was accepted and never read: a depth PNG input was read at the default 1000, exit 0
    ("{depth_scale: 5000}", ("unknown input(s) depth_scale", "the scale of a depth PNG input is sparse_scale or "
                                                              "gt_scale")),
    # was an internal error (TypeError joining the names)
    ("{1: x}", ("unknown input(s) 1 (expected rgb, sparse",)),
    # validate passed it; run refused it as '--sparse-scale', an option nobody gave
    ("{sparse_scale: bogus}", ("input 'sparse_scale': expected a depth scale", "got 'bogus'")),
    ("{gt_scale: -1}", ("input 'gt_scale': expected a depth scale", "got -1")),
])
def test_a_bad_pipeline_input_is_refused_naming_the_file(frame, tmp_path, inputs, needles):
    line = refused_alike(frame, tmp_path, f"inputs: {inputs}\nstages: [{{type: predict.linear}}]\n", 2, *needles)
    assert line.startswith(f"depthkit: error: {tmp_path / 'p.yaml'}: ")


# -- parameters ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text,needles", [
    # validate passed it; run said "depthkit: error: .: label image path is not a file"
    ("- {stage: segment, plugin: labels, path: ''}\n- {type: predict.per-object}\n",
     ("segment.labels: parameter 'path' is empty; name a file, or leave it out (null) for none",)),
    # the label names were silently not read, exit 0
    ("- {stage: segment, plugin: labels, names_file: ' '}\n- {type: predict.per-object}\n",
     ("segment.labels: parameter 'names_file' is empty",)),
    # min_size without components was ignored: no object dropped, exit 0
    ("- {stage: segment, plugin: labels, min_size: 50}\n- {type: predict.per-object}\n",
     ("segment.labels: parameter 'min_size' (50) applies with components: true only",)),
    ("- {stage: segment, plugin: torch-model, path: BAD, min_size: 9}\n- {type: predict.per-object}\n",
     ("segment.torch-model: parameter 'min_size' (9) applies with components: true only",)),
    # num_classes without arch was ignored (a TorchScript network has its own classes), exit 0
    ("- {stage: segment, plugin: torch-model, path: BAD, num_classes: 5}\n- {type: predict.per-object}\n",
     ("segment.torch-model: parameter 'num_classes' (5) applies with arch only",)),
    # a background class the network does not have: nothing became background, exit 0
    ("- {stage: segment, plugin: torch-model, path: BAD, arch: lraspp_mobilenet_v3_large, num_classes: 3, "
     "background: 3}\n- {type: predict.per-object}\n",
     ("segment.torch-model: parameter 'background' (3) is not a class of the network: classes are 0 to 2",)),
    # Open3D reads smoothed_alpha for the smoothed energy only: ignored, exit 0
    (MESH.replace("deform.smd}", "deform.smd, smoothed_alpha: 5.0}"),
     ("deform.smd: parameter 'smoothed_alpha' (5.0) applies to energy: smoothed only, and energy is spokes",)),
    (MESH.replace("{type: deform.smd}", "{type: deform.gmd, smoothed_alpha: 0.5}"),
     ("deform.gmd: parameter 'smoothed_alpha' (0.5) applies to energy: smoothed only",)),
])
def test_a_parameter_that_would_be_ignored_is_refused(frame, tmp_path, text, needles):
    refused_alike(frame, tmp_path, text, 2, *needles)


def test_smoothed_alpha_with_the_smoothed_energy_is_kept(tmp_path):
    pipe = tmp_path / "p.yaml"
    pipe.write_text(MESH.replace("deform.smd}", "deform.smd, energy: smoothed, smoothed_alpha: 5.0}"))
    assert "energy='smoothed', smoothed_alpha=5.0" in resolved(pipe)


@pytest.mark.parametrize("text,needles", [
    # validate passed them; run refused them after reading the inputs (validate now reads them as batch does)
    ("- {stage: predict, plugin: ednet, checkpoint: BAD, device: cpu}\n",
     ("unreadable or corrupt, not a depthkit checkpoint",)),
    ("- {stage: segment, plugin: labels, path: BAD}\n- {type: predict.per-object}\n",
     ("bad.bin: not a readable label image",)),
    ("- {stage: predict, plugin: file, path: BAD}\n", ("bad.bin: not a readable prediction image",)),
])
def test_validate_reads_the_plugins_own_files_as_run_does(frame, tmp_path, text, needles):
    refused_alike(frame, tmp_path, text, 1, *needles)
    assert invoke("validate", tmp_path / "p.yaml").stdout == ""


# -- YAML 1.1's surprising numbers -----------------------------------------------------------------------------------
def test_a_leading_zero_is_decimal_and_base_60_is_text(frame, tmp_path):
    """`step: 010` was 8 (YAML 1.1 octal) and `sigma=1:30` was 90.0 (base 60), exit 0; hex and `_` are text (a
    number is decimal digits, see test_hostile_numbers.py)."""
    assert (parse_value("010"), parse_value("-010"), parse_value("1:30"), parse_value("0x10")) == (
        10, -10, "1:30", "0x10")
    assert (parse_value("08"), parse_value("09"), parse_value("+0_9"), parse_value("0"), parse_value("0.5")) == (
        8, 9, "+0_9", 0, 0.5)  # 08 and 09 were text (not YAML 1.1 octal), while 010 is ten
    pipe = tmp_path / "p.yaml"
    pipe.write_text(MESH.replace("{type: triangulate.grid}", "{type: triangulate.grid, step: 010}"))
    assert "triangulate.grid(step=10, max_jump=0.0)" in resolved(pipe)
    assert "triangulate.grid(step=12, max_jump=0.0)" in resolved(pipe, "--set", "triangulate.step=012")
    pipe.write_text("- {stage: predict, plugin: file, path: IN/gt.png, scale: 01000}\n".replace("IN", str(frame)))
    assert "scale='1000'" in resolved(pipe)
    refused_alike(frame, tmp_path, "- {type: segment.felzenszwalb}\n- {type: edge.canny}\n- {type: predict.linear}\n",
                  2, "edge.canny: parameter 'sigma' must be a float, got '1:30'", extra=("--set", "edge.sigma=1:30"))
    refused_alike(frame, tmp_path, "- {stage: predict, plugin: guided, spacing: 0:30}\n", 2,
                  "predict.guided: parameter 'spacing' must be a float, got '0:30'")


# -- --set ------------------------------------------------------------------------------------------------------------
def test_one_parameter_set_twice_in_two_spellings_is_refused(frame, tmp_path):
    """deform.iterations=3 and deform.smd.iterations=4: the last one won silently."""
    refused_alike(frame, tmp_path, MESH, 2, "--set 'deform.iterations=3' and --set 'deform.smd.iterations=4' set the "
                  "same parameter to different values", extra=("--set", "deform.iterations=3", "--set",
                                                               "deform.smd.iterations=4"))
    pipe = tmp_path / "p.yaml"
    assert "deform.smd(iterations=3," in resolved(pipe, "--set", "deform.iterations=3", "--set",
                                                  "deform.smd.iterations=3")


def test_a_parameter_set_before_its_stage_is_swapped_is_refused(frame, tmp_path):
    """deform.iterations=3 then deform=gmd: gmd ran with its default 10 iterations, exit 0."""
    refused_alike(frame, tmp_path, MESH, 2, "--set 'deform.iterations=3' comes before --set 'deform=gmd', which starts "
                  "that stage afresh", extra=("--set", "deform.iterations=3", "--set", "deform=gmd"))
    pipe = tmp_path / "p.yaml"
    for order in (("deform=gmd", "deform.iterations=3"), ("deform.iterations=5", "deform=gmd", "deform.iterations=3")):
        assert "deform.gmd(iterations=3," in resolved(pipe, *(a for s in order for a in ("--set", s)))


def test_a_duplicate_key_in_a_set_value_is_refused(frame, tmp_path):
    """segment.names={1: a, 1: b} kept 'b' silently."""
    refused_alike(frame, tmp_path, "- {type: segment.labels}\n- {type: predict.per-object}\n", 2,
                  "value '{1: a, 1: b}': duplicate key 1", extra=("--set", "segment.names={1: a, 1: b}"))
