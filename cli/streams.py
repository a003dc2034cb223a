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

from depthkit.io.paths import cwd_gone

#: errnos that mean "the reader went away": the conventional quiet exit, no message.
GONE = frozenset({errno.EPIPE, errno.ECONNRESET})

#: The exit status of a command whose standard output's (or error's) reader went away: 128 + SIGPIPE, what a
#: shell reports for any Unix tool a closed pipe cut short (`seq 1000000 | head -1`: 141), and depthkit's own
#: 128 + signal number as for SIGINT (130) and SIGTERM (143). Python ignores SIGPIPE, so the write fails with
#: BrokenPipeError instead of killing the process; as Python's documentation recommends, the descriptor is then
#: pointed at /dev/null (the interpreter's last flush cannot fail again) and the command ends quietly, with its
#: clean-up run (unfinished output folders discarded). SIGPIPE is never set back to SIG_DFL: a closed socket
#: (Ray) would then kill the process silently.
PIPE_GONE_EXIT = 128 + 13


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


class StdoutGone(BrokenPipeError):
    """Standard output's reader went away (EPIPE, ECONNRESET): the quiet exit `PIPE_GONE_EXIT`."""


class _NamedFailures(io.TextIOWrapper):
    """Standard output whose write errors say that they are standard output's (a closed reader: BrokenPipeError)."""

    def _failed(self, err: OSError) -> OSError:
        if err.errno in GONE:
            return StdoutGone(err.errno, err.strerror)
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
    encoding, errors, line_buffering = _not_ascii(out.encoding), out.errors, out.line_buffering
    if errors in ("strict", "surrogateescape"):  # not one chosen by hand (PYTHONIOENCODING=latin-1:replace)
        errors = _register_unencodable()
    sys.stdout = _NamedFailures(out.detach(), encoding=encoding, errors=errors, line_buffering=line_buffering,
                                write_through=False)


def _unencodable(err: UnicodeError) -> tuple[str | bytes, int]:
    """The encoding error handler of standard output: a path's escaped bytes (U+DC80..U+DCFF) as those bytes, as
    surrogateescape writes them; any other character the encoding lacks (`≥` in `--help` and `plugins show` under
    a Latin-1 locale, PYTHONIOENCODING=latin-1) as its `\\u…` escape, where it was an internal error
    (UnicodeEncodeError) after the command had done its work."""
    if not isinstance(err, UnicodeEncodeError):
        raise err
    chunk = err.object[err.start:err.end]
    if all("\udc80" <= ch <= "\udcff" for ch in chunk):
        return bytes(ord(ch) - 0xDC00 for ch in chunk), err.end
    return chunk.encode("ascii", "backslashreplace").decode("ascii"), err.end


def _register_unencodable() -> str:
    """The name `_unencodable` is registered under (with `codecs.register_error`)."""
    import codecs

    codecs.register_error("depthkit-stdout", _unencodable)
    return "depthkit-stdout"


def _not_ascii(encoding: str) -> str:
    """`encoding`, or UTF-8 for ASCII (a C/POSIX locale without Python's UTF-8 mode: LC_ALL=C PYTHONUTF8=0).

    click takes an ASCII stream for a misconfigured one and wraps it again as UTF-8 with errors="replace": a path
    printed on stdout (`out=$(depthkit batch …)`) lost its non-ASCII letters and undecodable bytes to '?'. UTF-8
    with the stream's own surrogateescape gives the path's bytes back as they were, as Python's UTF-8 mode does in
    that locale by default (PEP 540)."""
    import codecs

    try:
        return "utf-8" if codecs.lookup(encoding).name == "ascii" else encoding
    except LookupError:
        return encoding


class _LosesFailedMessages(io.TextIOWrapper):
    """Standard error that drops what it cannot write (a full disk, EIO) instead of failing the command.

    A message that cannot be shown is not a reason to stop the work it reports on (`depthkit run … 2>/dev/full`
    still writes its outputs and exits 0); there is nowhere left to say so. A reader going away (EPIPE) is
    still raised: that is the quiet `PIPE_GONE_EXIT`.
    """

    def write(self, text: str) -> int:
        from depthkit.io.paths import shown

        try:
            super().write(shown(text))  # every line a person reads: a path's undecodable bytes as \\xNN
        except OSError as err:
            if err.errno in GONE:
                raise
            self._drop()
        return len(text)

    def flush(self) -> None:
        try:
            super().flush()
        except OSError as err:
            if err.errno in GONE:
                raise
            self._drop()

    def _drop(self) -> None:
        """Point descriptor 2 at /dev/null, so neither the buffered text nor later messages fail again."""
        with contextlib.suppress(OSError, ValueError):
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, self.fileno())
            os.close(null)


def tolerate_stderr_failures() -> None:
    """Replace the interpreter's standard error by one that drops messages it cannot write (see above).

    Only the interpreter's own stream (a plain TextIOWrapper) is replaced, as in `name_stdout_failures`.
    """
    err = sys.stderr
    if type(err) is not io.TextIOWrapper or err.closed:
        return
    with contextlib.suppress(OSError):
        err.flush()
    encoding, errors, line_buffering = _not_ascii(err.encoding), err.errors, err.line_buffering
    sys.stderr = _LosesFailedMessages(err.detach(), encoding=encoding, errors=errors, line_buffering=line_buffering,
                                      write_through=True)


def reader_gone(fd: int) -> bool:
    """True when descriptor `fd` is a pipe or socket whose reading end has been closed (poll says POLLERR)."""
    import select

    try:
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        return any(events & select.POLLERR for _, events in poller.poll(0))
    except (OSError, ValueError, AttributeError):  # AttributeError: no poll on this platform
        return False


def is_pipe_gone(err: BaseException) -> bool:
    """True when `err` (a BrokenPipeError/ConnectionResetError) came from standard output or error losing its
    reader, not from a pipe or socket of the command's own (a worker's, Ray's)."""
    if not isinstance(err, OSError) or err.errno not in GONE:
        return False
    return isinstance(err, StdoutGone) or reader_gone(1) or reader_gone(2)


def silence_gone_streams() -> None:
    """Point standard output and error at /dev/null where their reader went away, so nothing more fails."""
    for fd in (1, 2):
        if reader_gone(fd):
            with contextlib.suppress(OSError):
                null = os.open(os.devnull, os.O_WRONLY)
                os.dup2(null, fd)
                os.close(null)


def stdout_failure(err: BaseException) -> str | None:
    """The one line for an error that writing standard output raised, or None when it is not that."""
    if isinstance(err, StdoutError):
        return f"cannot write to standard output ({err.strerror or err})"
    return None


def flush_stdout() -> str | None:
    """Flush standard output at the end of a command: the one line when the text could not be written, None when
    it was. Its reader having gone away raises `StdoutGone` (the quiet `PIPE_GONE_EXIT`, as a write that fails
    earlier does)."""
    if sys.stdout is None:
        return None
    try:
        sys.stdout.flush()
    except OSError as err:
        if err.errno in GONE:
            raise StdoutGone(err.errno, err.strerror) from None
        return stdout_failure(err) or f"cannot write to standard output ({err.strerror or err})"
    except ValueError:
        return None
    return None


#: The one line of a command whose current folder was removed (before it started, or while it ran).
CWD_GONE = "the current folder no longer exists (it was removed after this shell entered it); cd to a folder that " \
           "exists and run the command again"


def cwd_failure(err: BaseException) -> str | None:
    """The one line for an OSError that a removed current folder caused, or None.

    A relative path cannot be resolved once the folder the command was started in is gone:
    the OSError names no file (`os.getcwd()` failed).
    """
    if not isinstance(err, FileNotFoundError) or err.filename is not None:
        return None
    return CWD_GONE if cwd_gone() else None
