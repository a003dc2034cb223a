"""Which keys an intrinsics mapping may hold, and one warning line for the others (a typo is read silently else).

Extra keys are legitimate (other tools and published datasets add notes, crops, a second camera), so an
unknown key is only a warning, naming the file and the keys, with "did you mean" where a key is close to a
known one (`widht`, `distorsion`, `FX`). A misspelled required key is an error already (the field is
missing); `missing_hint` adds the suggestion to that message.
"""
from __future__ import annotations

import difflib
import logging
from collections.abc import Iterable
from typing import Any

from depthkit.distortion import LIST_KEYS, MODEL_KEYS, NAMED_KEYS

#: What `Intrinsics.from_dict` reads: the pinhole camera in any of its forms (Open3D's JSON and
#: PinholeCameraParameters included), its lens and its focal length and sensor size in millimetres.
CAMERA_KEYS = frozenset({
    "fx", "fy", "cx", "cy", "width", "height", "intrinsic_matrix", "K", "camera_matrix", "skew",
    "intrinsic", "extrinsic", "class_name", "version_major", "version_minor",
    "focal_length_mm", "focal_mm", "f_mm", "sensor_width_mm", "sensor_width", "sensor_height_mm", "sensor_height",
    *LIST_KEYS, *NAMED_KEYS, *MODEL_KEYS,
})
#: Keys of a dataset's intrinsics.json that the readers use (depth_scale, frames, label13, the Ma et al.
#: cameras) or that the published intrinsics files document (units, crops, the source camera, its lens).
DATASET_KEYS = frozenset({
    "depth_scale", "depth_unit", "depth_max", "dataset", "frames", "label13", "label40", "ma_et_al_eval",
    "ma_et_al_crop", "source_resolution", "kitti_dc_benchmark_crop", "principal_point_convention",
    "distortion_rgb", "depth_quantisation_mm", "source_of_intrinsics",
})
#: Keys of a dataset's intrinsics.json that hold a second camera (read by the readers, or documented).
CAMERA_BLOCKS = ("ma_et_al_eval", "ma_et_al_crop", "source_resolution")
#: Free text for people: never read, never warned about (nor any key ending in one of them, `scale_note`).
NOTE_KEYS = ("note", "notes", "comment", "comments", "description", "name", "camera_name", "source")
#: Other tools' names of a camera field (RealSense's ppx / ppy, ROS's image_width), for the suggestion.
ALIASES = {"ppx": "cx", "ppy": "cy", "image_width": "width", "image_height": "height", "focal_length": "fx"}
#: The most keys one warning line names.
SHOWN = 5

_WARNED: set[str] = set()


def is_known(key: str) -> bool:
    """Whether `key` is read by depthkit or is documented free text."""
    return key in CAMERA_KEYS or key in DATASET_KEYS or any(key == n or key.endswith("_" + n) for n in NOTE_KEYS)


def suggestion(key: str, choices: Iterable[str] = ()) -> str | None:
    """The known key `key` most likely stands for (another case, another tool's name, a typo), else None.

    >>> suggestion("widht"), suggestion("FX"), suggestion("ppx"), suggestion("xyz")
    ('width', 'fx', 'cx', None)
    """
    pool = sorted(choices) or sorted(CAMERA_KEYS | DATASET_KEYS | set(NOTE_KEYS))
    lower = {k.lower(): k for k in pool}
    if key.lower() in lower:
        return lower[key.lower()]
    if key.lower() in ALIASES and ALIASES[key.lower()] in pool:
        return ALIASES[key.lower()]
    close = difflib.get_close_matches(key.lower(), list(lower), n=1, cutoff=0.75)
    return lower[close[0]] if close else None


def _named(key: str, leaf: str) -> str:
    """`'key'`, with " (did you mean 'x'?)" when its last part `leaf` is close to a known key."""
    near = suggestion(leaf)
    return f"'{key}'" + (f" (did you mean '{near}'?)" if near else "")


def unknown_keys(data: Any, prefix: str = "") -> list[str]:
    """The keys of mapping `data` depthkit neither reads nor documents, shown with a suggestion; an Open3D
    `intrinsic` block, a dataset's second cameras (`CAMERA_BLOCKS`) and `frames.NAME` blocks are looked into."""
    if not isinstance(data, dict):
        return []
    found = [_named(prefix + str(k), str(k)) for k in data if not is_known(str(k))]
    if isinstance(data.get("intrinsic"), dict):
        found += unknown_keys(data["intrinsic"], f"{prefix}intrinsic.")
    if prefix:
        return found
    for key in CAMERA_BLOCKS:
        found += unknown_keys(data[key], f"{key}.") if isinstance(data.get(key), dict) else []
    frames = data.get("frames")
    if isinstance(frames, dict):
        for name, block in frames.items():
            found += unknown_keys(block, f"frames.{name}.") if isinstance(block, dict) else []
    return found


def warn_unknown_keys(data: Any, source: str) -> None:
    """One warning line (once per source and process) naming the unknown keys of `data`, read from `source`."""
    found = unknown_keys(data)
    seen = f"{source}\0{found}"
    if not found or seen in _WARNED:
        return
    _WARNED.add(seen)
    more = f" and {len(found) - SHOWN} more" if len(found) > SHOWN else ""
    logging.getLogger("depthkit").warning("%s: ignoring the unknown intrinsics key%s %s%s", source,
                                          "s" if len(found) > 1 else "", ", ".join(found[:SHOWN]), more)


def missing_hint(data: dict[str, Any], missing: list[str]) -> str:
    """"; did you mean 'fx' for 'FX'?" (keys in another case, spelling or tool's name) or "; the object 'camera'
    holds fx, ...: ..." (a nested camera) for a message about the `missing` required fields, else ""."""
    pairs = []
    for key in data:
        near = suggestion(str(key), missing) if not is_known(str(key)) else None
        if near is not None:
            pairs.append(f"'{near}' for '{key}'")
    if pairs:
        return f"; did you mean {', '.join(pairs)}?"
    nested = next((k for k, v in data.items() if isinstance(v, dict) and any(m in v for m in missing)), None)
    if nested is not None:
        return (f"; the object '{nested}' holds {', '.join(m for m in missing if m in data[nested])}, but depthkit "
                f"reads them at the top level of the file")
    return ""
