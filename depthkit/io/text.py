"""Reading a small text input (CSV, JSON, YAML) with one-line errors; a UTF-8 byte-order mark is accepted."""
from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

from depthkit.errors import DataError


def read_text(path: str | Path, what: str, error: type[Exception] = DataError, max_bytes: int | None = None) -> str:
    """The text of `path` (UTF-8, optional BOM stripped); `error(one line)` when it cannot be read.

    `max_bytes`: a longer file is refused (only that much is read). A named pipe is opened
    without waiting for a writer; one nothing writes to is refused, not waited on.

    >>> import tempfile, os
    >>> p = os.path.join(tempfile.mkdtemp(), "a.csv")
    >>> _ = open(p, "wb").write(b"\\xef\\xbb\\xbfu,v,depth\\n")
    >>> read_text(p, "points")
    'u,v,depth\\n'
    """
    path = Path(path)
    data = read_bytes(path, what, error, max_bytes)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:  # the line, and the byte: a Latin-1 'é' in a comment, or a binary file
        line = data[:err.start].count(b"\n") + 1
        raise error(f"{path}:{line}: {what} file is not UTF-8 text (byte {err.start}: "
                    f"{data[err.start:err.start + 1]!r})") from None


def refuse_nul(text: str, path: str | Path, expected: str, error: type[Exception] = DataError) -> None:
    """`error(one line)` naming the line and column of the first NUL character of `text`, read from `path`.

    Python's csv reader (3.11 on) and str.split keep a NUL inside a field: a name holding one matches no
    other name, and shows in no terminal. Many NULs (every other character) are UTF-16 text without a BOM.

    >>> refuse_nul("0001,a\\x00", "frames.csv", "'frame,scene' rows")
    Traceback (most recent call last):
    depthkit.errors.DataError: frames.csv: line 1: a NUL byte (column 7); expected plain text ('frame,scene' rows)
    """
    at = text.find("\x00")
    if at < 0:
        return
    line = text.count("\n", 0, at) + 1
    column = at - (text.rfind("\n", 0, at) + 1) + 1
    utf16 = " (UTF-16 text? save it as UTF-8)" if text.count("\x00") * 3 > len(text) else ""
    raise error(f"{path}: line {line}: a NUL byte (column {column}); expected plain text ({expected}){utf16}")


def read_bytes(path: str | Path, what: str, error: type[Exception] = DataError, max_bytes: int | None = None) -> bytes:
    """The bytes of `path`; `error(one line)` when it cannot be read.

    A named pipe is opened without waiting for a writer (one nothing writes to is refused, not
    waited on); a device (/dev/zero, a disk) is refused: reading it may never end.
    `max_bytes`: a longer file is refused (only that much is read).
    """
    from depthkit.io.paths import NUL_PROBLEM, has_nul

    if has_nul(path):
        raise error(f"{os.fspath(path)!r}: {what} path {NUL_PROBLEM}")
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
        if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) or stat.S_ISSOCK(mode):
            kind = "a socket" if stat.S_ISSOCK(mode) else "a device"
            raise error(f"{path}: {what} path is {kind}, not a file")
        fifo = stat.S_ISFIFO(mode)
        data = _read_bytes(path, fifo, max_bytes)
    except FileNotFoundError:
        from depthkit.io.paths import describe_missing

        raise error(describe_missing(path, what)) from None
    except IsADirectoryError:
        raise error(f"{path}: {what} path is a folder, not a file") from None
    except OSError as err:
        import errno

        if err.errno == errno.ELOOP:
            from depthkit.io.paths import describe_missing

            raise error(describe_missing(path, what)) from None
        raise error(f"{path}: cannot read the {what} file ({err.strerror or err.__class__.__name__})") from None
    if fifo and not data:
        raise error(f"{path}: {what} file is a named pipe (FIFO) that nothing writes to")
    if max_bytes is not None and len(data) > max_bytes:
        raise error(f"{path}: {what} file is larger than {max_bytes / 2**20:g} MB")
    return data


def _read_bytes(path: Path, fifo: bool, max_bytes: int | None) -> bytes:
    """At most `max_bytes` + 1 bytes of `path` (all of it when None); a FIFO opened without blocking on a writer."""
    fd = os.open(path, os.O_RDONLY | (os.O_NONBLOCK if fifo else 0))
    if fifo:
        os.set_blocking(fd, True)  # opened without waiting for a writer; now read as usual (EOF when none writes)
    with os.fdopen(fd, "rb") as fh:
        return fh.read() if max_bytes is None else fh.read(max_bytes + 1)


def read_json(path: str | Path) -> Any | None:
    """The JSON in `path`, or None when it is missing, unreadable or no regular file (for files depthkit wrote
    itself: `depthkit.io.jsonio.loads` undoes the writer's escapes; a named pipe put in their place is not
    waited on)."""
    from depthkit.io.jsonio import loads
    from depthkit.io.paths import is_regular

    if not is_regular(path):
        return None
    try:
        return loads(Path(path).read_bytes())
    except (OSError, ValueError, UnicodeDecodeError, RecursionError):
        return None
