"""Mesh and point-cloud files checked before Open3D reads them: counts in a header against the bytes that follow.

Open3D's readers size their arrays from the counts a file's header declares before they read a
single value: a 100-byte PLY whose header says `element vertex 1000000000` made `depthkit view`
allocate 22 GB (and the OOM killer end it); a PCD's `POINTS`, an OFF's counts line, a binary
STL's triangle count do the same. `check_header(path)` refuses such a file with one DataError
line naming it, what the header declares and the bytes that follow, in microseconds, before
any allocation. Every place that hands a user's mesh or point file to Open3D calls it first.

    check_header(path)                 # by suffix: .ply, .pcd, .pts, .off, .stl (others pass)
    count, props = ply_header(path)    # a PLY's vertex count and its vertex properties
"""
from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import numpy as np

from depthkit.errors import DataError
from depthkit.io.paths import special_kind

#: Bytes of each PLY scalar type (the names of the PLY 1.0 specification and their sized aliases).
PLY_TYPE_BYTES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
                  "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def ply_header(path: Path) -> tuple[int | None, set[str]]:
    """(the vertex count a PLY header declares, its vertex element's property names): read from its `element vertex N`
    and `property TYPE NAME` lines, not from a comment; (None, set()) without a vertex element.

    A count that is no whole number, or more elements than the bytes after the header can hold (a truncated file, or
    a corrupt header whose count Open3D would allocate before reading: 2e9 vertices are 48 GB), is a DataError: the
    size check comes before any allocation; so is a binary PLY without list properties whose data is longer than
    its header says (Open3D read the first bytes as the points and ignored the rest). In an ASCII PLY each line
    of an element without list properties must hold one value per property (`_check_ascii_rows`).
    """
    count: int | None = None
    props: set[str] = set()
    elements: list[tuple[str, int, list[tuple[int, bool]]]] = []  # (name, count, [(bytes, is_list)])
    names: list[list[str]] = []  # each element's property names
    fmt = None
    current = None
    ended = False
    header_lines = 0
    with path.open("rb") as fh:
        for _ in range(100_000):  # header lines; a header without end_header is Open3D's to refuse
            line = fh.readline(4096)
            header_lines += 1
            if not line:
                break
            if line.strip() == b"end_header":
                ended = True
                break
            words = line.split()
            if words[:1] in ([b"comment"], [b"obj_info"]):
                _check_comment(path, line, words[0], header_lines)
            if len(words) >= 2 and words[0] == b"format":
                fmt = words[1].decode("ascii", "replace")
            elif len(words) == 3 and words[0] == b"element":
                current = words[1]
                name = current.decode("ascii", "replace")
                if not words[2].isdigit():
                    raise DataError(f"{path}: malformed PLY header: element {name} has count "
                                    f"{words[2].decode('ascii', 'replace')!r}, expected a whole number")
                elements.append((name, int(words[2]), []))
                names.append([])
                if current == b"vertex":
                    count = int(words[2])
            elif len(words) >= 3 and words[0] == b"property" and elements:
                is_list = words[1] == b"list"
                size = PLY_TYPE_BYTES.get(words[2 if is_list else 1].decode("ascii", "replace"), 1)
                elements[-1][2].append((size, is_list))
                names[-1].append(words[-1].decode("ascii", "replace"))
                if current == b"vertex":
                    props.add(words[-1].decode("ascii", "replace"))
        body = path.stat().st_size - fh.tell()
        if ended and fmt == "ascii":
            _check_ascii_rows(fh, path, elements, names, header_lines)
    if ended and fmt is not None:
        binary = fmt.startswith("binary")
        need = 0
        for name, n, fields in elements:
            # the least one element can take: binary, each scalar's bytes (a list: its count, empty); ascii, one
            # character and one separator per value
            per = sum(size for size, _ in fields) if binary else 2 * len(fields)
            need += n * per
            if need > body + 1:
                what = f"{n} vertices" if name == "vertex" else f"{n} '{name}' elements"
                raise DataError(f"{path}: truncated or malformed PLY: its header declares {what}, at least {need} "
                                f"bytes of {fmt} data, but {max(body, 0)} bytes follow the header")
        fixed = binary and all(not is_list for _, _, fields in elements for _, is_list in fields)
        if fixed and body > need + 2:  # a line end after the data is harmless; more is data the header misdescribes
            declared = ", ".join(f"{n} vertices" if name == "vertex" else f"{n} '{name}' elements"
                                 for name, n, _ in elements)
            raise DataError(f"{path}: malformed PLY: its header declares {declared} of exactly {need} bytes of {fmt} "
                            f"data, but {body} bytes follow the header: the header does not describe the data (a "
                            "property type of another size, e.g. doubles declared float, or a wrong count), and its "
                            "points would be read as others")
    return count, props


#: Longest text of a PLY header's `comment` or `obj_info` line Open3D's reader (RPly, its LINESIZE of 1024) takes: a
#: longer one failed an assertion there and aborted the process (SIGABRT, no message).
PLY_COMMENT_LIMIT = 1023


def _check_comment(path: Path, line: bytes, keyword: bytes, lineno: int) -> None:
    """A DataError naming a `comment` / `obj_info` header line whose text (after the keyword and one separator, up
    to the line feed: a CR counts) is longer than `PLY_COMMENT_LIMIT` bytes, before Open3D reads the file."""
    text = line.lstrip()[len(keyword) + 1:]
    text = text[:-1] if text.endswith(b"\n") else text
    if len(text) > PLY_COMMENT_LIMIT:
        what = f"{len(text)} bytes" if len(line) < 4096 else "over 4 KB"
        raise DataError(f"{path}: PLY header line {lineno}: its {keyword.decode()} text is {what} long; Open3D's PLY "
                        f"reader takes at most {PLY_COMMENT_LIMIT} (shorten or remove that line)")


def _check_ascii_rows(fh: BinaryIO, path: Path, elements: list[tuple[str, int, list[tuple[int, bool]]]],
                      names: list[list[str]], lineno: int) -> None:
    """A DataError naming the first line of an ASCII PLY's elements (read from `fh`, just after the header) whose
    count of values is not its element's count of properties. Open3D's reader (RPly) takes the values as one
    stream: a vertex line of 5 values under 3 properties shifted every later vertex by 2 values, and the map was
    read as other points, without a word. Elements with a list property (faces) vary in length: the check ends
    at the first one (each instance is still one line). `lineno`: the header's lines."""
    for (name, count, fields), props in zip(elements, names, strict=True):
        if any(is_list for _, is_list in fields):
            return
        done = 0
        while done < count:
            line = fh.readline()
            if not line:
                return  # cut short: the size check, or Open3D, says so
            lineno += 1
            values = line.split()
            if not values:
                continue
            if len(values) != len(props):
                raise DataError(f"{path}: malformed ASCII PLY: line {lineno} ({name} {done}) holds {len(values)} "
                                f"value(s), but the header declares {len(props)} {name} properties "
                                f"({' '.join(props)}); one line per {name}, one value per property")
            done += 1


def pcd_header(path: Path) -> None:
    """A DataError when a PCD header declares more points than the bytes after it can hold (checked before Open3D
    allocates them)."""
    fields: dict[str, list[bytes]] = {}
    with path.open("rb") as fh:
        for _ in range(64):
            line = fh.readline(65536)
            if not line:
                return  # no DATA line: Open3D's to refuse
            words = line.split()
            if not words or words[0].startswith(b"#"):
                continue
            key = words[0].decode("ascii", "replace").upper()
            fields[key] = words[1:]
            if key == "DATA":
                break
        else:
            return
        start = fh.tell()
        body = path.stat().st_size - start
        head = fh.read(8)

    def ints(key: str) -> list[int] | None:
        vals = fields.get(key)
        return [int(v) for v in vals] if vals and all(v.isdigit() for v in vals) else None

    points = ints("POINTS")
    width, height = ints("WIDTH"), ints("HEIGHT")
    if points is None and width and height:
        points = [width[0] * height[0]]
    if points is None or len(points) != 1:
        raise DataError(f"{path}: malformed PCD header: POINTS (or WIDTH x HEIGHT) must be a whole number, got "
                        f"{b' '.join(fields.get('POINTS', [])).decode('ascii', 'replace')!r}")
    n = points[0]
    sizes, counts = ints("SIZE") or [], ints("COUNT") or [1] * len(fields.get("FIELDS", []))
    row = sum(s * c for s, c in zip(sizes, counts, strict=False)) if sizes else 4 * len(fields.get("FIELDS", []))
    mode = (fields.get("DATA") or [b"ascii"])[0].decode("ascii", "replace").lower()
    if mode == "binary_compressed":
        if len(head) < 8:
            need, have = 8, body
        else:
            compressed, raw = int.from_bytes(head[:4], "little"), int.from_bytes(head[4:], "little")
            if raw != n * row:
                raise DataError(f"{path}: malformed PCD: its header declares {n} points ({n * row} bytes), its "
                                f"compressed data holds {raw} bytes")
            need, have = compressed + 8, body
    else:
        need, have = n * (row if mode == "binary" else 2 * sum(counts)), body + 1
    if need > have:
        raise DataError(f"{path}: truncated or malformed PCD: its header declares {n} points, at least {need} bytes "
                        f"of {mode} data, but {max(body, 0)} bytes follow the header")
    if mode == "ascii":
        _check_pcd_rows(path, start, n, sum(counts), b" ".join(fields.get("FIELDS", [])).decode("ascii", "replace"))


def _check_pcd_rows(path: Path, start: int, points: int, values: int, names: str) -> None:
    """A DataError naming the first line of an ASCII PCD's data (from byte `start`) that is not `values` numbers,
    or a count of lines other than `points`. Open3D skipped a short line and left its point uninitialised memory
    (a line '0 0' gave a point (2e-312, 7e-310, 1.5)), and read a word as 0, without a word."""
    rows = 0
    with path.open("rb") as fh:
        fh.seek(start)
        lineno = _lines_before(path, start)
        for line in fh:
            lineno += 1
            words = line.split()
            if not words:
                continue
            if len(words) != values or _numbers(line) is None:
                got = line.strip()[:60].decode("ascii", "replace")
                raise DataError(f"{path}: malformed PCD: line {lineno} holds {got!r}, expected {values} numbers "
                                f"({names})")
            rows += 1
    if rows != points:
        raise DataError(f"{path}: malformed PCD: its header declares {points} points, but {rows} data line(s) follow")


def _lines_before(path: Path, offset: int) -> int:
    """The number of lines in the first `offset` bytes of `path` (a header: small)."""
    with path.open("rb") as fh:
        return fh.read(offset).count(b"\n")


def _pts_count(fh: BinaryIO, path: Path) -> tuple[int, int]:
    """(the point count a .pts file starts with, the lines read up to it: blank lines before it are skipped); a
    DataError when its first line is no count."""
    lines = 0
    while True:
        first = fh.readline(4096)
        lines += 1
        if not first or first.strip():
            break
    words = first.split()
    if len(words) != 1 or not words[0].isdigit():
        raise DataError(f"{path}: not a .pts point cloud: its first line must be the point count, got "
                        f"{first.strip()[:60].decode('ascii', 'replace')!r}")
    return int(words[0]), lines


def pts_header(path: Path) -> None:
    """A DataError unless a .pts file starts with its point count and holds at least that many lines after it (Open3D
    fills the points it does not find with uninitialised memory)."""
    with path.open("rb") as fh:
        n, _ = _pts_count(fh, path)
        lines, carry = 0, b""
        while lines < n:
            chunk = fh.read(1 << 20)
            if not chunk:
                lines += 1 if carry.strip() else 0
                break
            parts = (carry + chunk).split(b"\n")
            carry = parts.pop()
            lines += sum(1 for part in parts if part.strip())
    if lines < n:
        raise DataError(f"{path}: truncated .pts point cloud: its first line declares {n} points, {lines} line(s) "
                        f"follow")


def off_header(path: Path) -> None:
    """A DataError when an OFF header's vertex and face counts need more bytes than the file holds (Open3D reserves
    them first)."""
    with path.open("rb") as fh:
        first = fh.readline(4096)
        words = first.split()
        if not words or not words[0].endswith(b"OFF"):
            return  # not an OFF header: Open3D's to refuse
        counts = words[1:]
        while not counts:
            line = fh.readline(4096)
            if not line:
                return
            if not line.strip().startswith(b"#"):
                counts = line.split()
        body = path.stat().st_size - fh.tell()
    if len(counts) < 2 or not all(c.isdigit() for c in counts[:2]):
        raise DataError(f"{path}: malformed OFF header: expected the vertex and face counts, got "
                        f"{b' '.join(counts).decode('ascii', 'replace')[:60]!r}")
    n_v, n_f = int(counts[0]), int(counts[1])
    need = 6 * n_v + 8 * n_f  # "x y z" and "3 a b c", one character and one separator per value
    if need > body + 1:
        raise DataError(f"{path}: truncated or malformed OFF: its header declares {n_v} vertices and {n_f} faces, at "
                        f"least {need} bytes, but {max(body, 0)} bytes follow the header")


def stl_header(path: Path) -> None:
    """A DataError when a binary STL's triangle count needs more bytes than the file holds (50 per triangle)."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(84)
    n = int.from_bytes(head[80:84], "little") if len(head) == 84 else -1
    if head[:5].lower() == b"solid" and 84 + 50 * n != size:
        return  # an ASCII STL: no count (a binary one may start with 'solid' too, and then its size matches)
    if n < 0:
        raise DataError(f"{path}: truncated STL: {len(head)} bytes, a binary STL's header alone is 84")
    if 84 + 50 * n > size:
        raise DataError(f"{path}: truncated or malformed STL: its header declares {n} triangles, {84 + 50 * n} bytes, "
                        f"but the file holds {size}")


#: The header check of each suffix.
_CHECKS = {".ply": ply_header, ".pcd": pcd_header, ".pts": pts_header, ".off": off_header, ".stl": stl_header}


def check_header(path: str | Path) -> None:
    """Refuse (DataError) a mesh or point file whose header declares more elements than its bytes can hold, before
    any reader allocates them; a file of another suffix, or without such a header, passes."""
    path = Path(path)
    kind = special_kind(path)
    if kind is not None:  # its header would be read here, and Open3D would open it again: a FIFO blocked for ever
        raise DataError(f"{path}: is {kind}, not a regular file; meshes and point clouds are read from files")
    check = _CHECKS.get(path.suffix.lower())
    if check is None:
        return
    try:
        check(path)
    except OSError as err:
        raise DataError(f"{path}: cannot read the file ({err.__class__.__name__})") from None


#: Text point formats depthkit parses itself (Open3D skips a line it cannot parse, silently, and fills a .pts row it
#: cannot parse with NaN or leftovers): the numbers each row must start with.
TEXT_POINT_COLUMNS = {".xyz": (3, "x y z"), ".xyzn": (6, "x y z nx ny nz"), ".xyzrgb": (6, "x y z r g b"),
                      ".pts": (3, "x y z [intensity] [r g b]")}
_COMMENTS = (b"#", b"//")  # a comment line (CloudCompare writes a '//X Y Z' header)
_CHUNK = 1 << 22  # bytes of lines parsed at once


def _numbers(line: bytes) -> list[float] | None:
    try:
        return [float(w) for w in line.split()]
    except ValueError:
        return None


def _scan_rows(path: Path, lines: list[bytes], lineno: int, suffix: str, rows: int,
               declared: int | None) -> tuple[np.ndarray, int | None, int]:
    """(the rows of `lines` as N×3, the points declared after them, the scans they start): line by line, the slow
    path of a chunk numpy could not parse: a DataError names its first malformed line (`lineno` lines came before
    it); a .pts count where the scans before it end starts a further scan."""
    need, layout = TEXT_POINT_COLUMNS[suffix]
    kept: list[list[float]] = []
    scans = 0
    for k, line in enumerate(lines):
        text = line
        for mark in _COMMENTS:  # as numpy does: a comment runs to the end of its line
            text = text.split(mark, 1)[0]
        text = text.strip()
        if not text:
            continue
        vals = _numbers(text)
        if vals is not None and len(vals) >= need:
            kept.append(vals[:3])
            continue
        where = f"{path}: line {lineno + k + 1}"
        detail = text[:60].decode("ascii", "replace")
        if suffix == ".pts" and declared is not None and text.isdigit():
            if rows + len(kept) == declared:
                declared += int(text)
                scans += 1
                continue
            if rows + len(kept) < declared:
                raise DataError(f"{where}: a point count ({detail}) where the scan before it still lacks "
                                f"{declared - rows - len(kept)} of its points")
        raise DataError(f"{where}: expected {need} numbers ({layout}), got {detail!r}")
    return np.asarray(kept, np.float64).reshape(-1, 3), declared, scans


def read_text_points(path: str | Path) -> np.ndarray:
    """N×3 float64 points (the first three numbers of each row) of an .xyz, .xyzn, .xyzrgb or .pts file.

    Blank lines and lines starting with '#' or '//' are skipped; every other line must start with the format's
    numbers (`TEXT_POINT_COLUMNS`; more columns are ignored), else a DataError names the file, the line and what it
    holds. A .pts file starts with its point count (one number per scan: a file of several scans holds a count
    before each), and must hold exactly that many rows. NaN/infinite coordinates are returned as they are.
    """
    import warnings

    path = Path(path)
    suffix = path.suffix.lower()
    need = TEXT_POINT_COLUMNS[suffix][0]
    pts = suffix == ".pts"
    block: np.ndarray | None
    blocks: list[np.ndarray] = []
    rows = 0
    declared: int | None = None  # .pts: the points its counts declare so far
    lineno = 0
    scans = 1
    with path.open("rb") as fh:
        if pts:
            declared, lineno = _pts_count(fh, path)
        while True:
            lines = fh.readlines(_CHUNK)
            if not lines:
                break
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # an empty chunk (comments only)
                    block = np.loadtxt(lines, dtype=np.float64, comments=("#", "//"), usecols=range(3), ndmin=2,
                                       encoding="latin1")
                if need > 3 and len(block):  # the columns after x y z must be there too, and numbers
                    np.loadtxt(lines, dtype=np.float64, comments=("#", "//"), usecols=range(3, need), ndmin=2,
                               encoding="latin1")
            except ValueError:  # find the line, and (.pts) the count of a further scan
                block = None
            if block is None:
                block, declared, more = _scan_rows(path, lines, lineno, suffix, rows, declared)
                scans += more
            blocks.append(block)
            rows += len(block)
            lineno += len(lines)
            if declared is not None and rows > declared:
                break
    if declared is not None and rows != declared:
        counts = "its first line declares" if scans == 1 else f"the counts of its {scans} scans declare"
        raise DataError(f"{path}: {'truncated' if rows < declared else 'malformed'} .pts point cloud: {counts} "
                        f"{declared} points, {'more' if rows > declared else rows} row(s) follow")
    return np.concatenate(blocks) if blocks else np.zeros((0, 3))


#: numpy kinds of the PLY scalar types (`PLY_TYPE_BYTES`).
_PLY_KINDS = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2", "ushort": "u2",
              "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4", "float": "f4",
              "float32": "f4", "double": "f8", "float64": "f8"}
#: Vertex properties Open3D's PLY reader fills by index, moving to the next vertex on the third (z, nz).
_OPEN3D_TRIPLES = (("x", "y", "z"), ("nx", "ny", "nz"))


def _ply_layout(path: Path) -> tuple[list[bytes], list[tuple[str, int, list[tuple[str, str]]]], str, int] | None:
    """(header lines, elements, format, offset of the body) of PLY `path`; None without an `end_header` line.

    Each element is (name, count, [(kind, name)]): kind a numpy type code of `_PLY_KINDS`, "list", or "?"."""
    head: list[bytes] = []
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    fmt = ""
    with path.open("rb") as fh:
        for _ in range(100_000):
            line = fh.readline(4096)
            if not line:
                return None
            head.append(line)
            if line.strip() == b"end_header":
                return head, elements, fmt, fh.tell()
            words = line.decode("ascii", "replace").split()
            if len(words) >= 2 and words[0] == "format":
                fmt = words[1]
            elif len(words) == 3 and words[0] == "element" and words[2].isdigit():
                elements.append((words[1], int(words[2]), []))
            elif len(words) >= 3 and words[0] == "property" and elements:
                elements[-1][2].append(("list" if words[1] == "list" else _PLY_KINDS.get(words[1], "?"), words[-1]))
    return None


def read_ply_xyz_in_any_order(path: Path) -> np.ndarray | None:
    """N×3 float64 x, y, z of a PLY whose vertex properties Open3D cannot read in their order, else None.

    Open3D's reader moves to the next vertex when it has read `z` (or `nz`): with `z` before `x` or `y` (a file
    written `z x y`, or normals `nz ny nx`) it filled each vertex from two and stopped at the last one ("RPly:
    Aborted by user"), refusing a valid file. Such a file is read here, when no element before its vertices and
    none of their properties is a list (the header's counts were checked by `ply_header`); None otherwise too."""
    layout = _ply_layout(path)
    if layout is None:
        return None
    _, elements, fmt, start = layout
    names = [n for e in elements if e[0] == "vertex" for _, n in e[2]]
    if not all(p in names for p in "xyz") or not any(
            t[2] in names and names.index(t[2]) < max(names.index(p) for p in t[:2] if p in names)
            for t in _OPEN3D_TRIPLES if any(p in names for p in t[:2])):
        return None
    before = elements[:[e[0] for e in elements].index("vertex") + 1]
    if any(kind in ("list", "?") for _, _, props in before for kind, _ in props):
        return None
    count, props = before[-1][1], before[-1][2]
    if fmt == "ascii":
        skip = sum(n for _, n, _ in before[:-1])
        with path.open("rb") as fh:
            fh.seek(start)
            rows = [line.split() for line in fh if line.strip()][skip:skip + count]
        try:
            table = np.array(rows, dtype=np.float64).reshape(count, len(props))
        except ValueError:
            return None  # a value that is no number, or rows of another length: Open3D's (or the row check's) to say
        cols = [table[:, names.index(p)] for p in "xyz"]
    elif fmt in ("binary_little_endian", "binary_big_endian"):
        order = "<" if fmt == "binary_little_endian" else ">"
        offset = start + sum(n * sum(int(k[1]) for k, _ in p) for _, n, p in before[:-1])
        dtype = np.dtype([(f"p{i}", order + kind) for i, (kind, _) in enumerate(props)])
        records = np.fromfile(path, dtype=dtype, count=count, offset=offset)
        if len(records) != count:
            return None
        cols = [records[f"p{names.index(p)}"].astype(np.float64) for p in "xyz"]
    else:
        return None
    return np.stack(cols, axis=1)


def _open3d_order(names: list[str]) -> list[int] | None:
    """The indices of vertex properties `names` in an order Open3D reads (each of x y z, nx ny nz in that order, in
    the places the triple held); None when the order is already one Open3D reads."""
    order = list(range(len(names)))
    for triple in _OPEN3D_TRIPLES:
        slots = sorted(names.index(p) for p in triple if p in names)
        members = [names.index(p) for p in triple if p in names]
        for slot, member in zip(slots, members, strict=True):
            order[slot] = member
    return None if order == list(range(len(names))) else order


def ply_in_open3d_order(path: Path) -> bytes | None:
    """The bytes of PLY `path` with its vertex properties put in the order Open3D's reader takes, else None.

    A mesh (or point cloud) PLY whose vertices are written `z x y` (or normals `nz ny nx`) is valid, but Open3D moves
    to the next vertex at `z` and fails ("RPly: Aborted by user"); see `read_ply_xyz_in_any_order`. The vertex
    records are rewritten with the same values in x, y, z order; the faces and every other element are kept as
    they are. None too when no element before the vertices, and no vertex property, is a list (then the vertex
    records are no fixed layout) or the file is shorter than its header says."""
    layout = _ply_layout(path)
    if layout is None:
        return None
    head, elements, fmt, start = layout
    kinds = [e[0] for e in elements]
    if "vertex" not in kinds:
        return None
    before = elements[:kinds.index("vertex") + 1]
    count, props = before[-1][1], before[-1][2]
    names = [n for _, n in props]
    order = _open3d_order(names) if all(p in names for p in "xyz") else None
    if order is None or any(kind in ("list", "?") for _, _, ps in before for kind, _ in ps):
        return None
    # the header: the vertex element's property lines in the new order
    lines = [i for i, ln in enumerate(head) if ln.split()[:1] == [b"element"]]
    first = lines[kinds.index("vertex")] + 1
    prop_lines = head[first:first + len(props)]
    head[first:first + len(props)] = [prop_lines[i] for i in order]
    data = path.read_bytes()[start:]
    if fmt == "ascii":
        rows = data.split(b"\n")
        skip = sum(n for _, n, _ in before[:-1])
        body = [i for i, row in enumerate(rows) if row.strip()]
        if len(body) < skip + count:
            return None
        for i in body[skip:skip + count]:
            values = rows[i].split()
            if len(values) != len(props):
                return None
            rows[i] = b" ".join(values[j] for j in order)
        return b"".join(head) + b"\n".join(rows)
    if fmt not in ("binary_little_endian", "binary_big_endian"):
        return None
    endian = "<" if fmt == "binary_little_endian" else ">"
    offset = sum(n * sum(int(k[1]) for k, _ in p) for _, n, p in before[:-1])
    dtype = np.dtype([(f"p{i}", endian + kind) for i, (kind, _) in enumerate(props)])
    if len(data) < offset + count * dtype.itemsize:
        return None
    records = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
    moved = np.empty(count, np.dtype([(f"p{j}", endian + props[j][0]) for j in order]))
    for j in order:
        moved[f"p{j}"] = records[f"p{j}"]
    end = offset + count * dtype.itemsize
    return b"".join(head) + data[:offset] + moved.tobytes() + data[end:]


def check_face_sizes(path: Path) -> None:
    """A DataError naming the first face of PLY mesh `path` that lists fewer than 3 vertices, before Open3D reads it:
    a face of 0 vertices crashed its reader (SIGSEGV, `depthkit view` ended with no message) and one of 1 or 2 came
    back as a triangle of repeated or made-up vertices. Read for a face element after fixed-size elements, its
    vertex list first (the usual layout); others are passed on as they are."""
    layout = _ply_layout(path)
    if layout is None:
        return
    head, elements, fmt, start = layout
    names = [e[0] for e in elements]
    if "face" not in names:
        return
    at = names.index("face")
    before, (_, faces, props) = elements[:at], elements[at]
    if not props or props[0][0] != "list" or any(k in ("list", "?") for _, _, p in before for k, _ in p) \
            or any(k in ("list", "?") for k, _ in props[1:]):
        return
    counts = _face_counts(path, head, fmt, start, before, faces, props)
    short = np.zeros(0, np.int64) if counts is None else np.flatnonzero(counts < 3)
    if counts is not None and short.size:
        k = int(short[0])
        raise DataError(f"{path}: face {k} lists {int(counts[k])} vertex(es), a face needs at least 3 (a corrupt PLY)")


def _face_counts(path: Path, head: list[bytes], fmt: str, start: int, before: list, faces: int,
                 props: list[tuple[str, str]]) -> np.ndarray | None:
    """The vertex count of each face (see `check_face_sizes`), None for a layout it does not read."""
    if fmt == "ascii":
        skip = sum(n for _, n, _ in before)
        counts = []
        with path.open("rb") as fh:
            fh.seek(start)
            for line in fh:
                if not line.strip():
                    continue
                if skip:
                    skip -= 1
                    continue
                word = line.split()[0]
                counts.append(int(word) if word.isdigit() else 3)  # not a count: Open3D's to refuse
                if len(counts) == faces:
                    break
        return np.array(counts, np.int64)
    if fmt not in ("binary_little_endian", "binary_big_endian"):
        return None
    words = next(ln.split() for ln in reversed(head) if ln.split()[:2] == [b"property", b"list"])
    kinds = [_PLY_KINDS.get(w.decode("ascii", "replace")) for w in words[2:4]]
    if None in kinds:
        return None
    order = "<" if fmt == "binary_little_endian" else ">"
    count_t, index_t = np.dtype(order + str(kinds[0])), np.dtype(order + str(kinds[1]))
    rest = sum(np.dtype(k).itemsize for k, _ in props[1:])
    offset = start + sum(n * sum(np.dtype(k).itemsize for k, _ in p) for _, n, p in before)
    data = np.fromfile(path, dtype=np.uint8, offset=offset)
    tri = count_t.itemsize + 3 * index_t.itemsize + rest  # every face a triangle: one vectorised look
    if data.size >= faces * tri:
        counts = data[:faces * tri].reshape(faces, tri)[:, :count_t.itemsize].copy().view(count_t).ravel()
        if np.all(counts == 3):
            return counts.astype(np.int64)
    found, pos = [], 0
    for _ in range(faces):
        if pos + count_t.itemsize > data.size:
            break  # cut short: the size check, or Open3D, says so
        c = int(data[pos:pos + count_t.itemsize].view(count_t)[0])
        found.append(c)
        if c < 3:
            break
        pos += count_t.itemsize + c * index_t.itemsize + rest
    return np.array(found, np.int64)
