"""A new user's first day through the command line (in process; a child process where a signal is the point): each
case was a defect before (the numbers with spaces stay accepted).

- Ctrl-C while the command line still imported click (the first few hundred ms): a KeyboardInterrupt traceback;
  while it imported the subcommand's module: a blank stderr line before the one line (and the handler that fixes
  it must stay out of the pool's workers, which import the console script);
- `depthkit --out DIR run P`: "No such option '--out'. Did you mean '--quiet'?"; `depthkit run P --validate`:
  "Did you mean '--max-side'?" (validate is a command); `run P --jobs 2`: "Did you mean one of: '--beams',
  '--noise'?" (an option of evaluate, batch and fuse);
- numbers written another way: `--max-side 1e3` was "'1e3' is not a valid integer range", `--set
  deform.iterations=1,5` "must be a int", `--simplify 2` "2.0 is not in the range 0<x<=1"; now plain words
  and how to write it (`1000`, a decimal point);
- `--out FILE`: "Directory 'FILE' is a file" (click's words);
- `depthkit sfm FILE`: "image folder not found" for a file that is there;
- `depthkit run samples/room.yml` (or `roomm`): "pipeline file not found" without the name meant;
- `depthkit plugins lst`: "unknown plugin 'lst'"; `depthkit pipelines shw room`: "Got unexpected extra argument (room)";
- `--out=~/runs/a` (no shell expands ~ after =): a folder named ~ in the current folder; `batch` on a dataset
  without samples printed its notice before refusing --out (two lines);
- `depthkit view FILE.ply` (a mesh or point cloud, the first thing a user tries on scene.ply): "Invalid value for
  'OUT': Directory 'FILE.ply' is a file" whatever the file held; a folder of PLYs said only "not a depthkit output
  folder".
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cases import child_env, write_frame
from cli_result import SIGINT_AT_IMPORT, depthkit, one_line, refused
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames

from depthkit.cli.main import main


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """One tiny frame (rgb.png, sparse.csv, k.json, linear.yaml, mesh.yaml, …; see `cases.write_frame`)."""
    root = tmp_path_factory.mktemp("newuser")
    write_frame(root)
    return root


def frame_args(inputs: Path, out: Path, pipeline: str = "linear.yaml") -> list[str | Path]:
    return ["run", inputs / pipeline, "--rgb", inputs / "rgb.png", "--sparse", inputs / "sparse.csv",
            "--intrinsics", inputs / "k.json", "--out", out]


# -- Ctrl-C in the first second ------------------------------------------------------------------------------
@pytest.mark.usefixtures("sigint_default")
@pytest.mark.parametrize("module", ["click", "depthkit.cli.run"])
def test_ctrl_c_while_the_command_line_imports_is_one_line(inputs, tmp_path, module):
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-c", SIGINT_AT_IMPORT, module, *map(str, frame_args(inputs, out))],
                          capture_output=True, text=True, env=child_env(), timeout=120)
    assert done.returncode == 130 and done.stderr.count("\n") == 1, (done.returncode, done.stderr)
    assert done.stderr.startswith("depthkit: error: interrupted by SIGINT"), done.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.usefixtures("sigint_default")
@pytest.mark.skipif(not (Path(sys.executable).parent / "depthkit").is_file(), reason="needs the console script")
def test_ctrl_c_of_a_pool_run_through_the_console_script_is_one_line(tmp_path):
    """The pool's workers import the console script (spawn's main module): they must not take the command line's
    early handlers, or the driver's SIGTERM to a worker printed "interrupted by SIGTERM" beside the one line."""
    import signal
    import time

    write_gradient_frames(tmp_path / "ds", 60)
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: guided}\n")
    proc = subprocess.Popen([str(Path(sys.executable).parent / "depthkit"), "evaluate", str(tmp_path / "linear.yaml"),
                             "--dataset", str(tmp_path / "ds"), "--samples", "20", "--jobs", "2", "--out",
                             str(tmp_path / "out")], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=child_env())
    assert proc.stderr is not None
    lines = []
    for line in proc.stderr:  # the first progress line: both workers are up and running frames
        lines.append(line)
        if line.startswith("evaluate: ["):
            break
    time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    rest = proc.stderr.read()
    assert proc.wait(60) == 130
    errors = [ln for ln in (lines + rest.splitlines()) if ln.startswith("depthkit: error:")]
    assert len(errors) == 1 and "interrupted by SIGINT" in errors[0], lines + [rest]


# -- options in the wrong place, numbers written another way --------------------------------------------------
def cli(*args: str | Path, env: dict[str, str] | None = None):
    return CliRunner().invoke(main, [str(a) for a in args], env=env, prog_name="depthkit")


def test_an_option_of_the_command_given_before_it_says_where_it_goes(inputs, tmp_path):
    one_line(cli("--out", tmp_path / "o", *frame_args(inputs, tmp_path / "o")[:-2]), 2,
             "'--out' is an option of 'depthkit run': give it after the command")
    one_line(cli("--dataset", inputs / "data"), 2, "'--dataset' is an option of a command (evaluate, batch, fuse)")
    one_line(cli("--bogus", "run"), 2, "No such option '--bogus'")  # no command has it: click's own words
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("option", ["--validate", "--evaluate"])
def test_an_option_named_like_a_command_names_the_command(inputs, tmp_path, option):
    line = one_line(cli(*frame_args(inputs, tmp_path / "o"), option), 2, f"No such option '{option}' of 'depthkit run'")
    assert f"'{option[2:]}' is a command of its own" in line and f"depthkit {option[2:]} …" in line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("extra", "needle"), [
    (("--jobs", "2"), "No such option '--jobs' of 'depthkit run'; it is an option of depthkit evaluate, batch, fuse"),
    (("--dataset", "d"), "it is an option of depthkit evaluate, batch, fuse"),
])
def test_another_commands_option_names_that_command(inputs, tmp_path, extra, needle):
    """click suggested '--beams' / '--noise' for `run … --jobs 2`."""
    one_line(cli(*frame_args(inputs, tmp_path / "o"), *extra), 2, needle)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("extra", "needle"), [
    (("--max-side", "1e3"), "'1e3' is not a whole number (write it in plain digits: 1000)"),
    (("--max-side", "0x10"), "'0x10' is not a whole number (write it in decimal digits: 16)"),
    (("--max-side", "1,5"), "'1,5' is not a whole number (one whole number, without commas)"),
    (("--max-depth", "1,5"), "'1,5' is not a number (write a decimal point, not a comma: 1.5)"),
    (("--max-depth", "far"), "Invalid value for '--max-depth': 'far' is not a number"),
    (("--simplify", "2"), "'--simplify': 2.0 is out of range: expected more than 0 and at most 1"),
    (("--min-piece-faces", "-1"), "-1 is out of range: expected from 0 to 2147483647"),
    (("--set", "deform.iterations=1,5"), "parameter 'iterations' must be an int, got '1,5' (one whole number"),
    (("--set", "deform.iterations=1e3"), "must be an int, got '1e3' (write it in plain digits: 1000)"),
    (("--set", "deform.smoothed_alpha=0,5"), "must be a float, got '0,5' (write a decimal point, not a comma: 0.5)"),
])
def test_a_number_written_another_way_says_how_to_write_it(inputs, tmp_path, extra, needle):
    one_line(cli(*frame_args(inputs, tmp_path / "o", "mesh.yaml"), "--labels", inputs / "labels.png", *extra), 2,
             needle)
    assert list(tmp_path.iterdir()) == []


def test_numbers_with_spaces_are_taken(inputs, tmp_path):
    result = cli("-q", *frame_args(inputs, tmp_path / "o"), "--max-side", " 40 ", "--max-depth", " 1e3 ")
    assert result.exit_code == 0 and (tmp_path / "o" / "depth.npy").is_file(), result.output


def test_out_naming_a_file_says_so_in_plain_words(inputs, tmp_path):
    (tmp_path / "afile").write_text("mine")
    one_line(cli(*frame_args(inputs, tmp_path / "afile")), 2, "'--out':", "afile' is a file, not a folder")
    assert (tmp_path / "afile").read_text() == "mine"


# -- depthkit view on what a new user points it at ------------------------------------------------------------
@pytest.fixture(scope="module")
def plys(tmp_path_factory) -> Path:
    """mesh.ply (a box), points.ply (50 points) and files that are no PLY, in one folder."""
    import open3d as o3d

    root = tmp_path_factory.mktemp("plys")
    mesh = o3d.geometry.TriangleMesh.create_box(0.5, 0.4, 0.3).translate((-0.25, -0.2, 2.0))
    mesh.paint_uniform_color((0.8, 0.3, 0.2))
    assert o3d.io.write_triangle_mesh(str(root / "mesh.ply"), mesh)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).random((50, 3)) + (0, 0, 2)))
    assert o3d.io.write_point_cloud(str(root / "points.ply"), cloud)
    (root / "empty.ply").write_bytes(b"")
    (root / "notes.ply").write_text("not a mesh\n")
    (root / "photo.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    (root / "cut.ply").write_bytes((root / "mesh.ply").read_bytes()[:300])
    return root


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


HEADLESS = {"DISPLAY": "", "WAYLAND_DISPLAY": ""}


@pytest.mark.parametrize(("name", "code", "needle"), [
    ("missing.ply", 2, "missing.ply: not found (expected a depthkit output folder or a PLY file)"),
    ("empty.ply", 1, "empty.ply: is empty, not a PLY file"),
    ("notes.ply", 2, "notes.ply: not a PLY file (its first line is not 'ply')"),
    ("photo.png", 2, "photo.png: not a PLY file"),
    ("cut.ply", 1, "cut.ply: truncated or malformed PLY"),
])
def test_view_of_a_bad_file_is_one_line(plys, tmp_path, name, code, needle):
    before = snapshot(plys)
    one_line(cli("view", plys / name, "--save", tmp_path / "p.png", env=HEADLESS), code, needle)
    assert snapshot(plys) == before and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["mesh.ply", "points.ply"])
def test_view_of_a_ply_file_draws_it_offscreen_or_says_why(plys, tmp_path, name):
    import cv2

    before = snapshot(plys)
    one_line(cli("view", plys / name, env=HEADLESS), 2, "there is no display (DISPLAY is not set)",
             "give --save FILE.png to draw it offscreen")
    one_line(cli("view", plys / name, "--no-window", env={"DISPLAY": ":0"}), 2, "--no-window was given")
    result = cli("-q", "view", plys / name, "--save", tmp_path / "p.png", "--size", "80x60", env=HEADLESS)
    assert result.exit_code == 0 and result.stdout.strip() == str(tmp_path / "p.png"), result.output
    image = cv2.imread(str(tmp_path / "p.png"))
    assert image.shape == (60, 80, 3) and (image.min(axis=2) < 200).any()  # something drawn on the white
    assert snapshot(plys) == before


def test_view_of_a_folder_of_plys_names_one_to_view(plys, tmp_path):
    line = one_line(cli("view", plys, env=HEADLESS), 2, "not a depthkit output folder")
    assert "PLY files: view one, e.g. depthkit view " in line


def test_sfm_on_a_file_says_it_is_a_file(tmp_path):
    """`depthkit sfm VIDEO.mp4 --out M` (a file where a folder of images goes) said "image folder not found"."""
    (tmp_path / "clip.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42")
    one_line(cli("sfm", tmp_path / "clip.mp4", "--out", tmp_path / "model"), 1,
             "clip.mp4: is a file, not a folder of images")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]


@pytest.mark.parametrize(("typed", "needle"), [
    ("samples/room.yml", "; did you mean samples/room.yaml?"),
    ("samples/nyu-object.yaml", "; did you mean samples/nyu-objects.yaml?"),
    ("roomm", "; did you mean the shipped 'room'?"),
])
def test_a_pipeline_path_a_letter_off_names_the_one_meant(typed, needle, monkeypatch):
    """`samples/room.yml` (or `roomm`) said only "pipeline file not found (nor a shipped pipeline: …)"."""
    monkeypatch.chdir(Path(__file__).resolve().parents[2])  # the checkout: samples/ beside
    line = one_line(cli("validate", typed), 2, f"{typed}: pipeline file not found (nor a shipped pipeline: ")
    assert line.endswith(needle), line


def test_a_pipeline_path_near_nothing_suggests_nothing(tmp_path):
    line = one_line(cli("validate", tmp_path / "xyz.yaml"), 2, "pipeline file not found")
    assert "did you mean" not in line


def test_an_option_of_the_chain_s_export_given_to_a_stage_names_export(inputs, tmp_path):
    """`depthkit load … predict --plugin linear --out DIR export` suggested the options of run, evaluate, …"""
    args = ["load", "--rgb", inputs / "rgb.png", "--sparse", inputs / "sparse.csv", "--intrinsics", inputs / "k.json",
            "predict", "--plugin", "linear", "--out", tmp_path / "o", "export"]
    one_line(cli(*args), 2, "No such option '--out' of 'depthkit load predict'; it is an option of "
                            "'depthkit load export'")
    assert list(tmp_path.iterdir()) == []


def test_view_of_a_ply_file_on_a_display_without_a_window_says_why(plys):
    """DISPLAY names no X server (a stale ssh -X): the window failed and the preview went to FILE.ply/preview.png,
    "cannot write it (File exists)"."""
    before = snapshot(plys)
    one_line(cli("view", plys / "points.ply", env={"DISPLAY": ":987", "WAYLAND_DISPLAY": ""}), 2,
             "points.ply: no Open3D window on this display", "give --save FILE.png")
    assert snapshot(plys) == before


def test_a_copy_of_a_shipped_pipeline_says_where_its_inputs_were_looked_for(tmp_path):
    """`depthkit pipelines show room > my.yaml; depthkit run my.yaml --out o`: "…/room/rgb.png: RGB image file not
    found", a path the user never typed; now the pipeline, the input and that its inputs are relative to it."""
    shown = cli("pipelines", "show", "room")
    assert shown.exit_code == 0, shown.output
    (tmp_path / "my.yaml").write_text(shown.stdout)
    for args, owner in ((["-q", "run", tmp_path / "my.yaml", "--out", tmp_path / "o"], ""),
                        (["validate", tmp_path / "my.yaml"], "depthkit run's ")):  # validate has no --rgb
        one_line(cli(*args), 1, "my.yaml: input 'rgb': ", "room/rgb.png not found (a pipeline's inputs are relative to "
                 f"its own folder; {owner}--rgb FILE overrides it)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["my.yaml"]


@pytest.mark.parametrize(("args", "needle"), [
    (("plugins", "lst"), "No such command 'lst'. Did you mean 'list'?"),
    (("plugins", "shwo", "smd"), "No such command 'shwo'. Did you mean 'show'?"),
    (("pipelines", "shw", "room"), "No such command 'shw'. Did you mean 'show'?"),
])
def test_a_subcommand_of_plugins_or_pipelines_a_letter_off_is_named(args, needle):
    """`plugins lst` said "unknown plugin 'lst'", `pipelines shw room` "Got unexpected extra argument (room)"."""
    one_line(cli(*args), 2, needle)


def test_a_name_in_place_of_the_subcommand_still_shows_it():
    for args, first in ((("plugins", "smd"), "deform.smd"), (("pipelines", "room"), "# The main job")):
        result = cli(*args)
        assert result.exit_code == 0 and result.stdout.startswith(first), result.output


def test_an_out_starting_with_an_unexpanded_tilde_is_refused(inputs, tmp_path, monkeypatch):
    """`--out=~/runs/a` (bash expands ~ only at the start of a word, not after '='): a folder named '~' appeared in
    the current folder; a folder '~' that is there already is taken as meant."""
    monkeypatch.chdir(tmp_path)
    one_line(cli(*frame_args(inputs, "PLACEHOLDER")[:-2], "--out=~/runs/a"), 2,
             "--out ~/runs/a: starts with '~', which was not expanded to a home folder")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "~").mkdir()
    assert cli("-q", *frame_args(inputs, "PLACEHOLDER")[:-2], "--out=~/runs/a").exit_code == 0
    assert (tmp_path / "~" / "runs" / "a" / "depth.npy").is_file()


def test_a_refused_batch_out_is_the_only_line(tmp_path):
    """`batch` on a dataset without sparse input printed its notice ("drawing 200 random samples per frame") before
    refusing --out: two lines."""
    write_gradient_frames(tmp_path / "ds", 2)
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    refused(depthkit("batch", tmp_path / "linear.yaml", "--dataset", tmp_path / "ds", "--out", tmp_path / "mine"), 2,
            "folder holds files depthkit did not write (notes.txt)")
    assert [p.name for p in (tmp_path / "mine").iterdir()] == ["notes.txt"]


@pytest.mark.parametrize("second", [["--out", "b"], ["--out=b"]])
def test_a_value_option_given_twice_is_refused_instead_of_taking_the_last(inputs, tmp_path, second):
    """`run … --out a … --out b` wrote to b without a word (click keeps the last value)."""
    args = [*frame_args(inputs, tmp_path / "a"), *[s.replace("b", str(tmp_path / "b")) for s in second]]
    one_line(cli(*args), 2, "--out given twice (--out", "then --out", "give it once")
    assert list(tmp_path.iterdir()) == []


def test_options_that_take_several_values_may_repeat(inputs, tmp_path):
    out = tmp_path / "o"
    done = cli(*frame_args(inputs, out), "--set", "predict.robust=false", "--set", "predict.robust=false", "-q")
    assert done.exit_code == 0, done.output
    assert (out / "depth.npy").is_file()
