"""Atomic file writes: write to a temporary file beside the target, then rename."""
from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from depthkit.errors import DataError


def replaceable(path: str | Path) -> bool:
    """True when `path` is absent, a regular file or a link: what `atomic_path` may rename a new file over (a
    device node, a FIFO, a socket or a folder would be replaced by a plain file)."""
    path = Path(path)
    return not os.path.lexists(path) or path.is_symlink() or path.is_file()


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path with the same suffix as `path`; on success it replaces `path`.

    On an exception the temporary file is removed and `path` is left untouched (an OSError becomes a DataError
    that names `path`, raised from it). An existing `path` that is not a regular file (or a link) is a
    DataError before anything is written.
    """
    path = Path(path)
    if not replaceable(path):
        raise DataError(f"{path}: exists and is not a regular file (a device, FIFO, socket or folder); not replaced")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # the hidden name is `.<stem>.<8 random>` + suffix: a long stem is cut so that a valid name stays valid
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem[:120]}.", suffix=path.suffix, dir=path.parent)
    except OSError as err:  # name the file asked for, not the hidden temporary one
        raise DataError(f"{path}: cannot write it ({err.strerror or err.__class__.__name__})") from None
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs should get the usual permissions
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        if not tmp_path.exists() or tmp_path.stat().st_size == 0:
            raise DataError(f"{path}: writing produced no data")
        os.replace(tmp_path, path)
    except OSError as err:  # e.g. ENOSPC at write or close, which names no file; chained for the errno
        why = err.strerror or str(err)
        if err.errno == errno.EFBIG and (limit := size_limit_reached(tmp_path)):
            why = f"{why}: {limit}"
        raise DataError(f"{path}: cannot write it ({why})") from err
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def size_limit_reached(tmp: str | Path) -> str:
    """"reached the file-size limit of N bytes (ulimit -f)" when one is set and the file at `tmp` reached it, else
    "" (for writers that say nothing of EFBIG: torch's "unexpected pos 64 vs 0", RPly's "Failed writing y …")."""
    import resource

    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if soft == resource.RLIM_INFINITY:
        return ""
    try:
        size = os.stat(tmp).st_size
    except OSError:
        return ""
    return f"reached the file-size limit of {soft} bytes (ulimit -f)" if size >= soft else ""


def write_atomic(path: str | Path, writer: Callable[[Path], object]) -> Path:
    """Call `writer(tmp_path)`; a False return or an exception leaves no file at `path`."""
    with atomic_path(path) as tmp:
        if writer(tmp) is False:
            raise DataError(f"{path}: the writer reported failure")
    return Path(path)


def write_text_atomic(path: str | Path, text: str) -> Path:
    """UTF-8 text; a name decoded from a non-UTF-8 path (surrogate escapes) is written back as its own bytes."""
    data = text.encode("utf-8", "surrogateescape")
    return write_atomic(path, lambda p: p.write_bytes(data))


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    return write_atomic(path, lambda p: p.write_bytes(data))


def write_json(path: str | Path, data: Any, indent: int = 2) -> Path:
    """Stable strict JSON text (keys in insertion order, trailing newline), written atomically.

    NaN/inf become null and non-UTF-8 strings are escaped (`depthkit.io.jsonio`, depthkit's one JSON writer).
    """
    from depthkit.io.jsonio import dumps

    return write_text_atomic(path, dumps(data, indent=indent) + "\n")
