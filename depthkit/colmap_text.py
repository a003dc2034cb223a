"""Line-by-line check of a COLMAP text model (cameras.txt, images.txt, points3D.txt) before pycolmap reads it.

COLMAP's text reader takes numbers with C++ `>>`, which stops at the first character that is not part of one: a
trailing `60.0xyz` or `4x` is read as 60.0 or 4, an odd token left at the end of a track or a name cut at its first
space is dropped, a colour of 300 wraps to 44, and what it does refuse is a `Check failed` that names no file or
line. `check_text_model` reads the three files as COLMAP writes them and refuses anything else in one line,
`FILE:LINE: what was expected, got 'token'` (a token that is not UTF-8 is shown as bytes):

- cameras.txt: `CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]`, as many PARAMS as the model has (`CAMERA_MODELS`);
- images.txt: two lines per image, `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME` (the NAME cannot hold a space)
  and then, on the very next line, `POINTS2D[]` as (X, Y, POINT3D_ID) triples (an empty line for none);
- points3D.txt: `POINT3D_ID X Y Z R G B ERROR TRACK[]` as (IMAGE_ID, POINT2D_IDX) pairs;
- COLMAP 4's rigs.txt and frames.txt where present (pycolmap writes them): their fields in order, a frame's
  RIG_ID a rig, a CAMERA sensor a camera, a frame's CAMERA DATA_ID an image;
- numbers in decimal ASCII (`1`, `-0.5`, `2.`, `.5`, `1e-3`), finite; IDs and indices whole, in COLMAP's range;
- IDs unique per file; an image's CAMERA_ID a camera of cameras.txt; a track's IMAGE_ID an image of images.txt,
  its POINT2D_IDX one of that image's 2-D points, which observes this point (or no point: -1, which COLMAP fills).

What COLMAP accepts is accepted: `#` comments, blank lines, CRLF line ends, trailing whitespace, runs of spaces or
tabs between fields; a UTF-8 byte-order mark, which COLMAP does not skip, is skipped here and reported
(`TextModel.bom`), and `depthkit.colmap_model` hands pycolmap copies without it. The check is linear:
cameras.txt and the pose lines line by line, each POINTS2D line and the whole of points3D.txt in numpy passes
(numpy's parser refuses a token it cannot read to its end); the line-by-line look that names the wrong field
runs only once something is wrong. A 100k-point points3D.txt takes about as long as pycolmap's own read of it,
a fraction of a second.
"""
from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import NoReturn

import numpy as np

from depthkit.colmap_binary import CAMERA_MODELS, POINT_ID_LIMIT
from depthkit.errors import DataError

BOM = b"\xef\xbb\xbf"
#: COLMAP's invalid camera / image id (uint32 max); valid ones are below it.
MAX_ID = 2**32 - 2

_FLOAT = rb"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_UINT = rb"\d{1,18}"
_REF = rb"-?\d{1,18}"
#: A byte no decimal number or whitespace holds / a character no whole number (-1 aside) holds.
_NOT_NUMERIC = re.compile(rb"[^0-9eE.+\-\s]")
_NOT_WHOLE = re.compile(rb"[.eE+]")
_KINDS: dict[str, tuple[re.Pattern[bytes], str, int | None, int | None]] = {
    "id": (re.compile(_UINT), f"an integer 0 to {MAX_ID}", 0, MAX_ID),
    "point": (re.compile(_UINT), "a whole number below 2^53", 0, POINT_ID_LIMIT - 1),
    "ref": (re.compile(_REF), "-1 (no point) or a POINT3D_ID (a whole number below 2^53)", -1, POINT_ID_LIMIT - 1),
    "index": (re.compile(_UINT), f"an integer 0 to {MAX_ID}", 0, MAX_ID),
    "size": (re.compile(_UINT), "a whole number of pixels", 0, POINT_ID_LIMIT - 1),
    "color": (re.compile(_UINT), "an integer 0 to 255", 0, 255),
    "flag": (re.compile(_UINT), "0 or 1", 0, 1),
    "float": (re.compile(_FLOAT), "a finite decimal number", None, None),
}
_POSE = ("IMAGE_ID", "QW", "QX", "QY", "QZ", "TX", "TY", "TZ", "CAMERA_ID")
_POSE_KINDS = ("id", *["float"] * 7, "id")
_POINT_FIELDS = ("POINT3D_ID", "X", "Y", "Z", "R", "G", "B", "ERROR")
_POINT_KINDS = ("point", "float", "float", "float", "color", "color", "color", "float")


@dataclass
class TextModel:
    """What the check learnt: the line of each camera and image id, and the files that start with a UTF-8 BOM."""

    cameras: dict[int, int] = field(default_factory=dict)  # camera id -> line
    images: dict[int, int] = field(default_factory=dict)  # image id -> line
    bom: list[str] = field(default_factory=list)  # names of the files that start with a UTF-8 BOM


def _shown(token: bytes) -> str:
    """`token` quoted for a message: as text, or as bytes when it is not UTF-8."""
    try:
        return repr(token.decode("utf-8"))
    except UnicodeDecodeError:
        return repr(token)


def _read(path: Path, model: TextModel) -> bytes:
    """The bytes of `path` without a leading UTF-8 BOM (noted in `model.bom`)."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise DataError(f"{path}: cannot read the COLMAP model file ({err.strerror or type(err).__name__})") from None
    if data.startswith(BOM):
        model.bom.append(path.name)
        return data[len(BOM):]
    return data


def _lines(path: Path, model: TextModel) -> Iterator[tuple[int, bytes]]:
    """(line number, stripped line) of every line of `path` (comments and blank lines included)."""
    lines = _read(path, model).split(b"\n")
    if lines[-1] == b"":  # the end of the last line, not a line (std::getline)
        lines.pop()
    for number, line in enumerate(lines, 1):
        yield number, line.strip()


def _data(lines: Iterator[tuple[int, bytes]]) -> Iterator[tuple[int, bytes]]:
    return ((n, line) for n, line in lines if line and not line.startswith(b"#"))


def _value(where: str, name: str, kind: str, token: bytes) -> float:
    """The number `token` of field `name` as `kind` asks (see `_KINDS`), or a DataError naming `where`."""
    pattern, expected, lo, hi = _KINDS[kind]
    value = float(token) if pattern.fullmatch(token) else float("nan")
    ok = np.isfinite(value) and (lo is None or hi is None or (value == int(value) and lo <= int(token) <= hi))
    if not ok:
        raise DataError(f"{where}: expected {name} as {expected}, got {_shown(token)}")
    return value


def _fields(where: str, tokens: list[bytes], names: tuple[str, ...], kinds: tuple[str, ...]) -> list[float]:
    return [_value(where, name, kind, tok) for tok, name, kind in zip(tokens, names, kinds, strict=True)]


# -- cameras.txt ----------------------------------------------------------------------------------------------------
def _cameras(path: Path, model: TextModel) -> None:
    for n, line in _data(_lines(path, model)):
        where = f"{path}:{n}"
        tokens = line.split()
        if len(tokens) < 4:
            raise DataError(f"{where}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[], got {len(tokens)} field(s) "
                            f"{_shown(line)}")
        cid = int(_value(where, "CAMERA_ID", "id", tokens[0]))
        name = tokens[1].decode("utf-8", "replace")
        if name not in CAMERA_MODELS:
            import difflib

            close = difflib.get_close_matches(name.upper(), list(CAMERA_MODELS), n=1)
            hint = f"; did you mean {close[0]}?" if close else ""
            raise DataError(f"{where}: expected MODEL as a COLMAP camera model (PINHOLE, SIMPLE_RADIAL, OPENCV, ...: "
                            f"{len(CAMERA_MODELS)} names in upper case), got {_shown(tokens[1])}{hint}")
        _fields(where, tokens[2:4], ("WIDTH", "HEIGHT"), ("size", "size"))
        params = CAMERA_MODELS[name][1]
        if len(tokens) - 4 != len(params):
            raise DataError(f"{where}: expected {len(params)} PARAMS of a {name} camera ({', '.join(params)}), got "
                            f"{len(tokens) - 4}: {_shown(b' '.join(tokens[4:]))}")
        _fields(where, tokens[4:], tuple(f"{p} (PARAMS of camera {cid})" for p in params), ("float",) * len(params))
        if cid in model.cameras:
            raise DataError(f"{where}: camera {cid} is listed twice (also on line {model.cameras[cid]}); expected "
                            f"each CAMERA_ID once, got {_shown(tokens[0])}")
        model.cameras[cid] = n


# -- images.txt -----------------------------------------------------------------------------------------------------
def _numbers(data: bytes, count: int) -> np.ndarray | None:
    """The `count` float64 values of `data`, whitespace-separated decimal numbers (`_FLOAT`) and nothing else, or None
    for anything else (one C pass: numpy's parser refuses a token it cannot read to its end)."""
    if count == 0:
        return np.zeros(0)
    if _NOT_NUMERIC.search(data):
        return None
    try:
        values = np.fromstring(data, sep=" ")
    except ValueError:
        return None
    return values if values.size == count else None


def _points2d(where: str, line: bytes, iid: int) -> np.ndarray:
    """K int64: the POINT3D_ID of each 2-D point of a POINTS2D line (-1 for none)."""
    if line.startswith(b"#"):
        raise DataError(f"{where}: expected the POINTS2D line of image {iid} (X Y POINT3D_ID triples, or an empty "
                        f"line) right after its pose line, got a comment {_shown(line[:60])}")
    tokens = line.split()
    values = _numbers(line, len(tokens)) if len(tokens) % 3 == 0 else None
    if values is None or _NOT_WHOLE.search(b" ".join(tokens[2::3])):
        _bad_points2d(where, tokens, iid)
    values = values.reshape(-1, 3)
    refs = values[:, 2]
    bad = np.flatnonzero(~np.isfinite(values[:, :2]).all(axis=1) | (refs < -1) | (refs >= POINT_ID_LIMIT))
    if bad.size:
        _bad_points2d(where, tokens[3 * int(bad[0]):3 * int(bad[0]) + 3], iid, int(bad[0]))
    return refs.astype(np.int64)  # exact: below POINT_ID_LIMIT


def _bad_points2d(where: str, tokens: list[bytes], iid: int, first: int = 0) -> NoReturn:
    """The DataError for a POINTS2D line: the first token that is wrong, else the triple that is short."""
    for k, tok in enumerate(tokens):
        kind = "ref" if k % 3 == 2 else "float"
        _value(where, f"{('X', 'Y', 'POINT3D_ID')[k % 3]} of 2-D point {first + k // 3} of image {iid}", kind, tok)
    left = len(tokens) % 3 or 3
    raise DataError(f"{where}: expected the POINTS2D line of image {iid} as (X, Y, POINT3D_ID) triples, got "
                    f"{len(tokens)} numbers (the last triple lacks {3 - left}: {_shown(b' '.join(tokens[-left:]))})")


def _images(path: Path, model: TextModel, cameras: Path) -> dict[int, np.ndarray]:
    """Each image's POINT3D_IDs (by image id), the two lines of each image checked."""
    observed: dict[int, np.ndarray] = {}
    lines = _lines(path, model)
    for n, line in _data(lines):
        where = f"{path}:{n}"
        tokens = line.split()
        if len(tokens) != 10:
            extra = (f"; an image NAME cannot hold a space (COLMAP would read {_shown(tokens[9])})"
                     if len(tokens) > 10 else "")
            raise DataError(f"{where}: expected 10 fields, IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got "
                            f"{len(tokens)}: {_shown(line[:120])}{extra}")
        values = _fields(where, tokens[:9], _POSE, _POSE_KINDS)
        iid, cid = int(values[0]), int(values[8])
        if iid in model.images:
            raise DataError(f"{where}: image {iid} is listed twice (also on line {model.images[iid]}); expected "
                            f"each IMAGE_ID once, got {_shown(tokens[0])}")
        if cid not in model.cameras:
            known = ", ".join(str(c) for c in sorted(model.cameras)[:5]) or "none"
            raise DataError(f"{where}: image {iid} names CAMERA_ID {cid}, which {cameras.name} does not hold "
                            f"(its cameras: {known}); expected a camera of the model, got {_shown(tokens[8])}")
        model.images[iid] = n
        following = next(lines, None)
        if following is None:
            raise DataError(f"{where}: image {iid} has no POINTS2D line: the file ends after its pose line; expected "
                            f"two lines per image (the POINTS2D line may be empty), got the end of the file")
        observed[iid] = _points2d(f"{path}:{following[0]}", following[1], iid)
    return observed


# -- points3D.txt ---------------------------------------------------------------------------------------------------
def _point_line(where: str, line: bytes, strict: bool = True) -> None:
    """The DataError for a points3D.txt data line: the first field that is wrong (with `strict`, a line whose
    fields are each right is refused for its length)."""
    tokens = line.split()
    if len(tokens) < 8:
        raise DataError(f"{where}: expected POINT3D_ID X Y Z R G B ERROR TRACK[], got {len(tokens)} field(s) "
                        f"{_shown(line[:120])}")
    pid = int(_value(where, "POINT3D_ID", "point", tokens[0]))
    _fields(where, tokens[1:8], _POINT_FIELDS[1:], _POINT_KINDS[1:])
    track = tokens[8:]
    for k, tok in enumerate(track):
        _value(where, f"{('IMAGE_ID', 'POINT2D_IDX')[k % 2]} of track element {k // 2} of 3-D point {pid}",
               ("id", "index")[k % 2], tok)
    if not strict and len(track) % 2 == 0:
        return
    raise DataError(f"{where}: expected the TRACK of 3-D point {pid} as (IMAGE_ID, POINT2D_IDX) pairs, got "
                    f"{len(track)} numbers (the last, {_shown(track[-1])}, has no POINT2D_IDX)" if len(track) % 2 else
                    f"{where}: expected POINT3D_ID X Y Z R G B ERROR TRACK[], got {_shown(line[:120])}")


def _classes() -> np.ndarray:
    """Each byte's class: 0 none a number holds, 1 whitespace, 2 a digit, 3 a sign, point or exponent."""
    out = np.zeros(256, np.uint8)
    out[list(b" \t\n\r\v\f")] = 1
    out[list(b"0123456789")] = 2
    out[list(b"eE.+-")] = 3
    return out


_CLASS = _classes()
_COMMENT = re.compile(rb"(?m)^[ \t\r\v\f]*#.*$")


def _point_fault(path: Path, data: bytes, lines: Sequence[int]) -> NoReturn:
    """The DataError for the first of `lines` (0-based) of points3D.txt that holds a wrong field."""
    text = data.split(b"\n")
    for line in lines:
        _point_line(f"{path}:{line + 1}", text[line].strip(), strict=False)
    line = lines[0]
    raise DataError(f"{path}:{line + 1}: expected POINT3D_ID X Y Z R G B ERROR TRACK[] as decimal numbers, got "
                    f"{_shown(text[line].strip()[:120])}")


@dataclass
class _Tokens:
    """The whitespace-separated tokens of a file: byte offset and 0-based line of each, the lines that hold any
    (`rows`) and how many each holds (`count`)."""

    starts: np.ndarray
    line_of: np.ndarray
    rows: np.ndarray
    count: np.ndarray

    @cached_property
    def first(self) -> np.ndarray:
        """The index of the first token of each of `rows`."""
        return np.cumsum(self.count) - self.count

    @cached_property
    def field(self) -> np.ndarray:
        """Each token's place on its line (0 = the first field)."""
        return np.arange(len(self.starts)) - np.repeat(self.first, self.count)


def _tokens(space: np.ndarray, newlines: np.ndarray) -> _Tokens:
    starts = np.flatnonzero(~space & np.concatenate([[True], space[:-1]])[:len(space)])
    line_of = np.searchsorted(newlines, starts)
    counts = np.bincount(line_of, minlength=len(newlines) + 1)
    rows = np.flatnonzero(counts)
    return _Tokens(starts, line_of, rows, counts[rows])


def _syntax_fault(cls: np.ndarray, newlines: np.ndarray, tok: _Tokens) -> int:
    """The 0-based line of the first points3D.txt line that is short, holds a byte no number has, or a sign, point
    or exponent in a whole-number field; -1 for none. `cls` is each byte's `_CLASS`."""
    short = np.flatnonzero((tok.count < 8) | (tok.count % 2 == 1))
    if short.size:
        return int(tok.rows[short[0]])
    odd = np.flatnonzero(cls == 0)
    if odd.size:
        return int(np.searchsorted(newlines, odd[0]))
    fraction = np.maximum.reduceat(cls == 3, tok.starts)  # per token: holds a sign, point or exponent
    whole = np.flatnonzero(fraction & ~np.isin(tok.field, (1, 2, 3, 7)))  # X Y Z ERROR may hold them
    return int(tok.line_of[whole[0]]) if whole.size else -1


def _points(path: Path, model: TextModel, images: Path, observed: dict[int, np.ndarray]) -> None:
    """points3D.txt, checked in numpy passes over the whole file; a line by line look for the message of a fault."""
    data = _read(path, model)
    blob = _COMMENT.sub(b"", data) if b"#" in data else data  # comments blanked: the line numbers stay
    cls = _CLASS[np.frombuffer(blob, np.uint8)]
    newlines = np.flatnonzero(np.frombuffer(blob, np.uint8) == 10)
    tok = _tokens(cls == 1, newlines)
    if not tok.rows.size:
        return
    line = _syntax_fault(cls, newlines, tok)
    if line >= 0:
        _point_fault(path, data, [line])
    try:
        values = np.fromstring(blob, sep=" ")
    except ValueError:
        values = np.zeros(0)
    if values.size != len(tok.starts):  # a token numpy could not read to its end
        _point_fault(path, data, tok.rows.tolist())
    head = values[tok.first[:, None] + np.arange(8)]
    bad = np.flatnonzero((head[:, 0] >= POINT_ID_LIMIT) | ~np.isfinite(head[:, [1, 2, 3, 7]]).all(axis=1) |
                         (head[:, 4:7] > 255).any(axis=1))
    if bad.size:
        _point_fault(path, data, [int(tok.rows[bad[0]])])
    pid = head[:, 0].astype(np.int64)  # exact: below POINT_ID_LIMIT
    _check_unique(path, tok.rows + 1, pid)
    lengths = (tok.count - 8) // 2
    track = values[tok.field >= 8].reshape(-1, 2)
    over = np.flatnonzero((track > MAX_ID).any(axis=1))
    if over.size:
        _point_fault(path, data, [int(tok.rows[np.repeat(np.arange(len(tok.rows)), lengths)[over[0]]])])
    _check_tracks(path, tok.rows + 1, pid, track.astype(np.int64), lengths, images, observed)


def _check_unique(path: Path, lines: np.ndarray, pid: np.ndarray) -> None:
    """A DataError for a POINT3D_ID listed twice."""
    order = np.argsort(pid, kind="stable")
    same = np.flatnonzero(pid[order][1:] == pid[order][:-1])
    if same.size:
        first, second = sorted((int(order[same[0]]), int(order[same[0] + 1])))
        raise DataError(f"{path}:{lines[second]}: 3-D point {pid[second]} is listed twice (also on line "
                        f"{lines[first]}); expected each POINT3D_ID once, got '{pid[second]}'")


def _check_tracks(path: Path, lines: np.ndarray, pid: np.ndarray, track: np.ndarray, lengths: np.ndarray,
                  images: Path, observed: dict[int, np.ndarray]) -> None:
    """Every track element names an image of images.txt and one of its 2-D points, which observes this point."""
    if not track.size:
        return
    owner = np.repeat(np.arange(len(pid)), lengths)
    known = np.array(sorted(observed), dtype=np.int64)
    slot = np.clip(np.searchsorted(known, track[:, 0]), 0, max(len(known) - 1, 0))
    missing = np.flatnonzero(known[slot] != track[:, 0]) if known.size else np.arange(len(track))
    if missing.size:
        e = int(missing[0])
        raise DataError(f"{path}:{lines[owner[e]]}: the track of 3-D point {pid[owner[e]]} names IMAGE_ID "
                        f"{track[e, 0]}, which {images.name} does not hold; expected an image of the model, got "
                        f"'{track[e, 0]}'")
    counts = np.array([observed[int(i)].size for i in known], dtype=np.int64)
    over = np.flatnonzero(track[:, 1] >= counts[slot])
    if over.size:
        e = int(over[0])
        n = int(counts[slot[e]])
        raise DataError(f"{path}:{lines[owner[e]]}: the track of 3-D point {pid[owner[e]]} names POINT2D_IDX "
                        f"{track[e, 1]} of image {track[e, 0]}, which has {n} 2-D point(s) in {images.name}; "
                        f"expected an index 0 to {n - 1}, got '{track[e, 1]}'" if n else
                        f"{path}:{lines[owner[e]]}: the track of 3-D point {pid[owner[e]]} names POINT2D_IDX "
                        f"{track[e, 1]} of image {track[e, 0]}, whose POINTS2D line in {images.name} is empty; "
                        f"expected an image that observes the point, got '{track[e, 1]}'")
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
    refs = np.concatenate([observed[int(i)] for i in known])[offsets[slot] + track[:, 1]]
    wrong = np.flatnonzero((refs != -1) & (refs != pid[owner]))
    if wrong.size:
        e = int(wrong[0])
        raise DataError(f"{path}:{lines[owner[e]]}: the track of 3-D point {pid[owner[e]]} names 2-D point "
                        f"{track[e, 1]} of image {track[e, 0]}, which observes 3-D point {refs[e]} in "
                        f"{images.name}; expected the two files to agree, got '{track[e, 0]} {track[e, 1]}'")


# -- rigs.txt and frames.txt (COLMAP 4) ----------------------------------------------------------------------------
class _Walk:
    """The fields of one rigs.txt / frames.txt line, taken in order; a DataError naming the line for a wrong one."""

    def __init__(self, where: str, line: bytes):
        self.where, self.tokens, self.at = where, line.split(), 0

    def take(self, name: str, kind: str) -> int:
        if self.at >= len(self.tokens):
            raise DataError(f"{self.where}: expected {name}, got the end of the line after {self.at} field(s)")
        self.at += 1
        value = _value(self.where, name, kind, self.tokens[self.at - 1])
        return int(value) if kind != "float" else 0

    def sensor(self, name: str, cameras: dict[int, int]) -> tuple[bytes, int]:
        """(SENSOR_TYPE, SENSOR_ID); a CAMERA one must be a camera of cameras.txt."""
        if self.at >= len(self.tokens) or self.tokens[self.at] not in (b"CAMERA", b"IMU"):
            got = _shown(self.tokens[self.at]) if self.at < len(self.tokens) else "the end of the line"
            raise DataError(f"{self.where}: expected {name} TYPE as CAMERA or IMU, got {got}")
        kind = self.tokens[self.at]
        self.at += 1
        ident = self.take(f"{name} ID", "id")
        if kind == b"CAMERA" and ident not in cameras:
            raise DataError(f"{self.where}: {name} CAMERA {ident} is not a camera of cameras.txt; expected a camera "
                            f"of the model, got '{ident}'")
        return kind, ident

    def pose(self, name: str) -> None:
        for part in ("QW", "QX", "QY", "QZ", "TX", "TY", "TZ"):
            self.take(f"{part} of {name}", "float")

    def done(self) -> None:
        if self.at < len(self.tokens):
            raise DataError(f"{self.where}: expected the end of the line after {self.at} field(s), got "
                            f"{_shown(self.tokens[self.at])} ({len(self.tokens) - self.at} more)")


def _unique(where: str, what: str, ident: int, seen: dict[int, int], line: int) -> None:
    if ident in seen:
        raise DataError(f"{where}: {what} {ident} is listed twice (also on line {seen[ident]}); expected each "
                        f"{what.upper().replace(' ', '_')}_ID once, got '{ident}'")
    seen[ident] = line


def _rigs(path: Path, model: TextModel) -> dict[int, int]:
    """rigs.txt: RIG_ID NUM_SENSORS [REF_SENSOR_TYPE REF_SENSOR_ID] then (TYPE ID HAS_POSE [7 numbers]) per sensor."""
    rigs: dict[int, int] = {}
    for n, line in _data(_lines(path, model)):
        walk = _Walk(f"{path}:{n}", line)
        _unique(walk.where, "rig", walk.take("RIG_ID", "id"), rigs, n)
        sensors = walk.take("NUM_SENSORS", "index")
        if sensors:
            walk.sensor("REF_SENSOR", model.cameras)
        for k in range(1, sensors):
            walk.sensor(f"sensor {k}", model.cameras)
            if walk.take(f"HAS_POSE of sensor {k} (0 or 1)", "flag"):
                walk.pose(f"sensor {k}")
        walk.done()
    return rigs


def _frames(path: Path, model: TextModel, rigs: dict[int, int] | None) -> None:
    """frames.txt: FRAME_ID RIG_ID QW QX QY QZ TX TY TZ NUM_DATA_IDS then (SENSOR_TYPE SENSOR_ID DATA_ID) per id."""
    frames: dict[int, int] = {}
    for n, line in _data(_lines(path, model)):
        walk = _Walk(f"{path}:{n}", line)
        _unique(walk.where, "frame", walk.take("FRAME_ID", "id"), frames, n)
        rig = walk.take("RIG_ID", "id")
        if rigs is not None and rig not in rigs:
            raise DataError(f"{walk.where}: RIG_ID {rig} is not a rig of rigs.txt; expected a rig of the model, got "
                            f"'{rig}'")
        walk.pose("RIG_FROM_WORLD")
        for k in range(walk.take("NUM_DATA_IDS", "index")):
            kind, _ = walk.sensor(f"data id {k}: SENSOR", model.cameras)
            image = walk.take(f"DATA_ID of data id {k}", "id")
            if kind == b"CAMERA" and image not in model.images:
                raise DataError(f"{walk.where}: data id {k} names image {image}, which images.txt does not hold; "
                                f"expected an IMAGE_ID of the model, got '{image}'")
        walk.done()


def check_text_model(folder: str | Path) -> TextModel:
    """A one-line DataError (`FILE:LINE: ...`) for the first line of the text model in `folder` that COLMAP would
    misread or refuse; what the check learnt otherwise."""
    folder = Path(folder)
    model = TextModel()
    cameras, images, points = (folder / f"{stem}.txt" for stem in ("cameras", "images", "points3D"))
    _cameras(cameras, model)
    observed = _images(images, model, cameras)
    _points(points, model, images, observed)
    rigs = _rigs(folder / "rigs.txt", model) if (folder / "rigs.txt").is_file() else None
    if (folder / "frames.txt").is_file():
        _frames(folder / "frames.txt", model, rigs)
    return model
