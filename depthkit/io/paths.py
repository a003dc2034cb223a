"""Why an input path cannot be read as a file, in words: missing, a broken or looping symbolic link, a folder, and
(for a file found inside a dataset folder) a named pipe, socket or device."""
from __future__ import annotations

import errno
import os
import re
import stat
from pathlib import Path


def shown(text: str | os.PathLike) -> str:
    """`text` (a path, or a message naming one) for a line a person reads: the bytes of a name that is not UTF-8
    (Python's surrogate escapes, U+DC80..U+DCFF) as `\\xNN`, as the error lines show them, not as `\\udcNN`.

    >>> shown(os.fsdecode(b"caf\\xe9/out")), shown("\\udcc3\\udcbc")
    ('caf\\\\xe9/out', 'ü')
    """
    return _ESCAPED.sub(_as_bytes, os.fspath(text))


#: Runs of Python's surrogate escapes of the bytes 0x80..0xFF (other lone surrogates are no byte: left as they are).
_ESCAPED = re.compile("[\udc80-\udcff]+")


def _as_bytes(run: re.Match) -> str:
    """A run of escaped bytes decoded as UTF-8 where it is (a C locale escapes a valid 'ü' too), else as \\xNN."""
    return bytes(ord(ch) - 0xDC00 for ch in run.group()).decode("utf-8", "backslashreplace")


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


def is_regular(path: str | os.PathLike) -> bool:
    """Whether `path` is a regular file (links followed); False, never an error, for anything else or a name the
    system refuses (too long, not permitted), where `Path.is_file()` raises.

    >>> is_regular("/dev/null"), is_regular("/no/such/file"), is_regular("x" * 300)
    (False, False, False)
    """
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except (OSError, ValueError):
        return False


def special_kind(path: str | os.PathLike) -> str | None:
    """'a named pipe (FIFO)', 'a socket' or 'a device' for such a path (links followed), else None.

    >>> special_kind("/dev/null")
    'a device'
    """
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISFIFO(mode):
        return "a named pipe (FIFO)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return None


def entry_problem(path: str | os.PathLike) -> str | None:
    """`file_problem`, and also a named pipe, socket or device: what is wrong with a file found inside a dataset
    folder, where only a regular file can be meant (a FIFO there would block its reader, and `is_file()` is
    False for it, so it was taken for no file at all). A file named on the command line may be a pipe
    (`<(...)`): `depthkit.io.text.read_bytes` reads those.

    >>> entry_problem("/dev/null")
    'is a device, not a regular file'
    """
    problem = file_problem(path)
    if problem is not None:
        return problem
    kind = special_kind(path)
    return None if kind is None else f"is {kind}, not a regular file"


def present(path: Path, what: str) -> bool:
    """Whether a dataset's optional file `path` is there: False when nothing has that name, True for a regular file.

    Anything else by that name (a folder, a named pipe, a socket, a device, a broken or looping link) is a
    DataError naming it and `what` was expected: read as "absent", the file was skipped without a word.
    """
    from depthkit.errors import DataError

    if not os.path.lexists(path):
        return False
    problem = entry_problem(path)
    if problem is not None:
        raise DataError(f"{path}: {problem}; expected {what}")
    return True
