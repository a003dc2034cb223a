"""Why an input path cannot be read as a file, in words: missing, a broken or looping symbolic link, a folder, and
(for a file found inside a dataset folder) a named pipe, socket or device."""
from __future__ import annotations

import contextlib
import errno
import os
import re
import stat
from collections.abc import Iterator
from pathlib import Path


def shown(text: str | os.PathLike) -> str:
    """`text` (a path, or a message naming one) for a line a person reads: the bytes of a name that is not UTF-8
    (Python's surrogate escapes, U+DC80..U+DCFF) as `\\xNN`, as the error lines show them, not as `\\udcNN`.

    A value quoted with repr() in a message (`got '\\udcff'`) shows its escapes the same way (`got '\\xff'`).

    >>> shown(os.fsdecode(b"caf\\xe9/out")), shown("\\udcc3\\udcbc"), shown(repr(os.fsdecode(b"\\xff")))
    ('caf\\\\xe9/out', 'ü', "'\\\\xff'")
    """
    return _REPR_ESCAPED.sub(_repr_as_bytes, _ESCAPED.sub(_as_bytes, os.fspath(text)))


def without_controls(text: str) -> str:
    r"""`text` with its C0 and C1 control characters (and DEL) as their escapes: a file or frame name may hold any
    byte but / and NUL, and its newline broke a line in two, its ESC reached the terminal as an escape sequence.

    >>> without_controls("n\nl \x1b[31mred")
    'n\\nl \\x1b[31mred'
    """
    return _CONTROL.sub(lambda m: repr(m.group())[1:-1], text)


#: C0 and C1 control characters (and DEL).
_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f]")
#: Runs of Python's surrogate escapes of the bytes 0x80..0xFF (other lone surrogates are no byte: left as they are).
_ESCAPED = re.compile("[\udc80-\udcff]+")
#: The same runs as repr() writes them (`\\udcff`), not after a backslash of its own (repr's `\\\\udcff` is text).
_REPR_ESCAPED = re.compile(r"(?<!\\)(?:\\udc[89a-f][0-9a-f])+")


def _as_bytes(run: re.Match) -> str:
    """A run of escaped bytes decoded as UTF-8 where it is (a C locale escapes a valid 'ü' too), else as \\xNN."""
    return bytes(ord(ch) - 0xDC00 for ch in run.group()).decode("utf-8", "backslashreplace")


def _repr_as_bytes(run: re.Match) -> str:
    """A run of repr()'s `\\udcNN` escapes as `_as_bytes` shows the bytes."""
    return bytes(int(run.group()[i + 4:i + 6], 16) for i in range(0, len(run.group()), 6)).decode(
        "utf-8", "backslashreplace")


def cwd_gone() -> bool:
    """True when the current folder was removed: `os.getcwd()` fails, so no relative path can be resolved."""
    try:
        os.getcwd()
    except OSError:
        return True
    return False


#: Libraries whose Intel oneMKL ends the whole process at import when the current folder was removed ("Intel oneMKL
#: FATAL ERROR: Cannot load …/libOpen3D.so", no exception): `import_native_without_cwd` loads them first.
NATIVE_MODULES = ("open3d", "torch")


def import_native_without_cwd() -> None:
    """When the current folder was removed, import `NATIVE_MODULES` (those installed and not yet loaded) from `/`
    and return to the removed folder (an open descriptor of it): the Python API then works on absolute paths, as
    with a current folder, where loading Open3D or torch would end the process. Nothing is done otherwise."""
    import importlib.util
    import sys

    todo = [m for m in NATIVE_MODULES if m not in sys.modules]
    if not todo or not cwd_gone():
        return
    try:
        here = os.open(".", os.O_RDONLY)
    except OSError:
        return
    try:
        os.chdir(os.sep)
        for name in todo:
            try:
                if importlib.util.find_spec(name) is not None:
                    importlib.import_module(name)
            except ImportError:  # a broken install: reported where it is used, as with a current folder
                pass
    finally:
        os.fchdir(here)
        os.close(here)


@contextlib.contextmanager
def root_while_cwd_gone() -> Iterator[None]:
    """Inside, the current folder is `/` when it was removed (else nothing changes), and the removed folder again
    afterwards (an open descriptor of it): for what calls `os.getcwd()` and cannot do without it, such as starting
    a worker process (multiprocessing's preparation data records the working folder: a FileNotFoundError)."""
    if not cwd_gone():
        yield
        return
    try:
        here = os.open(".", os.O_RDONLY)
    except OSError:
        yield
        return
    try:
        os.chdir(os.sep)
        yield
    finally:
        os.fchdir(here)
        os.close(here)


def unresolvable(path: object, what: str) -> str | None:
    """The one line for a relative `path` (str, bytes or PathLike; anything else: None) given while the current
    folder no longer exists, else None. Every relative name then reads as "not found", though the file may well be
    there: the line says why, and that an absolute path still works."""
    if not isinstance(path, (str, bytes, os.PathLike)):
        return None
    try:
        text = os.fsdecode(path)
    except TypeError:
        return None
    if not text or os.path.isabs(text) or not cwd_gone():
        return None
    return (f"{shown(text)}: {what} is a relative path, but the current folder no longer exists (it was removed "
            f"after this process entered it); give an absolute path or change to a folder that exists")


def check_resolvable(path: object, what: str, error: type[Exception] | None = None) -> None:
    """`error` (DataError) with `unresolvable`'s line for a relative path while the current folder is gone."""
    line = unresolvable(path, what)
    if line is not None:
        from depthkit.errors import DataError

        raise (error or DataError)(line)


#: What a path holding a NUL byte is (every system call refuses it: Python raised "ValueError: embedded null byte").
NUL_PROBLEM = "holds a NUL byte (\\x00), which no file or folder name can hold"


def tilde_note(value: str) -> str:
    """" ('~' is not expanded in a pipeline file, --set or -p; write /home/me/x.png)" for a text starting with '~' whose
    expansion exists (no shell read it), else ""."""
    if value.startswith("~") and os.path.exists(os.path.expanduser(value)):
        return f" ('~' is not expanded in a pipeline file, --set or -p; write {os.path.expanduser(value)})"
    return ""


def has_nul(path: str | bytes | os.PathLike) -> bool:
    """True when `path` holds a NUL byte (a Python caller's string; a command line cannot pass one)."""
    text = os.fspath(path)
    return (b"\0" if isinstance(text, bytes) else "\0") in text


def file_problem(path: str | os.PathLike) -> str | None:
    """None for a readable regular file's path, else what is wrong with it (for a one-line message).

    >>> file_problem("/no/such/file"), file_problem("a\\0b")
    ('not found', 'holds a NUL byte (\\\\x00), which no file or folder name can hold')
    """
    if has_nul(path):
        return NUL_PROBLEM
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
        gone = unresolvable(path, f"the {what} file")
        if gone is not None:
            return gone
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


def path_list(value: object, name: str) -> list[str | Path]:
    """`value` as a list of paths: one path (str, bytes or PathLike) is a list of one, a list or tuple of them is
    itself; anything else is a UsageError naming `name` (a text was iterated as one path per character)."""
    from depthkit.errors import UsageError

    items = [value] if isinstance(value, (str, bytes, os.PathLike)) else value
    if not isinstance(items, (list, tuple)) or not all(isinstance(p, (str, bytes, os.PathLike)) for p in items):
        raise UsageError(f"{name}=: expected a path or a list of paths, got {type(value).__name__} {value!r:.60}")
    return [p if isinstance(p, str) else Path(os.fsdecode(p)) for p in items]
