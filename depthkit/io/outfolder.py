"""One safe way to produce an output folder: checked first, staged beside it, swapped in as a whole.

    with prepare_output(out, kind="run", inputs=[rgb, sparse, k], overwrite=False) as staged:
        ...load and run (staged.path already exists: writability was proven before the work)...
        write files under staged.path
        staged.config = {...}          # recorded in manifest.json
    # here `out` holds exactly the new files plus manifest.json; nothing stale

`prepare_output` refuses (UsageError, exit 2) an empty `--out`, one that equals or
contains the folder of an input or an input tree such as a dataset (inside one, a folder
depthkit did not write),
an existing file, a non-empty folder with files no depthkit manifest lists unless
`overwrite`, and a place that cannot be written. It also clears what a `kill -9`
left behind (stale staging folders of dead processes).

On leaving the block normally, `manifest.json` is written into the staging folder,
which then replaces `out` in one step (`renameat2(RENAME_EXCHANGE)` on Linux, else
two renames with recovery on the next run). On an exception, SIGINT or SIGTERM
(see `depthkit.signals`) the staging folder is removed and `out` is byte-identical
to before. The swap and the clean-up run with those signals held back.

For a run folder that is filled piece by piece (a batch that can be resumed),
`stage_subfolder(run_dir, name)` writes one sub-folder the same way.
"""
from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import secrets
import shutil
import stat
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from depthkit.errors import DataError, NoSpaceError, UsageError
from depthkit.signals import signals_blocked

STAGING_TAG = ".depthkit-staging-"
OLD_TAG = ".depthkit-old-"
CLAIM_TAG = ".depthkit-claim"
#: Folders this process has swapped into place, in order (so an interruption after the last one can say so).
COMMITTED: list[Path] = []
_STALE = re.compile(r"^\.depthkit-(staging|old)-\d+-[0-9a-f]{8}$")


#: The longest `<pid>-<8 hex>` after a tag (pid_max is at most 2^22: 7 digits).
_SUFFIX_MAX = len("4194304-") + 8
_NAME_MAX = 255


def hidden_stem(name: str) -> str:
    """What stands for `name` in its hidden siblings (`.<stem>.depthkit-staging-<pid>-<hex>`): `name` itself
    when that fits a file name (255 bytes), else its head and a digest of the whole, so a valid `--out` of
    up to 255 bytes can still be staged, and `recover_stale` finds its leftovers by the same stem.

    >>> hidden_stem("out")
    'out'
    >>> len(hidden_stem("o" * 250).encode()) + len(".") + len(OLD_TAG) + 16 <= 255
    True
    """
    room = _NAME_MAX - 1 - max(len(STAGING_TAG), len(OLD_TAG)) - _SUFFIX_MAX
    raw = os.fsencode(name)
    if len(raw) <= room:
        return name
    import hashlib

    digest = hashlib.sha1(raw).hexdigest()[:12]
    return raw[:room - len(digest) - 1].decode("utf-8", "ignore") + "~" + digest  # whole characters only


def is_staging_name(name: str) -> bool:
    """True for the hidden names depthkit gives staging / superseded folders (`.<out>.depthkit-staging-…`) and
    claim files (`.<out>.depthkit-claim`)."""
    return name.startswith(".") and (STAGING_TAG in name or OLD_TAG in name or name.endswith(CLAIM_TAG))


# -- checks --------------------------------------------------------------------
def _real(path: str | os.PathLike) -> str:
    """`path` absolute with every symbolic link resolved, as the kernel resolves it (`L/../x` lies beside L's
    target; `os.path.abspath` first would cut `L/..` as text and name `./x`)."""
    return os.path.realpath(os.fspath(path))


def physical(path: str | os.PathLike) -> Path:
    """`path` absolute as the kernel resolves it, the last name kept as given (a link `--out` stays the link).

    Every link before the last name is followed, so `L/../x` is beside the target of the link L, where
    `mkdir L/../x` makes it; `os.path.abspath` cuts `L/..` as text and gave `./x`, a folder the user did not
    name, whose checks then guarded the wrong place. Folders still to be made are appended as named; a broken
    or looping link on the way (or `..` below a folder still to be made) leaves the path as `abspath` gives it,
    for the checks to say what is wrong.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     os.mkdir(f"{tmp}/a"); os.symlink(f"{tmp}/a", f"{tmp}/L")
    ...     physical(f"{tmp}/L/../new/x/") == Path(os.path.realpath(tmp), "new", "x")
    True
    """
    text = os.fspath(path)
    head, name = os.path.split(text.rstrip(os.sep) or text)
    if name in (os.curdir, os.pardir):
        head, name = text, ""
    here = head or os.curdir
    missing: list[str] = []
    while True:
        try:
            base = os.path.realpath(here, strict=True)
            break
        except OSError:
            here, part = os.path.split(here.rstrip(os.sep) or here)
            if not part or part == os.pardir or os.path.lexists(os.path.join(here or os.curdir, part)):
                return Path(os.path.abspath(text))
            missing.insert(0, part)
            here = here or os.curdir
    return Path(base, *missing, name) if name else Path(base, *missing)


def _broken_manifest(folder: str) -> Path | None:
    """The first manifest.json in `folder` or one level below that exists but does not parse as depthkit's."""
    from depthkit.io.manifest import MANIFEST, read_manifest

    root = Path(folder)
    try:
        subdirs = sorted(p for p in root.iterdir() if p.is_dir() and not p.is_symlink())
    except OSError:
        return None
    for d in (root, *subdirs):
        if (d / MANIFEST).is_file() and read_manifest(d) is None:
            return d / MANIFEST
    return None


def _inside(child: str, parent: str) -> bool:
    """child == parent or child lies below parent (both real, absolute)."""
    return child == parent or child.startswith(parent.rstrip(os.sep) + os.sep)


def lies_inside(child: str | os.PathLike, parent: str | os.PathLike) -> bool:
    """Whether `child` is `parent` or lies below it, symbolic links and `..` resolved (a link to the input folder,
    or `x/../input/sub`, is inside it)."""
    return _inside(_real(child), _real(parent))


def _show(path: str | os.PathLike) -> str:
    """A path for a message: undecodable bytes shown as \\xNN."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def _read_only(path: str | os.PathLike) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def nearest_existing(path: str | os.PathLike) -> Path:
    """`path` (absolute) or its nearest ancestor that exists: where a folder for it would be made."""
    here = physical(path)
    while not os.path.lexists(here) and here != here.parent:
        here = here.parent
    return here


def check_writable_place(out: str | os.PathLike, option: str = "--out") -> None:
    """A one-line UsageError when `out` exists and is not a folder, or the folder it would be made in (its
    nearest existing parent) is not a folder or cannot be written (permissions, a read-only file system)."""
    text = os.fspath(out)
    check_name_lengths(text, option)
    check_unexpanded_home(text, option)
    if os.path.lexists(text) and not os.path.isdir(text):
        raise UsageError(f"{option} {_show(text)}: exists and is not a folder{_link_note(text)}")
    check_writable_parent(text, option)


def _link_note(path: str | os.PathLike) -> str:
    """" (a broken symbolic link, to X)" or " (a symbolic link that loops)" for such a link, else "": why a path
    that exists is no folder."""
    if not os.path.islink(path):
        return ""
    try:
        os.stat(path)
    except OSError as err:
        import errno

        return " (a symbolic link that loops)" if err.errno == errno.ELOOP else \
            f" (a broken symbolic link, to {_show(os.readlink(os.fspath(path)))})"
    return ""


#: The longest path the outputs may need below the folder (objects_original/object_<id>_<name>.ply and more).
_INSIDE_MAX = 255


def check_name_lengths(path: str | os.PathLike, option: str) -> None:
    """A one-line UsageError, before any work, when a name in `path` is longer than a file name may be (255
    bytes), or the whole absolute path leaves no room for the files written inside it (PATH_MAX, 4096 bytes)."""
    text = os.fspath(path)
    for part in Path(text).parts:
        size = len(os.fsencode(part))
        if size > _NAME_MAX:
            raise UsageError(f"{option} {_show(text)}: the name {_show(part[:24])}... is {size} bytes; a file or "
                             f"folder name may be at most {_NAME_MAX}")
    size = len(os.fsencode(os.path.abspath(text)))
    limit = os.pathconf("/", "PC_PATH_MAX") if hasattr(os, "pathconf") else 4096
    if size + _INSIDE_MAX >= limit:
        raise UsageError(f"{option} {_show(text)[:80]}...: the path is {size} bytes long; with the files written "
                         f"inside it, it would pass the system's limit of {limit} bytes: choose a shorter path")


def check_writable_parent(path: str | os.PathLike, option: str, inside: bool = False) -> None:
    """A one-line UsageError when the folder `path` would be made in (its nearest existing parent; with
    `inside`, an existing folder `path` itself, for a run that writes into it) is not a folder or cannot be
    written (permissions, a read-only file system). For files and folders alike."""
    text = os.fspath(path)
    shown = _show(text)
    here = physical(text)
    ancestor = nearest_existing(here if inside and here.is_dir() else here.parent)
    if not os.path.isdir(ancestor):
        what = _link_note(ancestor).strip(" ()") or "a file"
        raise UsageError(f"{option} {shown}: {_show(ancestor)} is {what}, not a folder")
    if _read_only(ancestor):
        raise UsageError(f"{option} {shown}: cannot write in {_show(ancestor)} (a read-only file system)")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {shown}: cannot write in {_show(ancestor)} (permission denied)")


def check_unexpanded_home(text: str, option: str) -> None:
    """A one-line UsageError for a path that starts with a `~` nobody expanded (`--out=~/runs/a`: a shell expands
    `~` only at the start of a word, not after `=`), which would make a folder named `~` in the current folder;
    one that exists here already is taken as meant. A Python caller (an `option` that is no `--flag`) is told to
    expand it: "write '--out ~/x' with a space" named a shell the caller never used."""
    head = text.split("/", 1)[0]
    if not head.startswith("~") or os.path.isdir(head):
        return
    if not option.startswith("--"):
        raise UsageError(f"{option} {_show(text)}: starts with '~', which Python does not expand to a home folder; "
                         f"pass os.path.expanduser({_show(text)!r}), or the full path")
    raise UsageError(f"{option} {_show(text)}: starts with '~', which was not expanded to a home folder (a shell "
                     f"expands it only at the start of a word, not after '='): write '{option} {_show(text)}' with a "
                     f"space, or the full path")


def is_text_path(value: object) -> bool:
    """True for a str, or an `os.PathLike` whose path is a str (one giving bytes was a TypeError deep inside)."""
    if isinstance(value, str):
        return True
    try:
        return isinstance(value, os.PathLike) and isinstance(os.fspath(value), str)
    except TypeError:
        return False


def path_kind(value: object) -> str:
    """What `value`, no text path, is: its type, or "a path-like object giving bytes"."""
    return "a path-like object giving bytes" if isinstance(value, os.PathLike) else type(value).__name__


def check_output_folder(out: str | os.PathLike | None, inputs: Iterable[str | os.PathLike | None] = (),
                        trees: Iterable[str | os.PathLike | None] = (), overwrite: bool = False,
                        option: str = "--out") -> Path:
    """Refuse an output folder that could lose or change a user's data; returns it as a Path.

    One rule for every command: `out` may lie inside an input's folder, but may not be or
    contain an input. `inputs` are files the run reads: `out` may not equal or contain the
    folder of any of them. `trees` are folders the run reads as a whole (a dataset): `out`
    may not equal or contain them; inside one it must be new, or a folder depthkit wrote
    (a folder there holding other files may be the dataset's: refused even with
    `overwrite`). `out` may not be (or hold) the current folder, nor be the home folder or
    `/`, even with `overwrite`. Raises `UsageError` naming `option`.
    """
    if out is not None and not is_text_path(out):
        raise UsageError(f"{option}: expected a folder path (str or Path), got {path_kind(out)}")
    if not isinstance(overwrite, bool):  # overwrite="no" is true: it replaced a folder of the user's files
        raise UsageError(f"overwrite: expected True or False, got {overwrite!r}")
    text = "" if out is None else os.fspath(out)
    if not text.strip():
        raise UsageError(f"{option}: empty path; give the folder to write to")
    from depthkit.io.paths import NUL_PROBLEM, check_resolvable, cwd_gone, has_nul

    if has_nul(text):  # every system call refuses it: it was "ValueError: embedded null byte"
        raise UsageError(f"{option} {text!r}: {NUL_PROBLEM}")
    check_resolvable(text, option)  # the current folder removed: a relative --out cannot be placed
    gone = cwd_gone()  # then a relative input or tree (read before the folder went) cannot be placed either
    shown = _show(text)
    real_out = _real(text)
    for f in inputs:
        if f is None or os.fspath(f) == "" or (gone and not os.path.isabs(os.fspath(f))):
            continue
        folder = _real(os.path.dirname(os.fspath(f)) or os.curdir)
        if _inside(folder, real_out) or _inside(_real(f), real_out):
            raise UsageError(f"{option} {shown}: would replace the folder holding the input {_show(f)}; "
                             f"write to another folder")
    inside_tree = None
    for t in trees:
        if t is None or os.fspath(t) == "" or (gone and not os.path.isabs(os.fspath(t))):
            continue
        real_t = _real(t)
        if _inside(real_t, real_out):
            raise UsageError(f"{option} {shown}: would replace the input folder {_show(t)}; write to another folder")
        if _inside(real_out, real_t):
            inside_tree = t
    cwd = None if gone else _real(os.getcwd())
    if cwd is not None and _inside(cwd, real_out):
        raise UsageError(f"{option} {shown}: is the current folder or holds it, and would be replaced as a whole; "
                         f"write to a folder below it")
    if real_out in (_real(os.path.expanduser("~")), os.path.abspath(os.sep)):
        raise UsageError(f"{option} {shown}: refusing to replace {'your home folder' if real_out != os.sep else '/'}")
    busy = busy_writer(real_out)
    if busy is not None:
        busy_folder, pid = busy
        where = "is the folder" if busy_folder == Path(real_out) else f"lies inside {_show(busy_folder)}, a folder"
        raise DataError(f"{option} {shown}: {where} another depthkit process (pid {pid}) is writing; wait for it "
                        f"to finish, or choose another folder")
    inner = busy_inside(real_out) if os.path.isdir(real_out) else None
    if inner is not None:  # replacing (or resuming) the folder would take that run's folder from under it
        raise DataError(f"{option} {shown}: holds {_show(inner[0])}, a folder another depthkit process (pid "
                        f"{inner[1]}) is writing; wait for it to finish, or choose another folder")
    path = Path(text)
    check_writable_place(text, option)
    if os.path.isdir(text):
        from depthkit.io.manifest import unknown_files

        if inside_tree is not None:  # inside a dataset a foreign folder may be the dataset's own: never replaced
            unknown = unknown_files(text)
            if unknown:
                raise UsageError(f"{option} {shown}: lies inside the input folder {_show(inside_tree)} and holds files "
                                 f"depthkit did not write ({_show(unknown[0])}), which may be the input's; even "
                                 f"{_overwrite_flag(option)} does not replace it there: write to a new folder")
        if not overwrite:
            unknown = unknown_files(text)
            if unknown:
                first = _entry_shown(text, unknown[0])
                more = f"{',' if first != _show(unknown[0]) else ''} and {len(unknown) - 1} more" \
                    if len(unknown) > 1 else ""
                flag = _overwrite_flag(option)
                broken = _broken_manifest(text)
                why = (f"; {_show(broken)} is not a valid depthkit manifest, so they cannot be told from yours"
                       if broken is not None else "")
                raise UsageError(f"{option} {shown}: folder holds files depthkit did not write "
                                 f"({first}{more}){why}; "
                                 f"pass {flag} to replace it, or choose another folder")
        for dirpath, dirnames, _files in os.walk(text):
            dirnames[:] = [d for d in dirnames if not os.path.islink(os.path.join(dirpath, d))]
            if not os.access(dirpath, os.W_OK | os.X_OK | os.R_OK):
                raise UsageError(f"{option} {shown}: cannot replace it: {_show(dirpath)} is not writable")
    return path


def _overwrite_flag(option: str) -> str:
    """How the caller that named its folder `option` asks for a replacement: `--overwrite`, or `overwrite=True`
    (a Python keyword)."""
    return "--overwrite" if option.startswith("--") else "overwrite=True"


def _entry_shown(folder: str, rel: str) -> str:
    """`rel` (an entry `unknown_files` found in `folder`) for a refusal line, with what it is when it is no regular
    file: a symbolic link (and where it points: never followed) or an empty folder."""
    path = os.path.join(folder, rel.rstrip("/"))
    if os.path.islink(path):
        try:
            target = _show(os.readlink(path))
        except OSError:
            target = "?"
        return f"{_show(rel.rstrip('/'))}, a symbolic link to {target}, not followed"
    if rel.endswith("/"):
        return f"{_show(rel)}, an empty folder"
    return _show(rel)


def busy_writer(path: str | os.PathLike) -> tuple[Path, int] | None:
    """The folder at or above `path` that another running depthkit process is writing, with that process's pid,
    else None: a folder a run has claimed (`claim_folder`), a batch/evaluate run folder (its `.depthkit-work` names
    its owner), a folder `depthkit train` holds
    (`.depthkit-lock`), or a staging folder (its name holds the pid). A run that replaced such a folder, or wrote
    inside it, took the outputs from under a command that then said it had written them."""
    from depthkit.runner.folder import owner_in, running_owner

    here = physical(path)
    for folder in (here, *here.parents):
        pid = owner_in(claim_path(folder)) if folder != folder.parent else -1  # read, never locked: see claim_folder
        if pid < 0 or pid == os.getpid():
            pid = running_owner(folder)
        if pid < 0:
            pid = _pid_in_file(folder / LOCK_NAME)
        if pid < 0 and (m := re.search(f"(?:{re.escape(STAGING_TAG)}|{re.escape(OLD_TAG)})(\\d+)-", folder.name)):
            pid = int(m.group(1))
        if pid > 0 and pid != os.getpid() and pid_alive(pid):
            return folder, pid
    return None


def busy_inside(folder: str | os.PathLike) -> tuple[Path, int] | None:
    """A folder below `folder` that another running depthkit process has claimed (`claim_folder`), with that
    process's pid, else None. Links are not followed."""
    from depthkit.runner.folder import owner_in

    for dirpath, dirnames, filenames in os.walk(os.fspath(folder)):
        dirnames[:] = [d for d in dirnames if not os.path.islink(os.path.join(dirpath, d))]
        for name in filenames:
            if name.startswith(".") and name.endswith(CLAIM_TAG):
                pid = owner_in(Path(dirpath) / name)
                if pid > 0 and pid != os.getpid() and pid_alive(pid):
                    return Path(dirpath) / name[1:-len(CLAIM_TAG)], pid
    return None


def _pid_in_file(path: Path) -> int:
    """The pid of the process holding the `.depthkit-lock` at `path` (-1: none there, unreadable, or no longer
    held). The flock is asked, not only the pid: a killed `train` leaves the file behind, and its pid may belong to
    an unrelated process by now. A named pipe by that name is none (opening it waited for a writer for ever)."""
    import fcntl

    from depthkit.io.paths import is_regular

    if not is_regular(path):
        return -1
    try:
        with open(path, "rb") as fh:
            pid = int(fh.read(32).split()[0])
            if pid == os.getpid():
                return pid
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return pid  # held
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
            return -1  # stale: nobody holds it
    except (OSError, ValueError, IndexError):
        return -1


# -- stale folders of killed runs -----------------------------------------------
def pid_alive(pid: int) -> bool:
    """True while a process `pid` exists (on this machine)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


LOCK_NAME = ".depthkit-lock"


def _lock_current(path: Path, check: Callable[[int], None] | None = None) -> tuple[int, bool]:
    """Open `path` (made if missing) and take an exclusive, non-blocking flock on it: (fd, True) once this process
    holds the lock on the file that is at `path` now, (fd, False) when another process holds it (the caller may
    read the fd, then closes it). A holder removes its lock file while still holding it, so a file locked after
    that is no longer the one at `path`: then it is opened and locked again (two holders on two inodes never both
    go on). `check(fd)` looks at every freshly opened file before the flock; what it raises goes up, the fd
    closed. OSError of the open goes up.
    """
    import fcntl

    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        if check is not None:
            try:
                check(fd)
            except BaseException:
                os.close(fd)
                raise
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return fd, False
        try:
            if os.path.samestat(os.fstat(fd), os.stat(path)):
                return fd, True
        except FileNotFoundError:
            pass
        os.close(fd)


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike, what: str) -> Iterator[None]:
    """Hold an exclusive lock on `folder` (flock on `folder/.depthkit-lock`, released when the process ends,
    however it ends) for the block; a second holder is a one-line DataError (exit 1, as for a busy run folder)
    naming `what` is writing there.
    The lock file is removed afterwards (still held, so a process that opened it meanwhile finds it gone
    after its own flock and tries again on a new file: two holders on two inodes never both go on)."""
    path = Path(folder) / LOCK_NAME
    fd, mine = _lock_current(path)
    if not mine:
        os.close(fd)
        raise DataError(f"{_show(folder)}: another {what} is writing this folder (it holds {LOCK_NAME}); wait "
                        f"for it to finish, or choose another folder")
    try:
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        except OSError as err:  # a full disk: the bare "No space left on device" named no folder
            raise DataError(f"{_show(folder)}: cannot write there ({_show(path)}: {err.strerror or err})") from err
        yield
    finally:
        with contextlib.suppress(OSError):
            path.unlink()
        os.close(fd)


# -- one run per output folder -------------------------------------------------------
#: The claims this process holds: {real target: [fd of its claim file, holders, parents the claim created]}.
_CLAIMS: dict[Path, list[Any]] = {}


def claim_path(target: str | os.PathLike) -> Path:
    """The claim file of the output folder `target`: `.<name>.depthkit-claim` beside it (so it stays in place
    while a staged run swaps `target` as a whole)."""
    here = physical(target)
    return here.parent / f".{hidden_stem(here.name)}{CLAIM_TAG}"


def claim_folder(target: str | os.PathLike, shown: str) -> None:
    """Claim the output folder `target` for this process until `release_folder` (or the process ends, however).

    An exclusive, non-blocking `flock` on `claim_path(target)`, so of any number of runs that start at once
    exactly one gets it, and a killed run's claim is free again (the kernel drops it with the process).
    The claim file holds the winner's pid; a loser is a one-line DataError (exit 1: the folder is busy, no option
    is wrong), `shown` naming the folder.
    Re-entrant within a process (a run folder that stages its rerun claims it twice). Missing parent
    folders are made (and removed on release when still empty).
    """
    key = Path(os.path.realpath(os.fspath(target)))
    if key in _CLAIMS:
        _CLAIMS[key][1] += 1
        return
    created = _make_parents(key.parent)
    path = claim_path(key)

    def regular(fd: int) -> None:  # a named pipe there: ftruncate said "Invalid argument", no more
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            from depthkit.io.paths import special_kind

            kind = special_kind(path) or "no regular file"
            raise DataError(f"{shown}: cannot claim it: {_show(path)} is {kind}, not the claim file depthkit writes "
                            "there; remove it")

    try:
        fd, mine = _lock_current(path, regular)
    except OSError as err:
        _remove_empty(created)
        raise DataError(f"{shown}: cannot write beside it ({_show(path)}: {err.strerror or err})") from None
    except DataError:
        _remove_empty(created)
        raise
    if not mine:
        pid = _claim_pid(fd)
        os.close(fd)
        _remove_empty(created)
        who = f"pid {pid}" if pid > 0 else "pid not yet written"
        raise DataError(f"{shown}: another depthkit process ({who}) is writing this folder; wait for it to "
                        f"finish, or choose another folder")
    from depthkit.runner.folder import owner_line

    try:
        os.ftruncate(fd, 0)
        os.write(fd, owner_line().encode())
    except OSError as err:  # a full disk: the file was made (an inode) but holds no pid; it must not stay behind
        with contextlib.suppress(OSError):
            os.unlink(path)
        os.close(fd)
        _remove_empty(created)
        raise DataError(f"{shown}: cannot write beside it ({_show(path)}: {err.strerror or err})") from err
    _CLAIMS[key] = [fd, 1, created]


def release_folder(target: str | os.PathLike) -> None:
    """Give back one hold of `claim_folder(target)`; the last one removes the claim file (still holding it, so
    no other run can take a file that is about to go) and then lets go. Nothing when this process holds none."""
    key = Path(os.path.realpath(os.fspath(target)))
    held = _CLAIMS.get(key)
    if held is None:
        return
    held[1] -= 1
    if held[1] > 0:
        return
    del _CLAIMS[key]
    with contextlib.suppress(OSError):
        claim_path(key).unlink()
    os.close(held[0])
    _remove_empty(held[2])


def _claim_pid(fd: int) -> int:
    """The pid in a claim file another process holds (it writes it just after taking it: wait up to 1 s)."""
    deadline = time.monotonic() + 1.0
    while True:
        try:
            return int(os.pread(fd, 32, 0).split()[0])
        except (OSError, ValueError, IndexError):
            if time.monotonic() > deadline:
                return -1
            time.sleep(0.01)


def _make_parents(folder: Path) -> list[Path]:
    """Make `folder` and its missing parents; returns those made, deepest first."""
    made: list[Path] = []
    p = folder
    while not os.path.lexists(p) and p != p.parent:
        made.append(p)
        p = p.parent
    with contextlib.suppress(OSError):  # a place that cannot be written is said when the claim file is made
        for d in reversed(made):
            d.mkdir(exist_ok=True)
    return made


def _remove_empty(folders: list[Path]) -> None:
    """Remove the folders (deepest first) while they are empty."""
    for d in folders:
        try:
            d.rmdir()
        except OSError:
            break


def _tag_pid(name: str, tag: str) -> int:
    try:
        return int(name.split(tag, 1)[1].split("-", 1)[0])
    except (IndexError, ValueError):
        return -1


def recover_stale(target: str | os.PathLike) -> list[Path]:
    """Clear what a killed run left beside `target`; returns the paths removed or restored.

    A staging folder (`.<name>.depthkit-staging-<pid>-<8 hex>`) of a process that no longer runs is removed.
    A superseded folder
    (`.<name>.depthkit-old-<pid>-…`, left only when a run died between the two
    renames of the fallback swap) is put back when `target` is missing, else removed.
    """
    target = physical(target)
    parent, name = target.parent, hidden_stem(target.name)
    done: list[Path] = []
    try:
        entries = sorted(os.listdir(parent))
    except OSError:
        return done
    for entry in entries:
        path = parent / entry
        if entry.startswith(f".{name}{STAGING_TAG}"):
            if not _STALE.match(entry[len(name) + 1:]) or pid_alive(_tag_pid(entry, STAGING_TAG)) \
                    or not os.path.isdir(path):
                continue
            shutil.rmtree(path, ignore_errors=True)
            done.append(path)
        elif entry.startswith(f".{name}{OLD_TAG}"):
            if not _STALE.match(entry[len(name) + 1:]) or pid_alive(_tag_pid(entry, OLD_TAG)) \
                    or not os.path.isdir(path):
                continue
            if not os.path.lexists(target):
                os.rename(path, target)
            else:
                shutil.rmtree(path, ignore_errors=True)
            done.append(path)
    return done


# -- the atomic swap --------------------------------------------------------------
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100
_libc = None


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two existing paths (Linux renameat2); False when the system cannot."""
    global _libc
    try:
        if _libc is None:
            _libc = ctypes.CDLL(None, use_errno=True)
        fn = _libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), os.fspath(b))


#: Bytes left on a file system under which a failed write is taken for a full disk (writers without an errno).
NEAR_FULL = 1 << 20


def free_bytes(path: str | os.PathLike) -> int | None:
    """Bytes an unprivileged writer may still use on the file system holding `path` (None when unknown)."""
    try:
        st = os.statvfs(path)
    except OSError:
        return None
    return st.f_bavail * st.f_frsize


def _no_space(exc: BaseException | None) -> bool:
    """True when `exc` or an exception it was raised from is ENOSPC (no space) or EDQUOT (quota)."""
    seen = 0
    while exc is not None and seen < 16:
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        exc = exc.__cause__ or exc.__context__
        seen += 1
    return False


def out_of_space(exc: BaseException, folder: str | os.PathLike) -> str | None:
    """The failed write's own words ("" when they add nothing) when `exc` failed for want of space on
    `folder`'s file system, else None.

    Call it before the partial output is removed. ENOSPC/EDQUOT anywhere in the chain counts; so does a
    failed write without an errno (`WRITE_FAILURES`: numpy's "N requested and M written", Open3D's False
    return, RPly's failed write) with under `NEAR_FULL` bytes left there.
    """
    if isinstance(exc, NoSpaceError):
        return str(exc)
    if _no_space(exc):
        return "" if isinstance(exc, OSError) and not exc.filename else str(exc)  # "" : nothing to add
    if _write_failure(exc):
        free = free_bytes(folder)
        if free is not None and free < NEAR_FULL:
            return str(exc)
    return None


#: How depthkit's writers (and numpy's short write) say a write failed without an errno.
WRITE_FAILURES = ("requested and", "writing produced no data", "could not write", "cannot write",
                  "the writer reported failure")


def _write_failure(exc: BaseException) -> bool:
    """True for a failed write that carries no errno (so a data error on a nearly full disk stays itself)."""
    if isinstance(exc, OSError) and exc.errno is None:
        return True
    return isinstance(exc, DataError) and any(phrase in str(exc) for phrase in WRITE_FAILURES)


def _default_dir_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o777 & ~umask


def remove_tree(path: Path, tries: int = 20) -> None:
    """`shutil.rmtree`, again while something is left: a worker process stopping at that moment can add a file
    after rmtree listed a folder, which then stays (about 1 s at most; errors are ignored as by rmtree)."""
    for attempt in range(tries):
        shutil.rmtree(path, ignore_errors=True)
        if not os.path.lexists(path):
            return
        time.sleep(0.05 * min(attempt + 1, 4) / 4)


class StagedFolder:
    """A hidden folder beside `target` that replaces `target` as a whole on `commit()`.

    Use as a context manager: entering creates the staging folder (`path`), a normal
    exit commits (writes `manifest.json` of kind `kind` with `inputs` and `config`,
    then swaps), an exception discards. `manifest=False` swaps without a manifest.
    """

    def __init__(self, target: str | os.PathLike, kind: str = "run", inputs: Iterable[Any] | Mapping[str, Any] = (),
                 config: Mapping[str, Any] | None = None, manifest: bool = True, shown: str | None = None) -> None:
        target = os.fspath(target)
        if os.path.islink(target) and os.path.isdir(target):
            target = os.path.realpath(target)  # keep the user's link; replace what it points to
        self.target = physical(target)
        self.kind = kind
        self.inputs = inputs if isinstance(inputs, Mapping) else list(inputs)
        self.config: dict[str, Any] = dict(config or {})
        self.manifest = manifest
        self.shown = shown or _show(self.target)
        self._path: Path | None = None
        self._created: list[Path] = []
        self._claimed = False
        self.committed = False

    @property
    def path(self) -> Path:
        """The staging folder: write the outputs here."""
        if self._path is None:
            raise RuntimeError("StagedFolder.path used before open()")
        return self._path

    def open(self) -> StagedFolder:
        """Create missing parents and the staging folder (raises DataError when that fails; UsageError for a
        `target` that is a mount point, which no rename can replace)."""
        if self._path is not None:
            return self
        if os.path.ismount(self.target):  # the swap failed at the end: "Device or resource busy", the work lost
            raise UsageError(f"{self.shown}: is a mount point, which cannot be replaced as a whole (the new outputs "
                             f"are made beside it and renamed into its place); write to a folder inside it, e.g. "
                             f"{_show(self.target / 'run')}")
        with signals_blocked():  # a Ctrl-C between the claim and its record left the claim file beside --out
            claim_folder(self.target, self.shown)  # one run per output folder, from here until commit or discard
            self._claimed = True
        missing = []
        p = self.target.parent
        while not p.exists() and p != p.parent:
            missing.append(p)
            p = p.parent
        try:
            with signals_blocked():  # a Ctrl-C between a mkdir and its record would leave the folder behind
                for d in reversed(missing):
                    d.mkdir()
                    self._created.append(d)
                name = f".{hidden_stem(self.target.name)}{STAGING_TAG}{os.getpid()}-{secrets.token_hex(4)}"
                staging = self.target.parent / name
                staging.mkdir()
                self._path = staging
        except OSError as err:
            self.discard()
            raise DataError(f"{_show(self.target)}: cannot create the output folder ({err.strerror or err})") from None
        return self

    def commit(self) -> Path:
        """Write the manifest and swap the staging folder in place of `target`; returns `target`."""
        if self.committed:
            return self.target
        staging = self.path
        try:
            mode = os.stat(self.target).st_mode & 0o7777 if self.target.is_dir() else _default_dir_mode()
            os.chmod(staging, mode)
            if self.manifest:
                from depthkit.io.manifest import write_manifest

                write_manifest(staging, self.kind, self.inputs, self.config)
        except BaseException as err:  # also SIGINT/SIGTERM (Interrupted) while the manifest hashes the files
            clearer = self._explain(err) if isinstance(err, Exception) else None
            self.discard()
            if clearer is not None:
                raise clearer from None
            if isinstance(err, OSError):
                raise DataError(f"{_show(self.target)}: cannot finish the output folder "
                                f"({err.strerror or err})") from None
            raise
        with signals_blocked():
            try:
                old = self._swap(staging)
            except OSError as err:
                self._discard_now()
                raise DataError(f"{_show(self.target)}: cannot move the new outputs into place "
                                f"({err.strerror or err})") from None
            self.committed = True
            COMMITTED.append(self.target)
            self._created = []
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
            self._release()
        return self.target

    def _release(self) -> None:
        if self._claimed:
            self._claimed = False
            release_folder(self.target)

    def _swap(self, staging: Path) -> Path | None:
        """Put `staging` at `target`; returns where the previous contents now lie (to be removed)."""
        target = self.target
        if not os.path.lexists(target):
            os.rename(staging, target)
            return None
        if _exchange(staging, target):
            return staging
        old = target.parent / f".{hidden_stem(target.name)}{OLD_TAG}{os.getpid()}-{secrets.token_hex(4)}"
        os.rename(target, old)
        try:
            os.rename(staging, target)
        except OSError:
            os.rename(old, target)
            raise
        return old

    def discard(self) -> None:
        """Remove the staging folder and any parents this object created; `target` is untouched."""
        with signals_blocked():
            self._discard_now()

    def _discard_now(self) -> None:
        if self._path is not None and not self.committed:
            remove_tree(self._path)
        for d in sorted(self._created, key=lambda p: len(p.parts), reverse=True):
            try:
                d.rmdir()
            except OSError:
                break
        self._created = []
        self._release()

    def __enter__(self) -> StagedFolder:
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abandon(exc)

    def abandon(self, exc: BaseException) -> None:
        """Discard after `exc`; raises the clearer error `_explain` gives for it, else returns (re-raise `exc`)."""
        replacement = self._explain(exc) if isinstance(exc, Exception) else None
        self.discard()
        if replacement is not None:
            raise replacement from None

    def _explain(self, exc: Exception) -> DataError | None:
        """A one-line DataError for a write that failed inside the staging folder, or None to let `exc` through.

        A full file system is said as such (`out_of_space`); a DataError that names the hidden staging folder
        names the output folder instead.
        """
        if self._path is None:
            return None
        staging = str(self._path)
        full = out_of_space(exc, self._path)
        if full is not None:
            what = f" ({full.replace(staging, _show(self.target))})" if full else ""
            return NoSpaceError(f"{_show(self.target)}: no space left on the device while writing it{what}; "
                                f"nothing was written there")
        if isinstance(exc, DataError) and staging in str(exc):
            err = DataError(str(exc).replace(staging, _show(self.target)))
            err.exit_code = exc.exit_code
            return err
        return None


def prepare_output(out: str | os.PathLike | None, kind: str = "run", inputs: Iterable[Any] = (),
                   trees: Iterable[Any] = (), overwrite: bool = False, config: Mapping[str, Any] | None = None,
                   option: str = "--out") -> StagedFolder:
    """Check `out` (see `check_output_folder`), clear stale staging folders, and return its `StagedFolder`.

    Enter it before the work starts: its staging folder is created then, so a place
    that cannot be written fails before anything runs. `inputs` (files) and the
    files in `trees` are recorded in the manifest as they are now.
    """
    inputs = [p for p in inputs if p is not None and os.fspath(p) != ""]
    trees = [t for t in trees if t is not None and os.fspath(t) != ""]
    path = check_output_folder(out, inputs, trees, overwrite=overwrite, option=option)
    recover_stale(path)
    return StagedFolder(path, kind=kind, inputs=inputs, config=config, shown=f"{option} {_show(path)}")


def stage_subfolder(parent: str | os.PathLike, name: str, kind: str = "frame", inputs: Iterable[Any] = (),
                    config: Mapping[str, Any] | None = None) -> StagedFolder:
    """A `StagedFolder` for `parent/name` inside an existing run folder (e.g. one frame of a batch).

    No input checks (the run folder was checked); a previous `parent/name` is
    replaced as a whole, a killed run's staging folder beside it is cleared.
    """
    if not name or "/" in name or name in (".", ".."):
        raise UsageError(f"output sub-folder name must be one plain name, got {name!r}")
    target = Path(parent) / name
    recover_stale(target)
    return StagedFolder(target, kind=kind, inputs=inputs, config=config)
