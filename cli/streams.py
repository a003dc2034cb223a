"""The three standard streams of a `depthkit` process: present, and failures on them named.

A program started with stdout or stderr closed (`depthkit … >&-`, some service managers)
has no file descriptor 1 or 2. Python then sets `sys.stdout` to None, and the next file the
program opens *gets* descriptor 1: a native library's printf would write into it (into a PLY
being written, say). `attach_missing` puts /dev/null on every closed standard descriptor first.
"""
from __future__ import annotations

import contextlib
import errno
import io
import os
import sys

#: errnos that mean "the reader went away": the conventional quiet exit, no message.
GONE = frozenset({errno.EPIPE, errno.ECONNRESET})


def attach_missing() -> None:
    """Open /dev/null on each of descriptors 0, 1 and 2 that is closed, and give Python a stream for it."""
    for fd, name, mode in ((0, "stdin", "r"), (1, "stdout", "w"), (2, "stderr", "w")):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_RDWR)
            if null != fd:
                os.dup2(null, fd)
                os.close(null)
        if getattr(sys, name) is None:
            setattr(sys, name, open(fd, mode, closefd=False))  # noqa: SIM115 - lives as long as the process


class StdoutError(OSError):
    """Writing standard output failed (its OSError has no file name of its own)."""


class _NamedFailures(io.TextIOWrapper):
    """Standard output whose write errors say that they are standard output's (a closed reader: BrokenPipeError)."""

    def _failed(self, err: OSError) -> OSError:
        if err.errno in GONE:
            return BrokenPipeError(err.errno, err.strerror)
        return StdoutError(err.errno, err.strerror)

    def write(self, text: str) -> int:
        try:
            return super().write(text)
        except OSError as err:
            raise self._failed(err) from None

    def flush(self) -> None:
        try:
            super().flush()
        except OSError as err:
            raise self._failed(err) from None


def name_stdout_failures() -> None:
    """Replace the interpreter's standard output by one whose write errors are `StdoutError`s.

    Only the interpreter's own stream (a plain TextIOWrapper) is replaced: under a test
    runner's capture, or once replaced, it is left alone.
    """
    out = sys.stdout
    if type(out) is not io.TextIOWrapper or out.closed:
        return
    out.flush()
    encoding, errors, line_buffering = out.encoding, out.errors, out.line_buffering
    sys.stdout = _NamedFailures(out.detach(), encoding=encoding, errors=errors, line_buffering=line_buffering,
                                write_through=False)


def stdout_failure(err: BaseException) -> str | None:
    """The one line for an error that writing standard output raised, or None when it is not that."""
    if isinstance(err, StdoutError):
        return f"cannot write to standard output ({err.strerror or err})"
    return None


def flush_stdout() -> str | None:
    """Flush standard output at the end of a command: the one line when the text could not be written.

    None when it was written, or the reader went away (a closed pipe is not the command's failure).
    """
    if sys.stdout is None:
        return None
    try:
        sys.stdout.flush()
    except OSError as err:
        if err.errno in GONE:
            with contextlib.suppress(OSError):  # no second flush attempt at exit
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return None
        return stdout_failure(err) or f"cannot write to standard output ({err.strerror or err})"
    except ValueError:
        return None
    return None


def cwd_failure(err: BaseException) -> str | None:
    """The one line for an OSError that a removed current folder caused, or None.

    A relative path cannot be resolved once the folder the command was started in is gone:
    the OSError names no file (`os.getcwd()` failed).
    """
    if not isinstance(err, FileNotFoundError) or err.filename is not None:
        return None
    try:
        os.getcwd()
    except OSError:
        return "the current folder no longer exists (it was removed after this shell entered it); cd to a folder " \
               "that exists and run the command again"
    return None
