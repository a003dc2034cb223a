"""The command-line chain `depthkit load … STAGE --plugin NAME [-p K=V] … export --out DIR` (round 44), in process
(CliRunner): each case was a defect before (the docstring of each test says how); a refusal is one line naming the
option, the step or the plugin and what to write, with no --out left and the inputs unchanged.

The hunt behind it (every step's options at their edges, stages out of order, repeated, after export, no export,
export twice, `-p` values of wrong types and forms, misspelt plugins and steps, options given to the wrong step,
--help of each step, -q/-v in every place, the chain against `depthkit run` of the same pipeline file) found the
rest refused in one line or run to the end; the chain's depth.npy equals run's bitwise.

- a `load` option given after a step (`load … predict --plugin linear --rgb X`, `export --out D --max-side 64`):
  "it is an option of depthkit run", a command the user was not running; it says the option is `depthkit load`'s
  own and goes before the first step;
- a stage step's option given to export (`export --out D -p k=v`, `export --out D --plugin x`): "it is an option
  of 'depthkit load segment'" whatever stage the user had written; it names every stage step;
- a value option of a step given twice or followed by an option (`predict --plugin linear -p -q`, `export --out a
  --out b`): "(see 'depthkit load --help')", whose help has neither option; it names that step's --help;
- a chain without --sparse (or --rgb, --intrinsics): "give them on the command line or in the pipeline's
  'inputs'", and a chain has no pipeline file; it says to give them to `depthkit load` before the first step;
- a plugin name in capitals or qualified by another stage (`predict --plugin LINEAR`, `predict --plugin
  segment.felzenszwalb`): no hint at all; "did you mean 'linear'?" and "is a segment plugin";
- `-p path=~/p.png` (no shell expands '~' after '='): "'~' is not expanded in a pipeline file or --set", naming
  an option the chain does not have; it names -p too.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cases import write_frame
from cli_frames import digest, invoke, refused

MESH_STAGES = [("segment", "felzenszwalb"), ("predict", "linear"), ("project", "pinhole"), ("triangulate", "grid"),
               ("deform", "smd"), ("rasterize", "raycast")]


@pytest.fixture(scope="module")
def frame(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("chain44") / "in"
    write_frame(folder)
    return folder


def load(frame: Path, *steps: str) -> list:
    return ["load", "--rgb", frame / "rgb.png", "--sparse", frame / "sparse.csv", "--intrinsics", frame / "k.json",
            *steps]


@pytest.mark.parametrize("steps, option", [
    (["predict", "--plugin", "linear", "--rgb", "x.png", "export", "--out", "{out}"], "--rgb"),
    (["predict", "--plugin", "linear", "export", "--out", "{out}", "--max-side", "64"], "--max-side"),
])
def test_a_load_option_after_a_step_names_load(frame, tmp_path, steps, option):
    """Was "No such option '--rgb' of 'depthkit load predict'; it is an option of depthkit run"."""
    steps = [s.replace("{out}", str(tmp_path / "out")) for s in steps]
    line = refused(tmp_path, frame, 2, load(frame, *steps), f"No such option '{option}'",
                   "load' itself: give it before the first step")
    assert "depthkit run" not in line and "predict …)" in line


@pytest.mark.parametrize("option", [["-p", "robust=false"], ["--plugin", "linear"]])
def test_a_stage_option_given_to_export_names_the_stage_steps(frame, tmp_path, option):
    """Was "it is an option of 'depthkit load segment'" for a chain whose stage was predict."""
    args = load(frame, "predict", "--plugin", "linear", "export", "--out", tmp_path / "out", *option)
    refused(tmp_path, frame, 2, args, f"No such option '{option[0]}' of '", "load export'; it is an option "
            "of the steps segment, edge, predict, project, triangulate, deform, rasterize")


@pytest.mark.parametrize("steps, needle, helped", [
    (["predict", "--plugin", "linear", "-p", "-q", "export", "--out", "{out}"], "-p is followed by the option -q",
     "load predict --help"),
    (["predict", "--plugin", "linear", "export", "--out", "{out}", "--out", "{out}2"], "--out given twice",
     "load export --help"),
    (["--rgb", "x.png", "predict", "--plugin", "linear", "export", "--out", "{out}"], "--rgb given twice",
     "load --help"),
])
def test_a_step_option_twice_points_at_that_step_s_help(frame, tmp_path, steps, needle, helped):
    """Was "(see 'depthkit load --help')" for an option of predict or export."""
    steps = [s.replace("{out}", str(tmp_path / "out")) for s in steps]
    refused(tmp_path, frame, 2, load(frame, *steps), needle, f" {helped}')")
    assert not (tmp_path / "out2").exists()


def test_a_chain_without_sparse_says_to_give_it_to_load(frame, tmp_path):
    """Was "missing input(s): --sparse (give them on the command line or in the pipeline's 'inputs')"."""
    args = ["load", "--rgb", frame / "rgb.png", "--intrinsics", frame / "k.json", "predict", "--plugin", "linear",
            "export", "--out", tmp_path / "out"]
    line = refused(tmp_path, frame, 2, args, "missing input(s): --sparse (give them to 'depthkit load', before the "
                                             "first step)")
    assert "pipeline" not in line


@pytest.mark.parametrize("name, hint", [
    ("LINEAR", "did you mean 'linear'?"),
    ("predict.linear", "did you mean 'linear'?"),
    ("segment.felzenszwalb", "'segment.felzenszwalb' is a segment plugin"),
    ("felzenszwalb", "'felzenszwalb' is a segment plugin (segment.felzenszwalb)"),
])
def test_a_plugin_name_in_capitals_or_of_another_stage_gets_a_hint(frame, tmp_path, name, hint):
    """`LINEAR` and `segment.felzenszwalb` as a predict plugin listed the installed plugins with no hint."""
    args = load(frame, "predict", "--plugin", name, "export", "--out", tmp_path / "out")
    refused(tmp_path, frame, 2, args, f"unknown predict plugin '{name}'", hint)


def test_a_tilde_in_a_chain_parameter_names_minus_p(frame, tmp_path, monkeypatch):
    """Was "('~' is not expanded in a pipeline file or --set; ...)": the chain has -p, not --set."""
    monkeypatch.setenv("HOME", str(frame))
    args = load(frame, "predict", "--plugin", "file", "-p", "path=~/gt.png", "export", "--out", tmp_path / "out")
    refused(tmp_path, frame, 2, args, "predict.file: parameter 'path'", "--set or -p; write "
            f"{frame / 'gt.png'}")


def test_the_chain_equals_run_of_the_same_pipeline_file(frame, tmp_path):
    """Not a defect: the chain's depth.npy and meshes equal `depthkit run` of the equivalent pipeline file."""
    steps = [w for stage, plugin in MESH_STAGES for w in (stage, "--plugin", plugin)]
    steps[steps.index("smd") + 1:steps.index("smd") + 1] = ["-p", "iterations=2"]
    (tmp_path / "p.yaml").write_text("".join(f"- {{stage: {s}, plugin: {p}"
                                             f"{', params: {iterations: 2}' if p == 'smd' else ''}}}\n"
                                             for s, p in MESH_STAGES))
    before = digest(frame)
    chain = invoke(tmp_path, *load(frame, *steps, "export", "--out", tmp_path / "chain"))
    run = invoke(tmp_path, "run", tmp_path / "p.yaml", *load(frame)[1:], "--out", tmp_path / "run")
    assert chain.exit_code == 0 and run.exit_code == 0, (chain.output, run.output)
    a, b = np.load(tmp_path / "chain" / "depth.npy"), np.load(tmp_path / "run" / "depth.npy")
    assert a.tobytes() == b.tobytes()
    plys = digest(tmp_path / "chain" / "objects")
    assert plys and plys == digest(tmp_path / "run" / "objects")
    assert digest(frame) == before
