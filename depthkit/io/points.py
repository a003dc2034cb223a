"""Sparse depth input: a depth image, or a CSV/JSON list of (u, v, depth) points as SLAM emits."""
from __future__ import annotations

import csv
import io
import json
import logging
import re
from pathlib import Path

import numpy as np

from depthkit.arrays import metres_float32
from depthkit.errors import DataError
from depthkit.io.images import check_depth_range, is_numpy_file, read_depth

#: `points_to_sparse` refuses this many points or more that all lie within u, v = 0..1 (normalised coordinates).
NORMALISED_MIN_POINTS = 8


def points_to_sparse(points: np.ndarray, shape: tuple[int, int], source: str = "sparse",
                     stats: dict | None = None, warn: bool = True) -> np.ndarray:
    """H×W float32 map from N×3 (u, v, depth metres); u, v are rounded to the nearest pixel.

    The image spans -0.5..W-0.5 and -0.5..H-0.5 (pixel centres are integers), borders included.

    Points outside the image or with depth ≤ 0 are errors. Points that round to
    one pixel are averaged; `stats["duplicates"]` (when given) receives how many
    points were merged into another, and (with `warn`) a warning is logged.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    h, w = shape
    if pts.shape[0] == 0:
        raise DataError(f"{source}: no sparse points")
    if not np.all(np.isfinite(pts)):
        i = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise DataError(f"{source}: point {i + 1} holds NaN or infinite values")
    # pixel centres are integers, so the image spans -0.5..W-0.5: a point on either border is inside. A point
    # half-way between two pixels goes to the higher one: rint's half-to-even sent 10.5, 11.5, 12.5, 13.5 (a row of
    # samples written at pixel centres + 0.5) to pixels 10, 12, 12, 14, merging two and leaving 11 and 13 empty
    uf, vf = np.clip(np.floor(pts[:, 0] + 0.5), 0, w - 1), np.clip(np.floor(pts[:, 1] + 0.5), 0, h - 1)
    d = pts[:, 2]
    outside = (pts[:, 0] < -0.5) | (pts[:, 0] > w - 0.5) | (pts[:, 1] < -0.5) | (pts[:, 1] > h - 0.5)
    if outside.any():
        i = int(np.flatnonzero(outside)[0])
        raise DataError(f"{source}: point {i + 1} at (u={pts[i, 0]:g}, v={pts[i, 1]:g}) lies outside the {w}x{h} image")
    if warn and pts.shape[0] >= NORMALISED_MIN_POINTS and max(h, w) > 2 and np.all(np.abs(pts[:, :2] - 0.5) <= 0.5):
        # was taken: every point averaged into the 4 top-left pixels, with a warning about duplicates only
        raise DataError(f"{source}: all {pts.shape[0]} points lie within u, v = 0..1, normalised image coordinates? "
                        f"a point list holds pixels (u = x × {w}, v = y × {h}; pixel centres are whole numbers)")
    u, v = uf.astype(np.int64), vf.astype(np.int64)
    if np.any(d <= 0):
        i = int(np.flatnonzero(d <= 0)[0])
        raise DataError(f"{source}: point {i + 1} has depth {d[i]:g}; depths must be positive metres")
    metres_float32(d, source)  # a depth float32 cannot hold: not inf or 0 in the map
    flat = v * w + u
    uniq, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    out = np.zeros((h, w), dtype=np.float32)
    if uniq.size == flat.size:
        out[v, u] = d
    else:
        sums = np.bincount(inverse, weights=d, minlength=uniq.size)
        out.flat[uniq] = (sums / counts).astype(np.float32)
        merged = int(flat.size - uniq.size)
        # the widest disagreement on one pixel: a mean of 1 m and 3.9 m is a depth neither point had
        lo = np.full(uniq.size, np.inf)
        hi = np.zeros(uniq.size)
        np.minimum.at(lo, inverse, d)
        np.maximum.at(hi, inverse, d)
        worst = int(np.argmax(hi / lo))
        spread = (f"; the widest, {lo[worst]:.4g} .. {hi[worst]:.4g} m at (u={int(uniq[worst] % w)}, "
                  f"v={int(uniq[worst] // w)}), became {sums[worst] / counts[worst]:.4g} m"
                  if hi[worst] > lo[worst] * 1.05 else "")
        logging.getLogger("depthkit").log(logging.WARNING if warn else logging.INFO,
            "%s: %d point(s) fell on a pixel another point already had; averaged (%d pixels hold samples)%s",
            source, merged, uniq.size, spread)
    if stats is not None:
        stats["duplicates"] = int(flat.size - uniq.size)
    return out


def read_points(path: str | Path) -> np.ndarray:
    """N×3 float64 (u, v, depth) from CSV (header `u,v,depth` optional) or JSON.

    JSON may be a list of [u, v, depth] triples, a list of {"u","v","depth"} objects,
    or {"points": ...} holding either.
    """
    from depthkit.io.text import read_text

    path = Path(path)
    text = read_text(path, "sparse point")
    if path.suffix.lower() == ".json" or text.lstrip()[:1] in ("[", "{"):  # a JSON list named .txt is JSON
        from depthkit.io.configfile import unique_keys

        try:  # a key given twice ({"u": 1, "u": 40, ...}) was read as its last value, silently
            data = json.loads(text, object_pairs_hook=unique_keys(str(path), DataError))
        except json.JSONDecodeError as err:
            raise DataError(f"{path}: not valid JSON ({err.msg} at line {err.lineno})") from None
        except ValueError:  # an integer of more than sys.get_int_max_str_digits() (4300) digits
            raise DataError(f"{path}: holds a number too long to read (over 4300 digits)") from None
        except RecursionError:
            raise DataError(f"{path}: JSON nested too deeply") from None
        unread: dict[str, None] = {}  # keys depthkit does not read, in the order met ({"units": "mm"} was ignored)
        if isinstance(data, dict):
            unread.update(dict.fromkeys(f"'{k}'" for k in data if k != "points"))
            data = data.get("points")
        if not isinstance(data, list):
            raise DataError(f"{path}: expected a list of [u, v, depth] points (or {{\"points\": [...]}})")
        rows = []
        for i, item in enumerate(data, start=1):
            if isinstance(item, dict):
                missing = [k for k in ("u", "v") if k not in item]
                missing += [] if "depth" in item or "z" in item else ["depth"]
                if missing:
                    raise DataError(f"{path}: point {i} needs keys u, v, depth (or z); it has no {', '.join(missing)}")
                if "depth" in item and "z" in item:
                    raise DataError(f"{path}: point {i} has both 'depth' and 'z'; give one of them")
                unread.update(dict.fromkeys(f"'{k}' of a point" for k in item if k not in ("u", "v", "depth", "z")))
                item = [item["u"], item["v"], item["depth"] if "depth" in item else item["z"]]
            if not isinstance(item, (list, tuple)) or len(item) != 3 or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) for x in item):
                raise DataError(f"{path}: point {i} must be three numbers [u, v, depth], got {item!r}")
            try:
                rows.append([float(x) for x in item])
            except OverflowError:
                raise DataError(f"{path}: point {i} holds a number too large for a depth or pixel") from None
        if unread:
            keys = list(unread)
            logging.getLogger("depthkit").warning(
                "%s: ignoring the key%s %s%s: a point list is read from u, v and depth (or z) alone, depths in "
                "metres", path, "s" if len(keys) > 1 else "", ", ".join(keys[:5]),
                f" and {len(keys) - 5} more" if len(keys) > 5 else "")
        return np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    fast = _plain_rows(text) if len(text) > FAST_CSV_BYTES else None
    if fast is not None:
        return fast
    rows = []
    header_allowed = True
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            row = next(csv.reader([line]))
        except csv.Error as err:
            raise DataError(f"{path}: line {lineno} is not CSV ({err})") from None
        cells = [c.strip() for c in row]
        while cells and cells[-1] == "":  # a trailing comma
            cells.pop()
        if header_allowed and cells[:1] == [""] and [c.lower() for c in cells[1:4]] in _HEADERS:
            raise DataError(f"{path}: line {lineno}: the header's first column has no name, a pandas index (write "
                            f"the file with to_csv(index=False)); a point list holds three columns, u,v,depth, got "
                            f"{line.strip()[:80]!r}")
        if "" in cells:
            raise DataError(f"{path}: line {lineno} has an empty cell; it must hold three numbers u,v,depth, "
                            f"got {line.strip()[:80]!r}")
        if header_allowed and cells and not _is_number(cells[0]):
            if len(cells) == 1 and (separator := _other_separator(cells[0], header=True)):
                raise DataError(f"{path}: header must be u,v,depth, got {cells[0]!r}: its names are separated by "
                                f"{separator}, and a point list is comma-separated")
            if len(cells) == 1 and (separator := _other_separator(cells[0])):
                # '1;2;3' was "header must be u,v,depth, got '1;2;3'": a row of numbers, not a header
                raise DataError(f"{path}: line {lineno} holds numbers separated by {separator}, not commas; a point "
                                f"list is comma-separated: u,v,depth (got {line.strip()[:80]!r})")
            names = [c.lower() for c in cells]
            if names[:3] not in _HEADERS:
                raise DataError(f"{path}: header must be u,v,depth, got {','.join(cells)!r}")
            if len(names) > 3:  # taken, and then every row of its columns refused as "must hold three numbers"
                raise DataError(f"{path}: line {lineno}: the header names {len(names)} columns, "
                                f"{','.join(cells)!r}; a point list holds three, u,v,depth: drop "
                                f"{', '.join(repr(c) for c in cells[3:])}")
            header_allowed = False
            continue
        header_allowed = False
        if len(cells) != 3 or not all(_is_number(c) for c in cells):
            raise DataError(f"{path}: line {lineno} must hold three numbers u,v,depth, got {line.strip()[:80]!r}")
        rows.append([float(c) for c in cells])
    return np.asarray(rows, dtype=np.float64).reshape(-1, 3)


def _other_separator(cell: str, header: bool = False) -> str | None:
    """How the numbers of `cell` (one CSV cell) are separated when it is a row of numbers written with semicolons,
    tabs or spaces in place of commas ('semicolons', 'tabs', 'spaces'), else None. `header`: whether `cell` is a
    point list's header so written (`u v depth`) instead.

    >>> _other_separator("1;2;3"), _other_separator("1\\t2\\t3"), _other_separator("1 2 3"), _other_separator("u v")
    ('semicolons', 'tabs', 'spaces', None)
    >>> _other_separator("u v depth", header=True), _other_separator("U;V;Z", header=True)
    ('spaces', 'semicolons')
    """
    for char, name in ((";", "semicolons"), ("\t", "tabs"), (" ", "spaces")):
        parts = [c for c in cell.split(char) if c.strip()] if char == " " else [c.strip() for c in cell.split(char)]
        if header and [c.strip().lower() for c in parts] in _HEADERS:
            return name
        if not header and len(parts) > 1 and all(_is_number(c.strip()) for c in parts):
            return name
    return None


def _is_number(text: str) -> bool:
    """Whether `text` is a decimal number as a CSV writer spells it (Python's '1_000' is not one)."""
    if "_" in text:
        return False
    try:
        float(text)
        return True
    except ValueError:
        return False


#: A CSV point list longer than this (characters) is parsed by numpy when it is plain numbers (`_plain_rows`).
FAST_CSV_BYTES = 1 << 18
#: The characters a CSV of plain decimal numbers is made of.
_PLAIN_NUMBERS = re.compile(r"[0-9eE+\-.,\s]*")
_HEADERS = (["u", "v", "depth"], ["u", "v", "z"], ["x", "y", "depth"])


def _plain_rows(text: str) -> np.ndarray | None:
    """N×3 float64 of a long CSV made only of an optional valid header and rows of three plain numbers.

    None for anything else (comments, quotes, NaN, a malformed line, …): the line-by-line reader then
    parses it and names the line that is wrong. Ten million rows take seconds here, not a minute.
    """
    start = 0
    while start < len(text):  # skip blank lines before the header or first row
        end = text.find("\n", start)
        end = len(text) if end < 0 else end
        if text[start:end].strip():
            break
        start = end + 1
    first = text[start:end]
    cells = [c.strip().lower() for c in first.split(",")]
    if not _is_number(cells[0]):
        if cells not in _HEADERS:
            return None
        start = end + 1
    body = text[start:]
    if not body.strip() or _PLAIN_NUMBERS.fullmatch(body) is None:
        return None
    try:
        rows = np.loadtxt(io.StringIO(body), delimiter=",", dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        return None
    return rows if rows.ndim == 2 and rows.shape[1] == 3 else None


def read_sparse(path: str | Path, shape: tuple[int, int], scale: float | str | None = None,
                max_depth: float | None = None, stats: dict | None = None,
                points: list | None = None) -> np.ndarray:
    """Sparse depth (H×W float32 metres) from a depth PNG/.npy or a CSV/JSON point list.

    `max_depth` (metres): a deeper sample is an error naming it (a wrong scale, usually). With a
    `points` list, a point list's N×3 (u, v, depth) as read (sub-pixel u, v, checked) is appended to it,
    for a caller that moves the samples before rounding them (lens undistortion).
    """
    path = Path(path)
    if is_point_list(path):
        pts = read_points(path)
        sparse = points_to_sparse(pts, shape, source=str(path), stats=stats)
        if points is not None:
            points.append(pts)
        check_depth_range(sparse, str(path), max_depth, "point depths are metres",
                          lambda deepest: "no --sparse-scale applies to a point list: write its depths in metres "
                                          "(divide millimetres by 1000), or raise --max-depth")
    else:
        def same_size(found: tuple[int, int]) -> None:  # read_depth checks the header, then the array
            if tuple(found) != tuple(shape):
                # an N×3 array of points was "size 3xN does not match": say how a point list is read
                points_hint = (f"; an N×3 .npy of (u, v, depth) points is no depth map: write the points as CSV "
                               f"(u,v,depth) or the {shape[1]}x{shape[0]} map of metres as .npy"
                               if found[1] == 3 and is_numpy_file(path) else "")
                raise DataError(f"{path}: sparse depth size {found[1]}x{found[0]} does not match the RGB "
                                f"image {shape[1]}x{shape[0]}{points_hint}")

        sparse = read_depth(path, scale, what="sparse depth", max_depth=max_depth, scale_flag="--sparse-scale",
                            check_size=same_size)
    if not np.any(sparse > 0):
        raise DataError(f"{path}: holds no sparse depth samples (every value is 0)")
    return sparse


#: The names of a point list's files (`is_point_list`).
POINT_SUFFIXES = (".csv", ".json", ".txt")


def is_point_list(path: str | Path) -> bool:
    """Whether a sparse input file is a CSV/JSON point list, by its bytes first: a .npy or an image named .csv is
    read as what it is, and a text file of another name (`points.xyz`, none) as a point list; else by its name."""
    import codecs

    from depthkit.io.images import NPY_MAGIC, ZIP_MAGIC, file_head, looks_like_image

    path = Path(path)
    head = file_head(path, 512)
    if head.startswith((NPY_MAGIC, ZIP_MAGIC)) or looks_like_image(head):
        return False
    if path.suffix.lower() in POINT_SUFFIXES or not head or b"\x00" in head:
        return path.suffix.lower() in POINT_SUFFIXES
    try:  # the first bytes as UTF-8 text (a character cut at the end is no error)
        codecs.getincrementaldecoder("utf-8")().decode(head, final=False)
    except UnicodeDecodeError:
        return False
    return True


def sparse_to_points(sparse: np.ndarray) -> np.ndarray:
    """N×3 (u, v, depth) of the non-zero pixels of a sparse map, row-major order."""
    v, u = np.nonzero(sparse > 0)
    return np.stack([u, v, sparse[v, u]], axis=1).astype(np.float64)


def write_points_csv(path: str | Path, sparse: np.ndarray) -> Path:
    from depthkit.io.atomic import write_text_atomic

    pts = sparse_to_points(sparse)
    lines = ["u,v,depth"] + [f"{int(u)},{int(v)},{d:.4f}" for u, v, d in pts]
    return write_text_atomic(path, "\n".join(lines) + "\n")
