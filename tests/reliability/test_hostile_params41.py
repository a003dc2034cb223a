"""Hostile plugin parameters (round 41), through the command line in process (CliRunner): each case was a defect
before (the docstring of each test says how); a refusal is one line naming the stage, the parameter and what was
expected, with no --out left.

The hunt behind it (`--set stage.param=...` on validate and run of samples/room.yaml, every shipped plugin's
parameters at 0, -1, NaN, ±inf, ±1e300, 2**31, 1e20, their bounds and just past them, a string, a bool, a list,
a dict, an empty string; stage chains out of order, twice, export missing or twice, a plugin of another stage,
unknown -p keys) found the rest refused in one line or run to the end.

- `segment.labels` `names: {1: floor, "1": wall}`: one class named twice (an int and a text key) kept the last
  name silently; refused, naming the class and both spellings. `names: {"1_0": x}` was class 10 (Python's int()
  reads '1_0' and '٣'); a text class id is now decimal digits only;
- `deform.iterations=null`: the line said "needs a int"; it says "needs an int";
- `predict.guided` `use: none` with `barrier: 3`, and `exact: false` with `edge_fill: 0.9`: validate and run took
  a value that changes nothing (no barrier without labels/edges; edge_fill spreads the exact correction only);
  refused, as deform's smoothed_alpha with the spokes energy is.
"""
from __future__ import annotations

from pathlib import Path

import pytest
from cli_result import one_line
from click.testing import CliRunner

from depthkit.cli.main import main

ROOM = Path(__file__).resolve().parents[2] / "samples" / "room.yaml"


def refused(tmp_path: Path, command: str, sets: list[str], code: int, *needles: str) -> str:
    args = ["-q", command, str(ROOM), *[a for s in sets for a in ("--set", s)]]
    if command == "run":
        args += ["--out", str(tmp_path / "out")]
    line = one_line(CliRunner().invoke(main, args), code, *needles)
    assert not (tmp_path / "out").exists()
    return line


@pytest.mark.parametrize("command", ["validate", "run"])
def test_a_label_class_named_twice_in_two_spellings_is_refused(tmp_path, command):
    """Was exit 0 on both, class 1 named 'wall' (the last key) and 'floor' dropped without a word."""
    refused(tmp_path, command, ['segment.names={1: floor, "1": wall}'], 2,
            "segment.labels: names: class id 1 is given twice (1 and '1')")


def test_a_label_names_file_with_one_class_twice_is_refused(tmp_path):
    """A JSON names file {"1": "a", "01": "b"} was read as class 1 = 'b'."""
    names = tmp_path / "names.json"
    names.write_text('{"1": "a", "01": "b"}')
    refused(tmp_path, "run", [f"segment.names_file={names}"], 2,
            f"segment.labels: {names}: class id 1 is given twice ('1' and '01')")


def test_a_text_class_id_is_decimal_digits_only(tmp_path):
    """'1_0' was class 10 (int() reads underscores), so a typo named another class."""
    refused(tmp_path, "validate", ['segment.names={"1_0": box}'], 2, "class id '1_0' is not an integer")


def test_an_int_parameter_given_null_says_an_int(tmp_path):
    """The line said "parameter 'iterations' needs a int, got null"."""
    refused(tmp_path, "run", ["deform.iterations=null"], 2, "deform.smd: parameter 'iterations' needs an int, got null")


@pytest.mark.parametrize("command", ["validate", "run"])
@pytest.mark.parametrize(("sets", "needle"), [
    (["predict.use=none", "predict.barrier=3"],
     "predict.guided: parameter 'barrier' (3.0) applies with barriers (use: auto, labels or edges) only"),
    (["predict.exact=false", "predict.edge_fill=0.9"],
     "predict.guided: parameter 'edge_fill' (0.9) applies with exact: true only"),
])
def test_a_guided_parameter_that_would_change_nothing_is_refused(tmp_path, command, sets, needle):
    """Was exit 0: the value was read and never used, the map the same as without it."""
    refused(tmp_path, command, sets, 2, needle)
