"""Helpers the folder readers share: intrinsics.json, frames.csv, listing and matching files by stem."""
from __future__ import annotations

import csv
import json
import logging
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.camera_keys import warn_unknown_keys
from depthkit.errors import DataError
from depthkit.io.configfile import brief
from depthkit.io.images import is_float_npy

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def read_meta(root: Path, required: bool = True) -> dict[str, Any]:
    """The parsed `intrinsics.json` of a dataset folder ({} when absent and not required)."""
    from depthkit.io.paths import present

    path = root / "intrinsics.json"
    if not present(path, "the dataset's camera intrinsics as a JSON file"):
        if required:
            raise DataError(f"{root}: intrinsics.json not found (expected fx, fy, cx, cy, width, height, optional "
                            "depth_scale)")
        return {}
    meta = read_json_object(path, "intrinsics", "fx, fy, cx, cy, width, height")
    warn_unknown_keys(meta, str(path))  # once, here: the per-frame readers pass warn_unknown=False
    return meta


def read_json_object(path: Path, what: str, expected: str) -> dict[str, Any]:
    """A JSON object from `path`; one-line DataErrors naming the file for unreadable, invalid or non-object JSON.

    Read as every text input is (`depthkit.io.text.read_text`: a BOM dropped, a named pipe or device refused, not
    waited on); JSON nested too deeply to parse was an internal error (RecursionError)."""
    from depthkit.io.text import read_text

    text = read_text(path, what)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise DataError(f"{path}: not valid JSON ({err.msg} at line {err.lineno})") from None
    except ValueError:  # an integer of more than sys.get_int_max_str_digits() (4300) digits
        raise DataError(f"{path}: holds a number too long to read (over 4300 digits)") from None
    except RecursionError:
        raise DataError(f"{path}: JSON nested too deeply") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected a JSON object with {expected}")
    return data


def depth_scale(meta: dict[str, Any], root: Path, default: float | None = None, source: Path | None = None) -> float:
    """`depth_scale` of a dataset's intrinsics file (stored value / scale = metres).

    Without the key, `default` is used when the format defines one (KITTI: 256);
    otherwise it is a DataError naming the file and the key: a PNG's unit cannot
    be guessed (a TUM copy read as millimetres is 5x off).
    """
    path = source or root / "intrinsics.json"
    if "depth_scale" not in meta:
        if default is None:
            raise DataError(f"{path}: no 'depth_scale' key (stored value / depth_scale = metres: "
                            "1000 for millimetres, 5000 for TUM, 256 for KITTI)")
        return float(default)
    scale = meta["depth_scale"]
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (math.isfinite(scale) and scale > 0):
        raise DataError(f"{path}: depth_scale must be a positive number, got {scale!r}")  # inf: JSON's 1e400
    return float(scale)


def has_intrinsics(data: dict[str, Any]) -> bool:
    """Whether `data` holds a camera in one of the forms `Intrinsics.from_dict` reads."""
    return (all(k in data for k in ("fx", "fy", "cx", "cy")) or any(k in data for k in ("intrinsic_matrix", "K",
            "camera_matrix")) or isinstance(data.get("intrinsic"), dict))


def frame_intrinsics(meta: dict[str, Any], name: str, root: Path) -> tuple[Intrinsics, bool]:
    """Intrinsics of frame `name`: `frames[name]` when present, else the top-level values.

    Returns (intrinsics, per_frame) where per_frame tells whether a per-frame entry was used.
    """
    source = str(root / "intrinsics.json")
    frames = meta.get("frames")
    if isinstance(frames, dict) and name in frames:
        return Intrinsics.from_dict(frames[name], source=f"{source} frames.{name}", warn_unknown=False), True
    if not has_intrinsics(meta):
        raise DataError(f"{source}: no intrinsics for frame {name!r} (expected fx, fy, cx, cy, width, height, or "
                        f"frames.{name})")
    return Intrinsics.from_dict(meta, source=source, warn_unknown=False), False


def optional_intrinsics(meta: dict[str, Any], key: str, root: Path) -> Intrinsics | None:
    """An extra intrinsics block such as `ma_et_al_eval`, or None when absent (or null).

    Anything but a JSON object there is a DataError naming the key (a list or a number was ignored silently).
    """
    block = meta.get(key)
    if block is None:
        return None
    if not isinstance(block, dict):
        raise DataError(f"{root / 'intrinsics.json'}: '{key}' must be an object with fx, fy, cx, cy, width, height, "
                        f"got {brief(block)}")
    return Intrinsics.from_dict(block, source=f"{root / 'intrinsics.json'} {key}", warn_unknown=False)


def list_files(folder: Path, suffixes: tuple[str, ...] = IMAGE_SUFFIXES) -> dict[str, Path]:
    """{stem: path} of the files in `folder` with one of `suffixes` (case-insensitive), sorted by stem.

    An entry named like one of them that is no readable file (a symbolic link to a folder, a broken or looping
    link, a folder) is a DataError naming it: skipped, it left its frame "without a matching file" in the other
    folder, a message that blamed the file that was there.
    """
    from depthkit.io.paths import entry_problem

    found: dict[str, Path] = {}
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() in suffixes and not p.name.startswith(".") and not p.is_file():
            problem = entry_problem(p) or "is not a regular file"
            if p.is_symlink() and p.is_dir():
                problem = f"is a symbolic link to the folder {os.readlink(p)}, not a file"
            raise DataError(f"{p}: {problem}; expected a {'/'.join(s.lstrip('.') for s in suffixes)} file")
        if p.suffix.lower() in suffixes and not p.name.startswith("."):
            if p.stem in found:
                raise DataError(f"{p}: two files share the stem {p.stem!r} ({found[p.stem].name} and {p.name})")
            found[p.stem] = p
    return found


def near_name(stem: str, files: dict[str, Path]) -> str:
    """"; X differs from it only in case" (or "only in its Unicode normalisation", NFC / NFD) for a file of
    `files` whose stem is `stem` spelled otherwise, else ""."""
    from depthkit.io.namefold import Folding, fold_key

    for how, folding in (("in its Unicode normalisation (NFC / NFD)", Folding(normalisation=True)),
                         ("in case", Folding(case=True, normalisation=True))):
        match = next((p for s, p in files.items() if s != stem and fold_key(s, folding) == fold_key(stem, folding)),
                     None)
        if match is not None:
            return f"; {match} differs from it only {how}: name both files alike"
    return ""


def match_stems(rgb: dict[str, Path], depth: dict[str, Path], folder: Path,
                folders: tuple[Path, Path] | None = None) -> list[str]:
    """Stems present in both; a file in only one of them is a DataError naming the first such file.

    `folders` (the RGB and depth folders): the message names a file of the missing stem there that is not read
    (rgb/0000.tif beside depth/0000.png), which the message blamed on the file that was there."""
    only_rgb = sorted(set(rgb) - set(depth))
    only_depth = sorted(set(depth) - set(rgb))
    if only_rgb or only_depth:
        first = rgb[only_rgb[0]] if only_rgb else depth[only_depth[0]]
        n = len(only_rgb) + len(only_depth)
        other = "depth" if only_rgb else "RGB"
        near = near_name(first.stem, depth if only_rgb else rgb)
        if folders is not None and not near:
            near = _unread_name(first.stem, folders[0 if only_depth else 1])
        raise DataError(f"{first}: has no matching {other} file with the same name in {folder} ({n} unmatched "
                        f"file(s)){near}")
    if not rgb:
        raise DataError(f"{folder}: no images found in rgb/ (expected .png or .jpg files)")
    return sorted(rgb)


def _unread_name(stem: str, folder: Path) -> str:
    """"; X has that name, but is not a file of the kinds read there" for a file of `folder` named `stem`.* (a
    file list skipped it for its suffix), else ""."""
    try:
        match = next((p for p in sorted(folder.iterdir()) if p.stem == stem and p.is_file()), None)
    except OSError:
        return ""
    return f"; {match} has that name, but a {match.suffix or 'suffix-less'} file is not read there" if match else ""


def read_scenes(root: Path, frames: Iterable[str] | None = None) -> dict[str, str]:
    """{frame name: scene} from frames.csv's `frame` and `scene` columns ({} when absent).

    With `frames` (the names the folder holds), rows naming a frame that is not among them get one warning
    line with their count and the first one's line: a typo there would leave its frame without a scene,
    and out of a `--scene` selection, with no word.

    A UTF-8 byte-order mark, CRLF line ends, spaces around the cells and a tab- or
    semicolon-separated file (a header with tabs or semicolons and no comma, as spreadsheets in
    many locales write it) are read as the plain CSV they stand for, and so are the column names in
    any case (`Frame,Scene`); a frame given as an image file name (`0001.png`) is the frame of that
    stem. A frame listed twice with two different scenes, a row that is no CSV (a quote left open
    swallowed the rest of the file as one scene), a field over csv's size limit or a file that is
    not UTF-8 is a DataError naming the line.
    """
    from depthkit.io.paths import present

    path = root / "frames.csv"
    if not present(path, "the frame folder's frame-to-scene list as a text file"):
        return {}
    import io

    from depthkit.io.text import read_text

    text = read_text(path, "frame-to-scene list")  # not UTF-8: the line and the byte, as every text input
    from depthkit.io.text import refuse_nul

    refuse_nul(text, path, "'frame,scene' rows")  # csv keeps a NUL in the scene name, silently
    header = text.split("\n", 1)[0]
    delimiter = ","
    if "," not in header:
        delimiter = "\t" if "\t" in header else ";" if ";" in header else ","
    # strict: an unclosed quote was read to the end of the file, as one frame's scene
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter, strict=True)
    scenes: dict[str, str] = {}
    lines: dict[str, int] = {}
    start = 1  # the line the row being read starts on (a quoted cell may span lines)
    try:
        fields = [f.strip().lower() for f in next(reader, [])]  # "Frame,Scene" as a spreadsheet writes it
        if "frame" not in fields or "scene" not in fields:
            return {}
        i, j = fields.index("frame"), fields.index("scene")
        start = reader.line_num + 1
        for row in reader:
            start = reader.line_num + 1
            frame = row[i].strip() if i < len(row) else ""
            scene = row[j].strip() if j < len(row) else ""
            if Path(frame).suffix.lower() in IMAGE_SUFFIXES:  # "0001.png" names frame 0001
                frame = Path(frame).stem
            if frame and scene:
                if scenes.get(frame, scene) != scene:
                    raise DataError(f"{path}: line {reader.line_num}: frame {frame!r} is listed again with "
                                    f"another scene ({scenes[frame]!r}, then {scene!r}); list each frame once")
                scenes[frame] = scene
                lines.setdefault(frame, reader.line_num)
    except csv.Error as err:
        why = "a quote opened on it is never closed" if "end of data" in str(err) else str(err)
        raise DataError(f"{path}: line {start}: not a CSV row ({why}); expected 'frame,scene' rows") from None
    if frames is not None:
        names = set(frames)
        unknown = sorted(set(scenes) - names, key=lines.__getitem__)
        if unknown:
            near = near_frame(unknown[0], names)
            logging.getLogger("depthkit").warning(
                "%s: %d listed frame(s) are not frames of this folder and are ignored; the first, %r at line %d, "
                "matches no image by name%s", path, len(unknown), unknown[0], lines[unknown[0]], near)
    return scenes


def near_frame(name: str, frames: Iterable[str]) -> str:
    """" (the frame 'X' differs from it only in case or NFC / NFD spelling)" for such a frame of `frames`, else ""."""
    from depthkit.io.namefold import Folding, fold_key

    key = fold_key(name, Folding(case=True, normalisation=True))
    match = next((f for f in sorted(frames) if fold_key(f, Folding(case=True, normalisation=True)) == key), None)
    return f" (the frame {match!r} differs from it only in case or NFC / NFD spelling)" if match else ""


#: Deepest ground truth a dataset may hold (metres, as `depthkit run --max-depth`): beyond it the depth scale is wrong.
MAX_DATASET_DEPTH = 1000.0
#: A frame whose deepest depth is shallower (metres) has a wrong depth scale: no scene of a depth camera or LiDAR is
#: under a millimetre deep (a depth_scale of 1e9 read millimetre PNGs as micrometres, and was scored).
MIN_SCENE_DEPTH = 1e-3


def check_dataset_depth(depth: np.ndarray, path: Path, scale: float | None, scale_source: str,
                        how: str | None = None) -> np.ndarray:
    """`depth` (H×W metres) unless a value lies above `MAX_DATASET_DEPTH`, or every value is under `MIN_SCENE_DEPTH`
    (0 = none is not counted): then a DataError naming the file, the pixel and where the scale came from
    (`scale_source`; `scale` None for float metres, e.g. an .h5 file), or `how` the values became metres."""
    deepest = float(np.max(depth)) if depth.size else 0.0
    if not (deepest > MAX_DATASET_DEPTH or 0.0 < deepest < MIN_SCENE_DEPTH):
        return depth
    v, u = np.unravel_index(int(np.argmax(depth)), depth.shape)
    if how is None and scale and is_float_npy(path):  # read as metres whatever the depth_scale says
        how = "a float .npy is read as metres, the depth_scale does not apply to it; save metres, or integers"
    how = how or ((f"stored value / {scale:g}, the depth_scale of {scale_source}; the scale is wrong (1000 for "
                   "millimetres, 5000 for TUM, 256 for KITTI)") if scale else f"{scale_source} must hold metres")
    if deepest < MIN_SCENE_DEPTH:
        raise DataError(f"{path}: the deepest depth is {deepest:.3g} m, at pixel (u={u}, v={v}): no scene is under "
                        f"{MIN_SCENE_DEPTH * 1000:g} mm deep ({how})")
    raise DataError(f"{path}: depth {deepest:.6g} m at pixel (u={u}, v={v}) is above {MAX_DATASET_DEPTH:g} m ({how})")


def check_size(path: Path, shape: tuple[int, ...], k: Intrinsics, what: str, source: str | None = None) -> None:
    """DataError when an image of `shape` does not match the intrinsics' size; `source` names where the intrinsics
    came from (an --intrinsics file, a published calibration) when the dataset's own file is not the obvious one."""
    h, w = shape[:2]
    if (w, h) != (k.width, k.height):
        of = f" of {source}" if source else ""
        raise DataError(f"{path}: {what} is {w}x{h} but the intrinsics{of} are for {k.width}x{k.height}")


def header_check(path: Path, k: Intrinsics, what: str, source: str | None = None):
    """`check_size` of `path` as a reader's `check_size` callback: an image whose header states another size is
    refused before it is decoded (a huge one costs no memory)."""
    return lambda shape: check_size(path, shape, k, what, source)
