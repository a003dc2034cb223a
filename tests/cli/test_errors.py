"""cli.errors: error lines and warnings are one line, whatever a file or frame name holds."""
from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

from depthkit.cli.errors import OneLineFormatter, one_line

REPO = Path(__file__).resolve().parents[2]


def test_an_error_line_shows_a_names_escape_sequence_as_its_escape():
    """Was: the ESC of a file name reached the terminal ("\\x1b[2J" cleared the screen). Line breaks (a carriage
    return overwrote the start of the line) are spaces, as they were."""
    line = one_line("in/a\x1b[2Jb\rc.png: RGB image file not found\nsecond line")
    assert line == "in/a\\x1b[2Jb c.png: RGB image file not found second line"


def test_a_warning_with_a_newline_in_a_name_is_one_line_but_a_traceback_keeps_its_lines():
    fmt = OneLineFormatter("depthkit: %(message)s")
    record = logging.LogRecord("depthkit", logging.WARNING, __file__, 1, "%s: only %d samples", ("n\nl", 3), None)
    assert fmt.format(record) == "depthkit: n l: only 3 samples"  # was two lines
    try:
        raise ValueError("boom")
    except ValueError:
        record = logging.LogRecord("depthkit", logging.DEBUG, __file__, 1, "bug", (), sys.exc_info())
    assert "Traceback" in fmt.format(record) and "\n" in fmt.format(record)


def test_the_command_line_error_names_a_file_with_an_escape_sequence_safely(tmp_path):
    """A real `depthkit run` whose --rgb names a missing file holding ESC: one stderr line, the ESC escaped."""
    (tmp_path / "lin.yaml").write_text("- {stage: predict, plugin: linear}\n")
    bad = str(tmp_path / "a\x1b[31mred.png")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([sys.executable, "-m", "depthkit", "run", str(tmp_path / "lin.yaml"), "--rgb", bad,
                        "--sparse", bad, "--intrinsics", bad, "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, env=env, timeout=120)
    lines = r.stderr.strip().splitlines()
    assert r.returncode in (1, 2) and len(lines) == 1 and "\x1b" not in r.stderr and "a\\x1b[31mred.png" in lines[0]
