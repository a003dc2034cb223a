"""The command-line surface and its environment (round 43): options, subcommands, `python -m`, through the command
line in process (CliRunner) or as a child process: each case was a defect before (the docstring of each test says
how); a refusal is one line naming the option or argument, with no --out left and the inputs unchanged.

- a value option whose value was left out, so that the next option became its value: `run … --out --overwrite`
  (or `--out --help`, `export --out -q`) wrote the results to a folder called '--overwrite', exit 0; `--rgb
  --sparse S.png` said "Got unexpected extra argument (S.png)", `batch --dataset --out D` "Missing option
  '--out'", `fuse --poses --overwrite` "unknown trajectory format"; refused, naming the option and the option
  that followed it (`--out=--x`, a value written with '=', is still taken as typed). The "given twice" line of
  every subcommand pointed at `depthkit --help`; it points at the subcommand's help, where the option is;
- `train --set epochs=1 --set epochs=2`: the last one won without a word (run's --set refuses it); `--set
  out_dir=a --out b` trained into b, `--set device=cuda --device cpu`, `--set noise=… --noise …`, `--set
  sampler=… --sampler …` the same, the option winning; `--set =3` said "CONFIG: unknown key ''", blaming the
  file. Refused, naming both. A refused value given on the command line (`--device CUDA`, `--set epochs=abc`,
  `--set bogus=1`) was blamed on the config file ("t.yaml: device: expected auto, cpu, …, got 'CUDA'"); the line
  names the option. `depthkit train PIPELINE.yaml` (samples/room.yaml) said "unknown key 'inputs'; did you mean
  'init'?" (a list of stages: "expected a mapping of training settings"); it says it is a pipeline file and how to
  run it, as `depthkit run CONFIG.yaml` says the reverse;
- `--set predict=linear --set predict=nearest` (one stage swapped twice, to different plugins): the last swap
  won without a word, where one parameter set twice is refused; refused, naming both (the same swap twice stays
  taken);
- `python -m depthkit` said "No module named depthkit.__main__"; `python -m depthkit.training` (the torchrun
  entry) printed click's three-line usage block ("Error: Missing argument 'CONFIG'"), took no -q, and a Ctrl-C
  while it imported was a KeyboardInterrupt traceback. Both run the `depthkit` command line now;
- `depthkit plugins list ''` (an empty PATTERN, an unset shell variable) printed nothing, exit 0; `plugins list
  predict` (a stage's name) said "no plugin matches 'predict'"; the first is refused, the second lists the
  stage's plugins. `depthkit plugins 'deform.*'` (a wildcard where a name goes) and `plugins show 'deform.*'` said
  "unknown deform plugin '*'"; the first lists the plugins it matches, the second says to use `plugins list`;
- `DEPTHKIT_DEBUG=0` (or false, no, off) printed a bug's traceback, as `DEPTHKIT_DEBUG=1` does; it is off now;
- `fuse --poses Estimate` (or `Dataset`, `estimat`: no such file) said "Estimate: unknown trajectory format '(no
  suffix)'", naming neither --poses nor the words it takes; it names both, and the word meant;
- `evaluate --out RO/e` in a read-only file system (a relative --out in a read-only current folder): "cannot write
  beside it (RO/.e.depthkit-claim: Read-only file system)", exit 1, where every other command says "cannot write in
  RO (a read-only file system)", exit 2; it says that now;
- a value that is no valid UTF-8 (`--jobs $'\\xff'`, `--set predict.robust=$'\\xff'`, `--noise …`), quoted in the
  line: "got '\\udcff'" (Python's repr of its surrogate escape); it shows the byte as every path does, '\\xff';
- `load … predict --plugin linear -p=robust=false` (the `--opt=value` form on the short -p): "-p '=robust=false':
  expected KEY=VALUE (the KEY is empty)"; the line now says how click read it and what to write;
- standard output in an encoding without '≥' (a Latin-1 locale, PYTHONIOENCODING=latin-1 or cp1252): `depthkit run
  --help` and `depthkit plugins show deform.smd` were "internal error (UnicodeEncodeError: 'latin-1' codec can't
  encode character '\\u2265' …)", exit 1, and `batch --out $'o\\xff'` the same after the whole batch had run; the
  character is written as its \\u escape and a path's bytes as they are;
- `depthkit -q pipelines show room` printed the file's path on stderr (every other command prints only errors
  there under -q); the path is left out with -q;
- `depthkit run … -qv` (the group's short flags together, after the command) said "No such option '-q'", where
  `-q -v` there and `-qv` before the command are taken; it is taken too;
- `depthkit help` / `depthkit help run` said "No such command 'help'"; they are `depthkit --help` / `run --help`.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from cases import child_env
from cli_frames import digest, invoke
from cli_result import SIGINT_AT_IMPORT, depthkit, one_line
from cli_result import refused as refused_child
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames, write_sequence

from depthkit.cli.main import main

ROOM = Path(__file__).resolve().parents[2] / "samples" / "room"
INPUTS = ["--rgb", ROOM / "rgb.png", "--sparse", ROOM / "sparse.csv", "--intrinsics", ROOM / "intrinsics.json"]


def refused(tmp_path: Path, args: list, code: int, *needles: str) -> str:
    """The one line of a refused command, which leaves no --out, nothing new in the current folder and the room
    inputs as they were."""
    before, here = digest(ROOM), set(os.listdir(".")) - {"linear.yaml"}
    line = one_line(invoke(tmp_path, *args), code, *needles)
    assert not (tmp_path / "out").exists() and digest(ROOM) == before
    assert set(os.listdir(".")) - {"linear.yaml"} == here
    return line


def child(*args: str, cwd: Path | None = None, script: str | None = None) -> subprocess.CompletedProcess:
    """`python -m ARGS` (or `python -c SCRIPT ARGS`) in a child process."""
    head = ["-c", script] if script is not None else ["-m"]
    return subprocess.run([sys.executable, *head, *args], capture_output=True, text=True, env=child_env(), cwd=cwd,
                          timeout=120)


# -- (1) a value option followed by another option ---------------------------------------------------------------
@pytest.mark.parametrize(("args", "option", "following"), [
    (["run", "{linear}", *INPUTS, "--out", "--overwrite"], "--out", "--overwrite"),
    (["run", "{linear}", *INPUTS, "--out", "--help"], "--out", "--help"),
    (["run", "{linear}", "--rgb", "--sparse", ROOM / "sparse.csv", "--out", "{out}"], "--rgb", "--sparse"),
    (["batch", "{linear}", "--dataset", "--out", "{out}"], "--dataset", "--out"),
    (["fuse", "{linear}", "--dataset", ROOM, "--out", "{out}", "--poses", "--overwrite"], "--poses", "--overwrite"),
    (["validate", "{linear}", "--set", "--with", "gt"], "--set", "--with"),
    (["load", *INPUTS, "predict", "--plugin", "linear", "export", "--out", "-q"], "--out", "-q"),
    (["load", *INPUTS, "predict", "--plugin", "-p", "x=1", "export", "--out", "{out}"], "--plugin", "-p"),
])
def test_a_value_option_followed_by_an_option_is_refused(tmp_path, monkeypatch, args, option, following):
    """Was a folder named '--overwrite' (or '--help', '-q') with the results, exit 0, or a line about something
    else ("Got unexpected extra argument (…/sparse.csv)", "Missing option '--out'")."""
    monkeypatch.chdir(tmp_path)
    fill = {"{linear}": str(tmp_path / "linear.yaml"), "{out}": str(tmp_path / "out")}
    helped = {"--out": "load export", "--plugin": "load predict"}[option] if args[0] == "load" else args[0]
    line = refused(tmp_path, [fill.get(str(a), a) for a in args], 2,
                   f"{option} is followed by the option {following}, not by its value",
                   f"{option}={following}", f" {helped} --help')")  # the chain step's help (test_hostile_chain44)
    assert not Path(following).exists(), line


def test_a_value_written_with_equals_is_still_taken_as_typed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = invoke(tmp_path, "run", tmp_path / "linear.yaml", *INPUTS, "--no-meshes", "--out=-results")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "-results" / "depth.png").is_file()


def test_an_option_given_twice_points_at_the_subcommands_help(tmp_path):
    """Was "(see 'depthkit --help')", whose help does not list --out."""
    refused(tmp_path, ["run", tmp_path / "linear.yaml", *INPUTS, "--out", tmp_path / "out", "--out", tmp_path / "b"],
            2, "--out given twice", " run --help')")


# -- (2) train's --set against itself and against the options ------------------------------------------------------
@pytest.fixture
def config(tmp_path) -> Path:
    path = tmp_path / "t.yaml"
    path.write_text(yaml.safe_dump({"data": str(tmp_path / "frames"), "model": {"name": "ednet", "variant": 32},
                                    "epochs": 1, "device": "cpu", "out_dir": str(tmp_path / "out")}))
    return path


@pytest.mark.parametrize(("extra", "needles"), [
    (["--set", "epochs=1", "--set", "epochs=2"], ["--set 'epochs=1' and --set 'epochs=2' set the same key"]),
    (["--set", "out_dir={b}", "--out", "{out}"], ["--out {out} and --set out_dir=", "both set the config's out_dir"]),
    (["--set", "device=cuda", "--device", "cpu"], ["--device cpu and --set device='cuda'", "config's device"]),
    (["--set", "noise=relative:0.05", "--noise", "outliers:0.1"], ["--noise outliers:0.1 and --set noise="]),
    (["--set", "sampler=lidar", "--sampler", "lidar", "--beams", "16"],
     ["--sampler and --set sampler='lidar'", "config's sampler"]),
    (["--set", "=3"], ["--set '=3': expected KEY=VALUE (the KEY is empty)"]),
])
def test_train_set_that_disagrees_with_itself_or_an_option_is_refused(tmp_path, config, extra, needles):
    """Was exit 0 with the last --set (or the option) taken without a word; `--set =3` blamed the config file."""
    fill = {"{b}": str(tmp_path / "b"), "{out}": str(tmp_path / "out")}
    args = [fill.get(a, a) for a in extra]
    one_line(invoke(tmp_path, "train", config, *args), 2, *[n.format(**{k[1:-1]: v for k, v in fill.items()})
                                                          for n in needles])
    assert not (tmp_path / "out").exists() and not (tmp_path / "b").exists()


@pytest.mark.parametrize(("extra", "said"), [
    (["--device", "CUDA"], "--device CUDA: device: expected auto, cpu, cuda or cuda:N, got 'CUDA'"),
    (["--device", ""], "--device '': device must be a name"),
    (["--set", "epochs=abc"], "--set 'epochs=abc': epochs must be a positive integer, got 'abc'"),
    (["--set", "bogus=1"], "--set 'bogus=1': unknown key 'bogus'"),
])
def test_train_value_refused_from_the_command_line_names_the_option(tmp_path, config, extra, said):
    """Was "…/t.yaml: device: expected …, got 'CUDA'" (the file says cpu)."""
    line = one_line(invoke(tmp_path, "train", config, *extra), 2, said)
    assert "t.yaml" not in line


@pytest.mark.parametrize("pipeline", ["room", "linear"])
def test_train_of_a_pipeline_file_says_it_is_one(tmp_path, pipeline):
    """Was "…/room.yaml: unknown key 'inputs'; did you mean 'init'?" (a list: "expected a mapping …")."""
    path = ROOM.parent / "room.yaml" if pipeline == "room" else tmp_path / "linear.yaml"
    one_line(invoke(tmp_path, "train", path), 2, f"{path}: is a pipeline file (a list of stages), not a training "
                                                 f"config: depthkit run {path}")


def test_train_set_given_twice_alike_is_taken(tmp_path, config):
    """The same value twice is no conflict (as run's --set): the line is about the missing data folder."""
    one_line(invoke(tmp_path, "train", config, "--set", "epochs=2", "--set", "epochs=2"), 1, "frames")


# -- (2b) --set swapping one stage twice ------------------------------------------------------------------------
@pytest.mark.parametrize(("command", "swaps"), [
    ("validate", ["predict=nearest", "predict=linear"]),
    ("run", ["predict=nearest", "predict.nearest=linear"]),
])
def test_set_swapping_one_stage_to_two_plugins_is_refused(tmp_path, command, swaps):
    """Was exit 0 with the last plugin (predict.linear) and no word."""
    extra = [*INPUTS, "--out", tmp_path / "out"] if command == "run" else []
    sets = [a for swap in swaps for a in ("--set", swap)]
    refused(tmp_path, [command, tmp_path / "linear.yaml", *extra, *sets], 2,
            f"--set '{swaps[0]}' and --set '{swaps[1]}' swap the same stage to different plugins")


def test_set_with_the_same_swap_twice_is_taken(tmp_path):
    result = invoke(tmp_path, "validate", tmp_path / "linear.yaml", "--set", "predict=nearest", "--set",
                    "predict=nearest")
    assert result.exit_code == 0 and result.stdout.startswith("1. predict.nearest("), result.output


# -- (3) python -m depthkit, python -m depthkit.training ---------------------------------------------------------
def test_python_m_depthkit_runs_the_command_line(tmp_path):
    """Was "No module named depthkit.__main__; 'depthkit' is a package and cannot be directly executed"."""
    done = child("depthkit", "--version", cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.strip() == "depthkit, version 0.1.0" and not done.stderr
    refused_child(child("depthkit", "run", cwd=tmp_path), 2, "Missing argument 'PIPELINE'")


@pytest.mark.parametrize(("args", "needle"), [
    ([], "Missing argument 'CONFIG' (see 'depthkit train --help')"),
    (["x.yaml", "--bogus"], "No such option '--bogus'"),
    (["-q", "x.yaml"], "x.yaml: no such training config file"),
])
def test_python_m_depthkit_training_says_a_mistake_in_one_line(tmp_path, args, needle):
    """Was click's usage block: "Usage: python -m depthkit.training …", "Try … --help", "Error: …" (and -q was
    "No such option '-q'")."""
    refused_child(child("depthkit.training", *args, cwd=tmp_path), 2, needle)


@pytest.mark.parametrize("module", ["depthkit", "depthkit.training"])
def test_ctrl_c_while_python_m_imports_is_one_line(tmp_path, module):
    """Was a KeyboardInterrupt traceback (the early handler was only installed for the console script and
    `python -m depthkit.cli.main`)."""
    script = SIGINT_AT_IMPORT.replace('runpy.run_module("depthkit.cli.main", run_name="__main__")',
                                      f'runpy.run_module("{module}", run_name="__main__", alter_sys=True)')
    assert script != SIGINT_AT_IMPORT
    done = child("click", "x.yaml", cwd=tmp_path, script=script)
    refused_child(done, 130, "interrupted by SIGINT")


# -- (4) plugins list PATTERN ------------------------------------------------------------------------------------
@pytest.mark.parametrize("pattern", ["", " "])
def test_plugins_list_with_an_empty_pattern_is_refused(tmp_path, pattern):
    """Was no output at all, exit 0."""
    refused(tmp_path, ["plugins", "list", pattern], 2, f"PATTERN {pattern!r} is empty")


def test_plugins_with_a_wildcard_lists_and_show_says_to_list(tmp_path):
    """Both were "unknown deform plugin '*'", exit 2."""
    result = invoke(tmp_path, "plugins", "deform.*")
    assert result.exit_code == 0, result.output
    assert [line.split()[0] for line in result.stdout.splitlines()] == ["deform.gmd", "deform.none", "deform.smd"]
    refused(tmp_path, ["plugins", "show", "deform.*"], 2, "'deform.*' is a wildcard, and show shows one plugin",
            "depthkit plugins list 'deform.*'")


def test_plugins_list_of_a_stage_lists_its_plugins(tmp_path):
    """Was "no plugin matches 'deform'", exit 1."""
    result = invoke(tmp_path, "plugins", "list", "deform")
    assert result.exit_code == 0, result.output
    assert [line.split()[0] for line in result.stdout.splitlines()] == ["deform.gmd", "deform.none", "deform.smd"]


# -- (5) DEPTHKIT_DEBUG=0 ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("value", "traceback"), [("0", False), ("off", False), (" False ", False), ("", False),
                                                  ("1", True), ("yes", True)])
def test_depthkit_debug_0_prints_no_traceback(tmp_path, monkeypatch, value, traceback):
    """`DEPTHKIT_DEBUG=0` printed the traceback of an internal error (any value that was set did)."""
    import depthkit.cli.plugins

    def bug(name: str):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(depthkit.cli.plugins, "find_plugin", bug)
    monkeypatch.setenv("DEPTHKIT_DEBUG", value)
    result = invoke(tmp_path, "plugins", "show", "linear")
    assert result.exit_code == 1
    assert ("Traceback (most recent call last)" in result.stderr) is traceback, result.stderr
    assert result.stderr.splitlines()[-1] == ("depthkit: error: internal error (ZeroDivisionError: a bug); please "
                                              "report it (DEPTHKIT_DEBUG=1 shows the traceback)")


# -- (6) fuse --poses WORD --------------------------------------------------------------------------------------
@pytest.mark.parametrize(("poses", "meant"), [("Estimate", "estimate"), ("DATASET", "dataset"), ("estimat", "estimate"),
                                              ("odometry", None)])
def test_fuse_poses_word_that_is_no_file_is_named(tmp_path, monkeypatch, poses, meant):
    """Was "Estimate: unknown trajectory format '(no suffix)': expected .txt (TUM), …", exit 1."""
    monkeypatch.chdir(tmp_path)
    seq, _ = write_sequence(tmp_path, 2)
    line = refused(tmp_path, ["fuse", tmp_path / "linear.yaml", "--dataset", seq, "--poses", poses, "--out",
                              tmp_path / "out"], 2, f"--poses {poses}: expected dataset, estimate or a trajectory file",
                   "no file is there")
    assert (f"did you mean '{meant}'?" in line) if meant else ("did you mean" not in line)


# -- (7) evaluate into a read-only file system ---------------------------------------------------------------------
@pytest.mark.parametrize("relative", [False, True])
def test_evaluate_into_a_read_only_file_system_is_a_usage_error(tmp_path, monkeypatch, small_disk, relative):
    """Was "--out e: cannot write beside it (…/.e.depthkit-claim: Read-only file system)", exit 1."""
    ro = small_disk("1m", read_only=True)
    ds = write_gradient_frames(tmp_path / "frames", 1)
    if relative:
        monkeypatch.chdir(ro)
    out = "e" if relative else str(ro / "e")
    one_line(invoke(tmp_path, "evaluate", tmp_path / "linear.yaml", "--dataset", ds, "--out", out), 2,
             f"--out {out}: cannot write in {ro} (a read-only file system)")
    assert list(ro.iterdir()) == []


# -- (8) a value that is no UTF-8, quoted in the line ----------------------------------------------------------
@pytest.mark.parametrize(("args", "said"), [
    (["batch", "{linear}", "--dataset", ".", "--out", "{out}", "--jobs", b"\xff"], "--jobs: expected a positive whole "
     "number or 'auto', got '\\xff'"),
    (["validate", "{linear}", "--set", b"predict.robust=\xff"], "parameter 'robust' must be a bool, got '\\xff'"),
    (["batch", "{linear}", "--dataset", ".", "--out", "{out}", "--jobs", b"caf\xc3\xa9"], "got 'caf\u00e9'"),
])
def test_a_value_that_is_no_utf8_is_shown_as_its_bytes(tmp_path, args, said):
    """Was "got '\\udcff'" (and "got 'caf\\udcc3\\udca9'" where the locale was not UTF-8)."""
    fill = {"{linear}": str(tmp_path / "linear.yaml"), "{out}": str(tmp_path / "out")}
    line = refused(tmp_path, [os.fsdecode(a) if isinstance(a, bytes) else fill.get(a, a) for a in args], 2, said)
    assert "udc" not in line


# -- (9) -p=KEY=VALUE in the chain --------------------------------------------------------------------------------
def test_chain_short_param_written_with_equals_says_how_it_was_read(tmp_path):
    """Was only "predict -p '=robust=false': expected KEY=VALUE (the KEY is empty)"."""
    refused(tmp_path, ["load", *INPUTS, "predict", "--plugin", "linear", "-p=robust=false", "export", "--out",
                       tmp_path / "out"], 2, "the KEY is empty", "-p=robust=false is read as -p '=robust=false': "
                                                                 "write -p robust=false")


# -- (10) standard output in Latin-1 --------------------------------------------------------------------------
@pytest.mark.parametrize(("args", "said"), [
    (["run", "--help"], "(a whole number \\u2265 0"),
    (["plugins", "show", "deform.smd"], "ARAP iterations (\\u2265 1; \\u2264 1000)"),
])
@pytest.mark.parametrize("encoding", ["latin-1", "cp1252"])
def test_help_on_a_latin1_stdout_is_written(tmp_path, args, said, encoding):
    """Was "internal error (UnicodeEncodeError: 'latin-1' codec can't encode character '\\u2265' …)", exit 1."""
    done = depthkit(*args, env={"PYTHONIOENCODING": encoding}, cwd=tmp_path)
    assert done.returncode == 0 and not done.stderr and said in done.stdout, (done.returncode, done.stderr)


def test_a_non_utf8_out_on_a_latin1_stdout_is_printed_as_its_bytes(tmp_path):
    """`batch` prints --out on stdout: was the internal error above after every frame had been written."""
    ds = write_gradient_frames(tmp_path / "frames", 1)
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    out = os.fsdecode(b"o\xff")
    done = subprocess.run([sys.executable, "-m", "depthkit.cli.main", "-q", "batch", "linear.yaml", "--dataset", ds,
                           "--samples", "10", "--no-meshes", "--out", out], capture_output=True, cwd=tmp_path,
                          env={**child_env(), "PYTHONIOENCODING": "latin-1"}, timeout=120)
    assert done.returncode == 0 and done.stdout == b"o\xff\n" and not done.stderr, done.stderr


# -- (11) -q pipelines show --------------------------------------------------------------------------------------
@pytest.mark.parametrize("args", [["pipelines", "show", "room"], ["pipelines", "room"], ["pipelines", "show", "room",
                                                                                          "-q"]])
def test_quiet_pipelines_show_prints_only_the_file(tmp_path, args):
    """Was the path of samples/room.yaml on stderr, -q or not."""
    result = invoke(tmp_path, *args)  # invoke gives -q first
    assert result.exit_code == 0 and result.stderr == "" and result.stdout.startswith("# The main job"), result.stderr
    loud = CliRunner().invoke(main, args[:3] if args[-1] == "-q" else args)
    assert loud.exit_code == 0 and loud.stderr.strip().endswith("room.yaml")


# -- (12) -qv after the subcommand -------------------------------------------------------------------------------
@pytest.mark.parametrize("flags", ["-qv", "-vq"])
def test_combined_short_flags_after_the_command_are_taken(tmp_path, flags):
    """Was "No such option '-q'" (or '-v'), exit 2."""
    result = CliRunner().invoke(main, ["validate", str(ROOM.parent / "room.yaml"), flags])
    assert result.exit_code == 0 and result.stderr == "", result.output
    assert result.stdout.startswith("1. segment.labels(")


def test_depthkit_help_is_the_help_of_depthkit_or_of_the_command_named():
    """`depthkit help` and `depthkit help run` said "No such command 'help'" (exit 2): they print `depthkit --help`
    and `depthkit run --help`; an unknown command after it is refused as before."""
    from click.testing import CliRunner

    from depthkit.cli.main import main

    for args, head in ((["help"], "Usage: depthkit [OPTIONS] COMMAND"), (["help", "run"], "Usage: depthkit run "),
                       (["help", "plugins", "list"], "Usage: depthkit plugins list ")):
        result = CliRunner().invoke(main, args, prog_name="depthkit")
        assert result.exit_code == 0 and result.output.startswith(head), (args, result.output)
    result = CliRunner().invoke(main, ["help", "bogus"], prog_name="depthkit")
    assert result.exit_code == 2 and "No such command 'bogus'" in result.output
