"""In-process CLI runs of the reliability tests that check a refusal leaves no --out and the inputs unchanged."""
from __future__ import annotations

import hashlib
from pathlib import Path

from cli_result import one_line
from click.testing import CliRunner

from depthkit.cli.main import main


def digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def invoke(tmp_path: Path, *args):
    (tmp_path / "linear.yaml").write_text("- {stage: predict, plugin: linear}\n")
    return CliRunner().invoke(main, ["-q", *[str(a) for a in args]])


def refused(tmp_path: Path, inputs: Path, code: int, args: list, *needles: str) -> str:
    """The one line of a command refused with exit `code`, which leaves no --out and `inputs` as they were."""
    before = digest(inputs)
    line = one_line(invoke(tmp_path, *args), code, *needles)
    assert not (tmp_path / "out").exists() and digest(inputs) == before
    return line
