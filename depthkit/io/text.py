"""Reading a small text input (CSV, JSON, YAML) with one-line errors; a UTF-8 byte-order mark is accepted."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from depthkit.errors import DataError


def read_text(path: str | Path, what: str, error: type[Exception] = DataError) -> str:
    """The text of `path` (UTF-8, optional BOM stripped); `error(one line)` when it cannot be read.

    >>> import tempfile, os
    >>> p = os.path.join(tempfile.mkdtemp(), "a.csv")
    >>> _ = open(p, "wb").write(b"\\xef\\xbb\\xbfu,v,depth\\n")
    >>> read_text(p, "points")
    'u,v,depth\\n'
    """
    path = Path(path)
    try:
        data = path.read_bytes()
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
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise error(f"{path}: {what} file is not UTF-8 text (byte {err.start})") from None


def read_json(path: str | Path) -> Any | None:
    """The JSON in `path`, or None when it is missing or unreadable (for files depthkit wrote itself:
    `depthkit.io.jsonio.loads` undoes the writer's escapes)."""
    from depthkit.io.jsonio import loads

    try:
        return loads(Path(path).read_bytes())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
