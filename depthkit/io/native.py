"""Keep native libraries' own lines (libpng, libjpeg, OpenCV, Open3D) off an error path.

C/C++ libraries write straight to file descriptors 1 and 2, around Python's
`sys.stdout`/`sys.stderr` (libpng and RPly to stderr, Open3D's warnings to
stdout). `native_stderr()` points both at temporary files for the duration of
one native call; the caller then decides: on success the text is passed on
(`replay()`), on failure it is dropped and depthkit's own one-line error names
the problem instead.
"""
from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
import threading
from collections.abc import Iterator
from typing import IO

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
#: File descriptors are the process's, not a thread's: two threads swapping them at once would each
#: restore the other's temporary file, leaving fds 1 and 2 pointing at deleted files (seen in a
#: threaded test harness: everything printed afterwards was lost). One capture at a time.
_SWAP = threading.RLock()


class Captured:
    """What a native call wrote to fd 1 (`out`) and fd 2 (`err`), filled in when the block ends."""

    def __init__(self) -> None:
        self.out = ""
        self.err = ""

    @property
    def text(self) -> str:
        return self.err + self.out

    def replay(self) -> None:
        """Pass the captured text on to stdout/stderr (the success path: warnings stay visible)."""
        for text, stream in ((self.out, sys.stdout), (self.err, sys.stderr)):
            if text:
                try:
                    stream.write(text)
                    stream.flush()
                except (OSError, ValueError):  # pragma: no cover - stream closed
                    pass

    def lines(self) -> list[str]:
        """The captured non-empty lines without colour codes."""
        return [line.strip() for line in _ANSI.sub("", self.text).splitlines() if line.strip()]

    def first_line(self) -> str:
        """The first non-empty captured line without colour codes (for an error message's detail)."""
        for line in _ANSI.sub("", self.text).splitlines():
            if line.strip():
                return line.strip()
        return ""


def _flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError, AttributeError):  # pragma: no cover
            stream.flush()


@contextlib.contextmanager
def native_stderr(fds: tuple[int, ...] = (1, 2)) -> Iterator[Captured]:
    """Capture `fds` (default stdout and stderr) during the block; `Captured.out`/`.err` hold what was written."""
    with _SWAP, _swapped(fds) as box:
        yield box


@contextlib.contextmanager
def _swapped(fds: tuple[int, ...]) -> Iterator[Captured]:
    box = Captured()
    _flush()
    saved: dict[int, int] = {}
    files: dict[int, IO[bytes]] = {}
    try:
        for fd in fds:
            try:
                saved[fd] = os.dup(fd)
            except OSError:  # pragma: no cover - fd closed
                continue
            files[fd] = tempfile.TemporaryFile()  # noqa: SIM115 - open past the yield, closed in the finally
            os.dup2(files[fd].fileno(), fd)
        yield box
    finally:
        _flush()  # what the block wrote through Python's streams (Open3D's warnings do) belongs to it too
        for fd, keep in saved.items():
            os.dup2(keep, fd)
            os.close(keep)
        for fd, fh in files.items():
            fh.seek(0)
            text = fh.read().decode("utf-8", "replace")
            fh.close()
            if fd == 1:
                box.out = text
            else:
                box.err = text
