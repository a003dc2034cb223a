"""A new user's first day, through the real command line (one child process each): each case was a defect before.

- Ctrl-C while the command line still imported click (the first few hundred ms): a KeyboardInterrupt traceback;
  while it imported the subcommand's module: a blank stderr line before the one line;
- `depthkit --out DIR run P`: "No such option '--out'. Did you mean '--quiet'?"; `depthkit run P --validate`:
  "Did you mean '--max-side'?" (validate is a command);
- numbers written another way: `--max-side 1e3` was "'1e3' is not a valid integer range", `--set
  deform.iterations=1,5` "must be a int"; now plain words and how to write it (`1000`, a decimal point);
- `--out FILE`: "Directory 'FILE' is a file" (click's words);
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from cases import child_env, write_frame
from cli_result import one_line
from click.testing import CliRunner

from depthkit.cli.main import main


def depthkit(*args: str | Path, env: dict[str, str] | None = None, cwd: Path | None = None,
             timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "depthkit.cli.main", *map(str, args)], capture_output=True,
                          text=True, env={**child_env(), **(env or {})}, cwd=cwd, timeout=timeout)


def refused(done: subprocess.CompletedProcess, code: int, *needles: str) -> str:
    """The one stderr line of a refused command: exit `code`, "depthkit: error: ", no traceback, each needle."""
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert done.returncode == code and len(lines) == 1, (done.returncode, done.stderr)
    assert lines[0].startswith("depthkit: error: ") and "internal error" not in lines[0], lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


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
#: The child: the command line run as a program (`python -m depthkit.cli.main ARGS`), with a real SIGINT sent to
#: itself at the moment the module named by argv[1] is first imported.
SIGINT_AT_IMPORT = """
import os, runpy, signal, sys
target = sys.argv.pop(1)
class Trap:
    def find_spec(self, name, path=None, target_=None):
        if name == target:
            sys.meta_path.remove(self)
            os.kill(os.getpid(), signal.SIGINT)
        return None
sys.meta_path.insert(0, Trap())
sys.argv[0] = "depthkit"
runpy.run_module("depthkit.cli.main", run_name="__main__")
"""


@pytest.mark.usefixtures("sigint_default")
@pytest.mark.parametrize("module", ["click", "depthkit.cli.run"])
def test_ctrl_c_while_the_command_line_imports_is_one_line(inputs, tmp_path, module):
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-c", SIGINT_AT_IMPORT, module, *map(str, frame_args(inputs, out))],
                          capture_output=True, text=True, env=child_env(), timeout=120)
    assert done.returncode == 130 and done.stderr.count("\n") == 1, (done.returncode, done.stderr)
    assert done.stderr.startswith("depthkit: error: interrupted by SIGINT"), done.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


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
    (("--max-side", "1e3"), "'1e3' is not a whole number (write it in plain digits: 1000)"),
    (("--max-side", "0x10"), "'0x10' is not a whole number (write it in decimal digits: 16)"),
    (("--max-side", "1,5"), "'1,5' is not a whole number (one whole number, without commas)"),
    (("--max-depth", "1,5"), "'1,5' is not a number (write a decimal point, not a comma: 1.5)"),
    (("--max-depth", "far"), "Invalid value for '--max-depth': 'far' is not a number"),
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
