"""TUM RGB-D sequences in their native layout (Sturm et al., IROS 2012).

    rgb/<timestamp>.png      640×480 8-bit colour
    depth/<timestamp>.png    640×480 uint16, metres = value / 5000 (0 = invalid), registered to the colour camera
    rgb.txt, depth.txt       `timestamp filename` per line, `#` comments (the header names the sequence)
    groundtruth.txt          optional `timestamp tx ty tz qx qy qz qw` (camera-to-world, metres)

A folder without rgb.txt/depth.txt but with the `associations.txt` (or
`associate.txt`) that TUM's `associate.py rgb.txt depth.txt` writes
(`rgb_stamp rgb_file depth_stamp depth_file` per line, as ORB-SLAM and other
SLAM tools take) is read from that list instead: its pairs are used as given
(in time order), each depth file at most once; pairs further apart than 20 ms
(associate.py's default) are read with one warning. A list written as
`associate.py depth.txt rgb.txt` (depth first) is recognised by its folders.

Each RGB frame is paired with a depth frame by time stamp as TUM's
`associate.py` does (closest first, each used once, ≤ 20 ms), in time order
whatever the order of the lists; RGB frames
without a depth partner are dropped with a warning. With a `groundtruth.txt`
every frame gets the pose closest in time (≤ 20 ms, `Sample.pose`), or None
when the motion capture has none there. The frame name is the RGB time stamp
as written in rgb.txt; `Sample.timestamp` is its value.

Intrinsics, in this order: the `intrinsics` argument (an `Intrinsics` or a
JSON path), an `intrinsics.json` in the folder, else TUM's published colour
calibration of the camera the sequence name gives (`freiburg1`/`fr1`, 2 or 3,
from the folder name or the rgb.txt header). The published values come with
lens distortion coefficients (`TUM_CAMERAS`); the images are used as stored
(TUM's own tools do the same). Frames are never cropped (protocols "ma" and "kitti" are refused).
"""
from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.camera import Intrinsics
from depthkit.datasets.base import Dataset, Sample, apply_limit, check_protocol
from depthkit.datasets.layout import check_dataset_depth, depth_scale, header_check, read_meta
from depthkit.errors import DataError, UsageError
from depthkit.io.text import read_text, refuse_nul
from depthkit.numbers import decimal_float

log = logging.getLogger("depthkit")

#: Published colour-camera calibration (fx, fy, cx, cy at 640×480; d0..d4), vision.in.tum.de intrinsic_calibration.
TUM_CAMERAS: dict[str, dict[str, Any]] = {
    "freiburg1": {"fx": 517.3, "fy": 516.5, "cx": 318.6, "cy": 255.3,
                  "distortion": [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]},
    "freiburg2": {"fx": 520.9, "fy": 521.0, "cx": 325.1, "cy": 249.7,
                  "distortion": [0.2312, -0.7849, -0.0033, -0.0001, 0.9172]},
    "freiburg3": {"fx": 535.4, "fy": 539.2, "cx": 320.1, "cy": 247.6, "distortion": [0.0, 0.0, 0.0, 0.0, 0.0]},
}
#: TUM's depth PNG factor: metres = value / 5000.
TUM_DEPTH_SCALE = 5000.0
#: TUM's associate.py default (seconds).
MAX_DIFFERENCE = 0.02

_CAMERA = re.compile(r"(?:freiburg|fr)_?([123])(?![0-9])")


#: File names of an `associate.py` output read when rgb.txt/depth.txt are not both there.
ASSOCIATION_FILES = ("associations.txt", "associate.txt")


def is_tum(path: Path) -> bool:
    """True for a folder with TUM's rgb.txt and depth.txt lists, or an associations.txt."""
    return ((path / "rgb.txt").is_file() and (path / "depth.txt").is_file()) or association_file(path) is not None


def association_file(path: Path) -> Path | None:
    """The folder's `associate.py` output (`ASSOCIATION_FILES`), or None."""
    for name in ASSOCIATION_FILES:
        if (path / name).is_file():
            return path / name
    return None


#: The files of a TUM sequence depthkit reads, and what each is expected to be.
SIDE_FILES = {"rgb.txt": "the TUM sequence's list of RGB images as a text file",
              "depth.txt": "the TUM sequence's list of depth images as a text file",
              "associations.txt": "the TUM sequence's associate.py list as a text file",
              "associate.txt": "the TUM sequence's associate.py list as a text file",
              "groundtruth.txt": "the TUM sequence's ground-truth trajectory as a text file"}


def check_side_files(root: Path) -> None:
    """A DataError when one of the sequence's `SIDE_FILES` is a named pipe, socket or device, before any is opened:
    only a regular file can be meant there, and a pipe that a writer holds open was waited on (`read_text` reads
    pipes, for the ones named on the command line)."""
    from depthkit.io.paths import special_kind

    for name, what in SIDE_FILES.items():
        kind = special_kind(root / name)
        if kind is not None:
            raise DataError(f"{root / name}: is {kind}, not a regular file; expected {what}")


def read_associations(path: Path) -> tuple[list[float], list[str], list[Path], list[Path]]:
    """(RGB timestamps, their text, RGB files, depth files) of an `associate.py` list, one pair per line.

    Lines are `rgb_stamp rgb_file depth_stamp depth_file`; when every line's first file lies in a
    `depth` folder and its second in an `rgb` folder (`associate.py depth.txt rgb.txt`), the two are
    swapped. A line repeated as it is counts once; a malformed line, a missing file or a depth file paired with
    two RGB frames is a DataError naming the file and line.
    """
    text = read_text(path, "TUM association list")
    refuse_nul(text, path, "'rgb_timestamp rgb_file depth_timestamp depth_file' lines")  # was an internal error
    rows: list[tuple[int, list[str]]] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = re.split(r"[\s,]+", stripped)
        try:
            if len(fields) != 4 or not all(np.isfinite(decimal_float(fields[k])) for k in (0, 2)):
                raise ValueError
        except ValueError:
            raise DataError(f"{path}:{lineno}: expected 'rgb_timestamp rgb_file depth_timestamp depth_file', "
                            f"got {stripped[:60]!r}") from None
        rows.append((lineno, fields))
    if not rows:
        raise DataError(f"{path}: lists no frames (expected lines 'rgb_timestamp rgb_file depth_timestamp "
                        "depth_file')")

    def folder(name: str) -> str:
        parts = name.replace("\\", "/").split("/")
        return parts[-2].lower() if len(parts) > 1 else ""

    depth_first = all(folder(f[1]).startswith("depth") and folder(f[3]).startswith("rgb") for _, f in rows)
    stamps: list[float] = []
    names: list[str] = []
    rgb_files: list[Path] = []
    depth_files: list[Path] = []
    used: dict[Path, int] = {}
    seen: set[tuple[str, ...]] = set()
    gaps: list[tuple[float, int]] = []  # |depth stamp - RGB stamp| and line
    for lineno, fields in rows:
        if depth_first:
            fields = fields[2:] + fields[:2]
        if tuple(fields) in seen:  # a line repeated as it is counts once, as in rgb.txt and depth.txt
            continue
        seen.add(tuple(fields))
        files = []
        for name in (fields[1], fields[3]):
            files.append(listed_file(path, name, lineno))
        first = used.setdefault(files[1], lineno)
        if first != lineno:
            raise DataError(f"{path}:{lineno}: depth file {fields[3]} is already paired on line {first} "
                            "(associate.py pairs each depth frame once)")
        stamps.append(decimal_float(fields[0]))
        gaps.append((abs(decimal_float(fields[2]) - stamps[-1]), lineno))
        names.append(fields[0])
        rgb_files.append(files[0])
        depth_files.append(files[1])
    warn_far_pairs(path, gaps)
    return stamps, names, rgb_files, depth_files


def warn_far_pairs(path: Path, gaps: list[tuple[float, int]]) -> None:
    """One warning when pairs of an association list lie further apart in time than `MAX_DIFFERENCE` (associate.py's
    default): how many, and the largest gap with its line. A warning, not a refusal: associate.py's
    `--max_difference` and `--offset` write such pairs on purpose (a depth stream shifted in time)."""
    far = [(gap, lineno) for gap, lineno in gaps if gap > MAX_DIFFERENCE + 1e-9]
    if far:
        gap, lineno = max(far)
        log.warning("%s: %d of %d pairs are more than %.0f ms apart (largest %.3f s, line %d); TUM's associate.py "
                    "pairs within %.0f ms, and a depth frame from another moment is another view: check the list",
                    path, len(far), len(gaps), MAX_DIFFERENCE * 1000, gap, lineno, MAX_DIFFERENCE * 1000)


def listed_file(path: Path, name: str, lineno: int) -> Path:
    """The file `name` that line `lineno` of the list `path` names (a list written on Windows: rgb\\1.png is
    rgb/1.png); a DataError naming it and the line when it is missing or no regular file (a named pipe there
    was "not found")."""
    from depthkit.io.paths import entry_problem

    file = path.parent / name
    if not file.is_file() and "\\" in name:
        file = path.parent / name.replace("\\", "/")
    problem = entry_problem(file)
    if problem == "not found":
        raise DataError(f"{file}: listed in {path}:{lineno} but not found")
    if problem is not None:
        raise DataError(f"{file}: listed in {path}:{lineno} but {problem}")
    return file


def read_list(path: Path) -> tuple[list[float], list[str], list[Path], list[str]]:
    """(timestamps, their text, files, header comments) of a TUM `timestamp filename` list.

    A line that is not `timestamp filename`, or a listed file that does not
    exist, is a DataError naming the file and line.
    """
    text = read_text(path, "TUM list")  # one reader for every text input: BOM, FIFO, folder, not UTF-8
    refuse_nul(text, path, "'timestamp filename' lines")  # a NUL in a file name was an internal error
    stamps: list[float] = []
    names: list[str] = []
    files: list[Path] = []
    header: list[str] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            header.append(stripped)
            continue
        fields = re.split(r"[\s,]+", stripped)
        try:
            if len(fields) != 2:
                raise ValueError
            t = decimal_float(fields[0])
            if not np.isfinite(t):
                raise ValueError
        except ValueError:
            raise DataError(f"{path}:{lineno}: expected 'timestamp filename', got {stripped[:60]!r}") from None
        file = listed_file(path, fields[1], lineno)
        stamps.append(t)
        names.append(fields[0])
        files.append(file)
    if not stamps:
        raise DataError(f"{path}: lists no frames (expected lines 'timestamp filename')")
    return stamps, names, files, header


def check_one_file_per_stamp(path: Path, stamps: list[float], names: list[str], files: list[Path]) -> None:
    """A DataError naming the list and the time stamp when one time stamp is listed with two different files.

    Association pairs by time alone, so either file could be the frame's (the first of two depth files at one
    stamp was taken, silently giving a frame another frame's depth); a line repeated as it is does no harm.
    """
    seen: dict[float, int] = {}
    for i, t in enumerate(stamps):
        j = seen.setdefault(t, i)
        if j != i and files[j] != files[i]:
            raise DataError(f"{path}: time stamp {names[i]} is listed twice, with {files[j].name} and "
                            f"{files[i].name}; which file is the frame at that time cannot be told (list each time "
                            f"stamp once)")


def drop_repeated_lines(stamps: list[float], names: list[str], files: list[Path]) \
        -> tuple[list[float], list[str], list[Path]]:
    """The list without a line repeated as it is (its time stamp and file again; `check_one_file_per_stamp` refuses
    one stamp with two files). Association pairs each depth once, so a repeated rgb.txt line was "1 of N RGB frames
    have no depth within 20 ms and are skipped", of a frame that had its depth."""
    first = {t: i for i, t in reversed(list(enumerate(stamps)))}  # each stamp's first line
    keep = sorted(first.values())
    return [stamps[i] for i in keep], [names[i] for i in keep], [files[i] for i in keep]


def camera_name(root: Path, header: list[str]) -> str | None:
    """'freiburg1'/'freiburg2'/'freiburg3' from the folder name (as given, or the folder a symbolic link
    points to) or the rgb.txt header, else None."""
    try:
        real = root.resolve().name
    except (OSError, RuntimeError):
        real = root.name
    for text in [root.name, real, *header]:
        m = _CAMERA.search(text.lower())
        if m:
            return f"freiburg{m.group(1)}"
    return None


def tum_intrinsics(camera: str, width: int = 640, height: int = 480) -> Intrinsics:
    """The published intrinsics of a TUM camera ('freiburg1'..'freiburg3')."""
    c = TUM_CAMERAS[camera]
    return Intrinsics(c["fx"], c["fy"], c["cx"], c["cy"], width, height)


@dataclass(frozen=True)
class TumRecord:
    name: str
    scene: str | None
    rgb: Path
    depth: Path
    timestamp: float
    pose: np.ndarray | None


class TumLoader:
    """Reads one `TumRecord` into a `Sample` (picklable)."""

    def __init__(self, intrinsics: Intrinsics, scale: float, scale_source: str = "TUM (5000)",
                 camera_source: str | None = None):
        self.intrinsics = intrinsics
        self.scale = scale
        self.scale_source = scale_source
        self.camera_source = camera_source  # where the intrinsics came from, for a frame of another size

    def __call__(self, rec: TumRecord) -> Sample:
        from depthkit.io.images import read_depth, read_rgb

        rgb = read_rgb(rec.rgb, header_check(rec.rgb, self.intrinsics, "RGB image", self.camera_source))
        depth_check = header_check(rec.depth, self.intrinsics, "depth image", self.camera_source)
        gt = check_dataset_depth(read_depth(rec.depth, self.scale, check_size=depth_check), rec.depth, self.scale,
                                 self.scale_source)
        pose = None if rec.pose is None else rec.pose.copy()
        return Sample(name=rec.name, rgb=rgb, gt=gt, intrinsics=self.intrinsics, scene=rec.scene,
                      source=str(rec.rgb), pose=pose, timestamp=rec.timestamp, dataset="tum",
                      depth_png_scale=self.scale)


def _resolve_intrinsics(root: Path, header: list[str], intrinsics: Intrinsics | str | Path | None,
                        listing: Path) -> tuple[Intrinsics, float, str | None]:
    """(intrinsics, depth scale, where the intrinsics came from)."""
    meta = read_meta(root, required=False)
    scale = depth_scale(meta, root, default=TUM_DEPTH_SCALE)
    if isinstance(intrinsics, Intrinsics):
        return intrinsics, scale, None
    if intrinsics is not None:
        return Intrinsics.from_json(intrinsics), scale, str(intrinsics)
    if meta:
        return (Intrinsics.from_dict(meta, source=str(root / "intrinsics.json"), warn_unknown=False), scale,
                str(root / "intrinsics.json"))
    camera = camera_name(root, header)
    if camera is None:
        raise DataError(f"{listing}: cannot tell the TUM camera: neither the folder name nor the header "
                        f"names freiburg1/2/3; give the intrinsics: an intrinsics.json in {root} (fx, fy, cx, cy, "
                        f"width, height), or depthkit fuse's --intrinsics FILE")
    return tum_intrinsics(camera), scale, f"TUM's published {camera} calibration"


#: Time stamps at or above this many seconds (the year 5138) are no seconds since the Unix epoch: a list in
#: milliseconds, microseconds or nanoseconds (as ROS tools write them), by their size.
MAX_EPOCH_SECONDS = 1e11


def in_seconds(path: Path, stamps: list[float]) -> list[float]:
    """`stamps` of the list `path` in seconds: as they are, or, when every one is too large to be seconds since the
    Unix epoch (`MAX_EPOCH_SECONDS`), read in the unit their size gives (ns from 1e17, µs from 1e14, ms), with one
    warning. In nanoseconds the lists paired nothing ("no depth time stamp lies within 20 ms", of stamps 3 ms apart).
    """
    if not stamps or min(stamps) < MAX_EPOCH_SECONDS:
        return stamps
    power, unit = next((p, u) for p, u in ((9, "nanoseconds"), (6, "microseconds"), (3, "milliseconds"))
                       if min(stamps) >= MAX_EPOCH_SECONDS * 10.0 ** (p - 3))
    log.warning("%s: its time stamps (%.6g ...) are too large for seconds; read as %s", path, stamps[0], unit)
    return [t / 10.0 ** power for t in stamps]


def open_tum(path: str | Path, protocol: str = "auto", limit: int | None = None,
             intrinsics: Intrinsics | str | Path | None = None, max_difference: float = MAX_DIFFERENCE) -> Dataset:
    """Open a native TUM RGB-D sequence folder (see the module docstring); nothing is loaded yet."""
    from depthkit.poses import associate, match_stamps, read_tum

    check_protocol(protocol)
    root = Path(path)
    if protocol == "ma":
        raise UsageError(f"{root}: protocol 'ma' is for NYU frames; TUM sequences are used as stored (use auto or "
                         "none)")
    if protocol == "kitti":  # was taken and never applied: 640x480 frames, exit 0, as if cropped
        raise UsageError(f"{root}: protocol 'kitti' is the KITTI 1216x352 crop; TUM sequences are used as stored "
                         "(use auto or none)")
    check_side_files(root)
    rgb_txt, depth_txt = root / "rgb.txt", root / "depth.txt"
    listed = association_file(root)
    if (rgb_txt.is_file() and depth_txt.is_file()) or listed is None:
        rgb_t, rgb_names, rgb_files, header = read_list(rgb_txt)
        depth_t, depth_names, depth_files, _ = read_list(depth_txt)
        check_one_file_per_stamp(rgb_txt, rgb_t, rgb_names, rgb_files)
        check_one_file_per_stamp(depth_txt, depth_t, depth_names, depth_files)
        rgb_t, rgb_names, rgb_files = drop_repeated_lines(rgb_t, rgb_names, rgb_files)
        depth_t, depth_names, depth_files = drop_repeated_lines(depth_t, depth_names, depth_files)
        k, scale, camera = _resolve_intrinsics(root, header, intrinsics, rgb_txt)
        rgb_t, depth_t = in_seconds(rgb_txt, rgb_t), in_seconds(depth_txt, depth_t)
        pairs = associate(rgb_t, depth_t, max_difference)
        if not pairs:
            raise DataError(f"{depth_txt}: no depth time stamp lies within {max_difference * 1000:.0f} ms of an RGB "
                            f"time stamp of {rgb_txt} (first RGB {rgb_names[0]}, first depth {depth_t[0]:.6f})")
        if len(pairs) < len(rgb_t):
            log.warning("%s: %d of %d RGB frames have no depth within %.0f ms and are skipped",
                        rgb_txt, len(rgb_t) - len(pairs), len(rgb_t), max_difference * 1000)
    else:
        rgb_t, rgb_names, rgb_files, depth_files = read_associations(listed)
        rgb_t = in_seconds(listed, rgb_t)
        k, scale, camera = _resolve_intrinsics(root, [], intrinsics, listed)
        pairs = [(i, i) for i in range(len(rgb_t))]
    pairs.sort(key=lambda pair: rgb_t[pair[0]])  # time order, as the docstring promises, even for an unsorted rgb.txt
    stamps = [rgb_t[i] for i, _ in pairs]
    poses: list[np.ndarray | None] = [None] * len(pairs)
    gt_path = root / "groundtruth.txt"
    if os.path.lexists(gt_path):  # a folder or a broken link there is read_text's one line, not "no poses" silently
        traj = read_tum(gt_path)
        assert traj.timestamps is not None  # a TUM trajectory always has them
        idx, _ = match_stamps(stamps, traj, max_difference)  # in ns (or µs, ms): read so, with one warning
        if not np.any(idx >= 0):
            raise DataError(f"{gt_path}: no pose lies within {max_difference * 1000:.0f} ms of any frame "
                            f"(frames {stamps[0]:.3f}..{stamps[-1]:.3f} s, poses "
                            f"{traj.timestamps[0]:.3f}..{traj.timestamps[-1]:.3f} s)")
        missing = int(np.count_nonzero(idx < 0))
        if missing:
            log.warning("%s: %d of %d frames have no ground-truth pose within %.0f ms", gt_path, missing, len(idx),
                        max_difference * 1000)
        poses = [traj.poses[j] if j >= 0 else None for j in idx]
    scene = root.name
    records = [TumRecord(rgb_names[i], scene, rgb_files[i], depth_files[j], rgb_t[i], poses[n])
               for n, (i, j) in enumerate(pairs)]
    records = apply_limit(records, limit)
    source = "TUM (5000)" if scale == TUM_DEPTH_SCALE else str(root / "intrinsics.json")
    return Dataset(root, "tum", records, TumLoader(k, scale, source, camera), protocol)
