"""Error types: every user mistake becomes one of these, never a traceback.

`UsageError` (exit code 2) is a mistake in how depthkit was called: an unknown
plugin or parameter, a malformed pipeline file. `DataError` (exit code 1) is a
problem with the data handed in: a missing file, a wrong dtype, NaN depth.
"""
from __future__ import annotations


class DepthkitError(Exception):
    """Base of all errors depthkit reports to a user in one line."""

    exit_code = 1


class UsageError(DepthkitError):
    """The command, pipeline or parameters are wrong (exit code 2)."""

    exit_code = 2


class DataError(DepthkitError):
    """An input file or array is missing, unreadable or invalid (exit code 1)."""

    exit_code = 1


class NoSpaceError(DataError):
    """Writing an output failed because its file system is full (exit code 1): later writes would fail too."""

    exit_code = 1


def cause_line(err: BaseException) -> str:
    """`Type: message` of a library's exception on one line, for the end of a one-line report.

    A multi-line message keeps the line that states the cause: its last `SomeError: ...` line
    where it holds one (TorchScript and other interpreters put their own traceback first and
    the error last), else its first line; a line longer than `MAX_CAUSE` characters is cut there.

    >>> cause_line(ValueError("bad shape"))
    'ValueError: bad shape'
    >>> cause_line(RuntimeError("The following operation failed.\\n  File x\\nRuntimeError: out of memory"))
    'RuntimeError: out of memory'
    """
    import re

    try:
        text = str(err)
    except Exception as inner:  # noqa: BLE001 - a plugin's exception whose __str__ itself fails
        return f"{type(err).__name__}, whose message cannot be shown ({type(inner).__name__} in its __str__)"
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    stated = [line for line in lines if re.match(r"^[A-Za-z_][\w.]*(Error|Exception): \S", line)]
    line = stated[-1] if stated else f"{type(err).__name__}: {lines[0]}" if lines else type(err).__name__
    return line if len(line) <= MAX_CAUSE else line[:MAX_CAUSE - 1] + "…"


#: Most characters of a cause `cause_line` keeps (a 1 MB message is one line of a terminal, not a megabyte).
MAX_CAUSE = 300
