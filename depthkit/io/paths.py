"""Why an input path cannot be read as a file, in words: missing, a broken or looping symbolic link, a folder."""
from __future__ import annotations

import errno
import os
from pathlib import Path


def file_problem(path: str | os.PathLike) -> str | None:
    """None for a readable regular file's path, else what is wrong with it (for a one-line message).

    >>> file_problem("/no/such/file")
    'not found'
    """
    try:
        os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            return f"is a broken symbolic link (to {os.readlink(os.fspath(path))}, which does not exist)"
        return "not found"
    except OSError as err:
        if err.errno == errno.ELOOP:
            return "is a symbolic link loop (it never reaches a file)"
        return f"cannot be read ({err.strerror or err.__class__.__name__})"
    if Path(path).is_dir():
        return "is a folder, not a file"
    return None


def describe_missing(path: str | os.PathLike, what: str) -> str:
    """`"<path>: <what> file not found"`, or the symbolic-link / folder problem instead of "not found"."""
    problem = file_problem(path) or "not found"
    shown = os.fspath(path)
    if problem == "not found":
        return f"{shown}: {what} file not found"
    return f"{shown}: {what} file {problem}"
