"""Frame names that one file system keeps apart and another takes for one name.

A dataset read on Linux may hold `Kitchen.png` and `kitchen.png`, or `café.png` spelled once with a
precomposed `é` (NFC) and once with `e` + a combining accent (NFD). Their output folders `OUT/Kitchen`
and `OUT/kitchen` are one folder on a case-insensitive file system (macOS, Windows, some mounts), and
the two `café` folders are one on a normalisation-insensitive one (macOS): one frame's outputs would
silently replace the other's. `fs_folding` asks the file system itself, with a probe file, and
`check_frame_names` refuses such names up front, naming both inputs; elsewhere they run as before.
"""
from __future__ import annotations

import contextlib
import os
import unicodedata
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

from depthkit.errors import DataError


class Folding(NamedTuple):
    """How a file system compares names: ignoring case, ignoring Unicode normalisation (NFC vs NFD)."""

    case: bool = False
    normalisation: bool = False


def _probe(folder: Path, name: str, other: str) -> bool | None:
    """Whether `other` names the file `name` just made in `folder` (None when no probe file can be made there)."""
    path = folder / name
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
    except (OSError, UnicodeError):
        return None
    try:
        os.close(fd)
        try:
            return os.path.samefile(path, folder / other)
        except (OSError, UnicodeError):
            return False
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)


def fs_folding(where: str | os.PathLike) -> Folding:
    """How the file system holding `where` (a folder, or where it would be made) compares names.

    Two probe files are made in the nearest existing folder and removed at once: `...-Xe` looked up as
    `...-xe` (case), and one with a precomposed `é` looked up in its decomposed spelling (normalisation).
    A folder where no file can be made is taken as case- and normalisation-sensitive (writing there fails
    anyway, with its own message).
    """
    from depthkit.io.outfolder import nearest_existing

    folder = nearest_existing(where)
    if not folder.is_dir():
        return Folding()
    stem = f".depthkit-name-probe-{os.getpid()}-{os.urandom(4).hex()}"
    composed = stem + "-\u00e9"
    return Folding(case=bool(_probe(folder, stem + "-X", stem + "-x")),
                   normalisation=bool(_probe(folder, composed, unicodedata.normalize("NFD", composed))))


def fold_key(name: str, folding: Folding) -> str:
    """`name` as a file system with `folding` sees it: NFC when it ignores normalisation, casefolded when it
    ignores case (two names with one key are one file there)."""
    key = unicodedata.normalize("NFC", name) if folding.normalisation else name
    if folding.case:
        key = key.casefold()
        if folding.normalisation:
            key = unicodedata.normalize("NFC", key)
    return key


def may_clash(names: Sequence[str]) -> bool:
    """Whether two of `names` differ and still agree once casefolded and NFC-normalised (cheap: no probe)."""
    return len({fold_key(n, Folding(True, True)) for n in names}) < len(set(names))


def name_clash(names: Sequence[str], folding: Folding) -> tuple[int, int] | None:
    """The positions (first, second) of the first two different names a file system with `folding` takes for
    one, else None.

    >>> name_clash(["Kitchen", "hall", "kitchen"], Folding(case=True))
    (0, 2)
    >>> name_clash(["Kitchen", "kitchen"], Folding()) is None
    True
    """
    seen: dict[str, int] = {}
    for i, name in enumerate(names):
        j = seen.setdefault(fold_key(name, folding), i)
        if j != i and names[j] != name:
            return j, i
    return None


#: What a clash would do, for the message (a run's frame folders; `depthkit sfm`'s links in OUT/images).
FOLDERS_CLASH = "their output folders would be one and one frame's outputs would replace the other's"


def clash_message(first: str, second: str, a: str, b: str, out: str, folding: Folding,
                  clash: str = FOLDERS_CLASH) -> str:
    """The one line refusing frames `a` and `b` (read from `first` and `second`) on `--out out`."""
    by_case = fold_key(a, Folding(normalisation=folding.normalisation)) != \
        fold_key(b, Folding(normalisation=folding.normalisation))
    how = ("differ only in case, and --out {out} is on a case-insensitive file system" if by_case else
           "differ only in their Unicode normalisation (NFC / NFD), and --out {out} is on a file system that "
           "ignores it").format(out=out)
    return f"{first} and {second}: the frame names {a!r} and {b!r} {how}, where {clash}; rename one of them"


def check_frame_names(names: Sequence[str], out: str | os.PathLike, source: Callable[[int], str],
                      clash: str = FOLDERS_CLASH) -> None:
    """A one-line DataError when two frame names would give one output folder in `out`'s file system.

    `source(i)` names frame i's input for the message. The file system is probed only when two names
    could clash at all (they agree once casefolded and NFC-normalised), so most runs touch nothing.
    """
    if not may_clash(names):
        return
    folding = fs_folding(out)
    pair = name_clash(names, folding)
    if pair is not None:
        i, j = pair
        raise DataError(clash_message(source(i), source(j), names[i], names[j], os.fspath(out), folding, clash))


def number_key(name: str) -> list[tuple[int, str]]:
    """A sort key reading the digit runs of `name` as numbers (frame_2 before frame_10)."""
    import re

    return [(int(part), "") if i % 2 else (-1, part) for i, part in enumerate(re.split(r"(\d+)", name))]


def number_order_break(names: Sequence[str]) -> int | None:
    """The first i where `names[i]` comes after `names[i + 1]` in number order (frame_10 before frame_2: names
    sorted as text, numbered without zero padding), or None when the names are in number order."""
    keys = [number_key(n) for n in names]
    return next((i for i in range(len(keys) - 1) if keys[i] > keys[i + 1]), None)
