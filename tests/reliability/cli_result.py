"""The check the in-process hostile tests share: a CliRunner result refused in one line."""
from __future__ import annotations


def one_line(result, code: int, *needles: str) -> str:
    """The one stderr line of a refused command: exit `code`, "depthkit: error: ", no internal error, each needle."""
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert result.exit_code == code and len(lines) == 1, (result.exit_code, result.output)
    assert lines[0].startswith("depthkit: error: ") and "internal error" not in lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]
