"""`manifest.json`: what depthkit wrote into an output folder.

Format (keys sorted, so two identical runs give byte-identical manifests)::

    {"depthkit": "0.1.0", "kind": "run" | "frame" | "batch" | "evaluate" | "fuse",
     "files": {"depth.png": {"sha256": "…", "bytes": 1234}, "objects/object_1.ply": {…}, …},
     "inputs": {"/abs/path/rgb.png": {"bytes": 5678, "mtime_ns": 1712345678901234567, "ctime_ns": …}, …},
     "config": {…resolved pipeline, sampler, seed, output options…}}

`files` lists every file under the folder (relative POSIX paths) except
`manifest.json` itself and `timings.json`, which holds wall/CPU seconds and
therefore differs between otherwise identical runs. A folder with a valid
manifest is "written by depthkit" (see `depthkit.io.outfolder`); a file is
depthkit's when the manifest of its folder or of any enclosing folder lists it.

The folder of a multi-frame run (`batch`, `evaluate`; see `depthkit.runner.folder`) is
filled frame by frame: each frame folder has its own manifest, and the run's manifest
(`write_run_manifest`) lists the run's own files plus each frame's `manifest.json`
(so a 654-frame run is not hashed twice) and adds `"complete"`, false while the run
is still filling the folder. `is_current` is the `--resume` test of one frame folder (sizes and hashes).
"""
from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

MANIFEST = "manifest.json"
TIMINGS = "timings.json"
#: Files a manifest never hashes (they sit beside it).
UNHASHED = frozenset({MANIFEST, TIMINGS})
KINDS = ("run", "frame", "batch", "evaluate", "fuse")


def file_entry(path: str | Path) -> dict[str, Any]:
    """`{"sha256": hex, "bytes": n}` of one file (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    n = 0
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
            n += len(block)
    return {"sha256": h.hexdigest(), "bytes": n}


def input_entry(path: str | Path) -> dict[str, Any]:
    """`{"bytes": n, "mtime_ns": t, "ctime_ns": c}` of one input file (no hashing: inputs can be large).

    The ctime (the inode's change time, which no tool sets back) is there because size and mtime alone missed
    a file replaced by one of its size and mtime: two frames' same-size files swapped with `mv`, a file
    restored with `cp -p` or `touch -r`, files extracted from a tar or zip (whole-second mtimes): `--resume`
    kept the old frame's results."""
    st = os.stat(path)
    return {"bytes": st.st_size, "mtime_ns": st.st_mtime_ns, "ctime_ns": st.st_ctime_ns}


def input_key(path: str | Path) -> str:
    """How an input is named in a manifest: its absolute path (symlinks kept, `..` folded)."""
    return os.path.abspath(os.fspath(path))


def list_files(folder: str | Path, skip_dirs: Iterable[str] = ()) -> list[str]:
    """Relative POSIX paths of every regular file under `folder`, sorted (symlinks are not followed).

    `skip_dirs`: top-level sub-folders not to descend into (e.g. the frame folders of a run).
    """
    root = Path(folder)
    skip = set(skip_dirs)
    out: list[str] = []
    for dirpath, dirnames, filenames in os.walk(root):
        rel = Path(dirpath).relative_to(root)
        dirnames[:] = sorted(d for d in dirnames if not (rel == Path(".") and d in skip))
        for name in filenames:
            p = Path(dirpath) / name
            if p.is_file() and not p.is_symlink():
                out.append((rel / name).as_posix())
    return sorted(out)


def file_entries(folder: str | Path, skip_dirs: Iterable[str] = ()) -> dict[str, dict[str, Any]]:
    """`{relpath: {"sha256", "bytes"}}` of the files a manifest of `folder` lists (all but manifest.json and
    timings.json at its top; `skip_dirs` as in `list_files`)."""
    root = Path(folder)
    return {rel: file_entry(root / rel) for rel in list_files(root, skip_dirs) if rel not in UNHASHED}


def input_entries(paths: Iterable[str | Path | None]) -> dict[str, dict[str, int]]:
    """`{input_key: {"bytes", "mtime_ns"}}` of the input files among `paths` that exist, sorted."""
    return dict(sorted((input_key(p), input_entry(p)) for p in paths if p is not None and os.path.isfile(p)))


def plain(value: Any) -> Any:
    """JSON-ready copy of a config (tuples → lists, numpy scalars → numbers, keys → str), as a manifest records it."""
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if hasattr(value, "item") and callable(value.item) and getattr(value, "shape", None) == ():
        return value.item()
    if isinstance(value, Path):
        return os.fspath(value)
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)


def make_manifest(kind: str, files: Mapping[str, Any], inputs: Mapping[str, Any], config: Mapping[str, Any] | None,
                  complete: bool | None = None, version: str | None = None) -> dict[str, Any]:
    """A manifest from its parts; `complete` (run folders only) is left out when None."""
    if kind not in KINDS:
        raise ValueError(f"manifest kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if version is None:
        from depthkit import __version__ as version
    data: dict[str, Any] = {"depthkit": version, "kind": kind}
    if complete is not None:
        data["complete"] = bool(complete)
    data.update(files=dict(sorted(files.items())), inputs={str(k): dict(v) for k, v in inputs.items()},
                config=plain(config or {}))
    return data


def build_manifest(folder: str | Path, kind: str, inputs: Iterable[str | Path] | Mapping[str, Any] = (),
                   config: Mapping[str, Any] | None = None, version: str | None = None) -> dict[str, Any]:
    """The manifest of `folder` as it is now: every file hashed except manifest.json and timings.json.

    `inputs` is a list of input files (their size, mtime and ctime are recorded) or an
    already built `{path: entry}` mapping (e.g. carried over from frame manifests).
    """
    recorded = inputs if isinstance(inputs, Mapping) else input_entries(inputs)
    return make_manifest(kind, file_entries(folder), recorded, config, version=version)


def dumps(manifest: Mapping[str, Any]) -> str:
    """Canonical text of a manifest (sorted keys, 1-space indent, final newline; strict JSON, `depthkit.io.jsonio`)."""
    from depthkit.io.jsonio import dumps as strict_dumps

    return strict_dumps(manifest, indent=1, sort_keys=True) + "\n"


def write_manifest_data(folder: str | Path, manifest: Mapping[str, Any]) -> Path:
    """Write `manifest` as `folder/manifest.json` atomically (canonical text); returns its path."""
    from depthkit.io.atomic import write_text_atomic

    return write_text_atomic(Path(folder) / MANIFEST, dumps(manifest))


def write_manifest(folder: str | Path, kind: str, inputs: Iterable[str | Path] | Mapping[str, Any] = (),
                   config: Mapping[str, Any] | None = None) -> Path:
    """Hash `folder` and write its `manifest.json` atomically; returns the manifest's path."""
    return write_manifest_data(folder, build_manifest(folder, kind, inputs, config))


def write_run_manifest(folder: str | Path, kind: str, inputs: Mapping[str, Any], config: Mapping[str, Any],
                       frame_dirs: Iterable[str] = (), complete: bool = True, skip_dirs: Iterable[str] = ()) -> Path:
    """The manifest of a multi-frame run's folder: its own files, plus `NAME/manifest.json` of each frame folder.

    `frame_dirs` are relative frame folders (`0001`, `frames/0001`); their top-level
    parts and `skip_dirs` are not hashed file by file. `complete=False` marks a folder
    that a run is still filling (a killed run leaves it so, for `--resume`).
    """
    root = Path(folder)
    frame_dirs = list(frame_dirs)
    files = file_entries(root, {*skip_dirs, *(Path(n).parts[0] for n in frame_dirs)})
    for name in frame_dirs:
        if (root / name / MANIFEST).is_file():
            files[f"{name}/{MANIFEST}"] = file_entry(root / name / MANIFEST)
    return write_manifest_data(root, make_manifest(kind, files, inputs, config, complete=complete))


def read_manifest(folder: str | Path) -> dict[str, Any] | None:
    """The parsed manifest of `folder`, or None when it is absent or not a valid depthkit manifest.

    A manifest.json that is no regular file (a named pipe: reading it waited for a writer for ever, in
    every command that looks at an --out folder) is none depthkit wrote: None, unread.
    """
    from depthkit.io.jsonio import loads
    from depthkit.io.paths import is_regular

    path = Path(folder) / MANIFEST
    if not is_regular(path):
        return None
    try:
        data = loads(path.read_bytes())
    except (OSError, ValueError, RecursionError):  # RecursionError: JSON nested deeper than Python's stack
        return None
    if not (isinstance(data, dict) and isinstance(data.get("depthkit"), str) and data.get("kind") in KINDS
            and isinstance(data.get("files"), dict) and isinstance(data.get("inputs", {}), dict)):
        return None
    return data


def add_files(folder: str | Path, rels: Iterable[str]) -> bool:
    """Record files written into a finished depthkit folder afterwards (e.g. `depthkit view`'s preview.png).

    Hashes each `rel` (relative to `folder`) into the folder's manifest and rewrites it
    atomically; returns False (and changes nothing) when `folder` has no valid manifest.
    """
    manifest = read_manifest(folder)
    if manifest is None:
        return False
    for rel in rels:
        manifest["files"][Path(rel).as_posix()] = file_entry(Path(folder) / rel)
    manifest["files"] = dict(sorted(manifest["files"].items()))
    write_manifest_data(folder, manifest)
    return True


def is_depthkit_folder(folder: str | Path) -> bool:
    """True when `folder` holds a valid `manifest.json`."""
    return read_manifest(folder) is not None


def changed_files(folder: str | Path, manifest: Mapping[str, Any] | None = None) -> list[str]:
    """Files the manifest lists that are missing or differ now (size or hash), plus unlisted files; [] = intact."""
    root = Path(folder)
    manifest = manifest if manifest is not None else read_manifest(root)
    if manifest is None:
        return [MANIFEST]
    listed = manifest["files"]
    present = {rel for rel in list_files(root) if rel not in UNHASHED}
    out = sorted(present - set(listed))
    for rel, entry in sorted(listed.items()):
        p = root / rel
        if (rel not in present or p.stat().st_size != entry.get("bytes")
                or file_entry(p)["sha256"] != entry.get("sha256")):
            out.append(rel)
    return out


def inputs_changed(manifest: Mapping[str, Any], inputs: Iterable[str | Path | None]) -> list[str]:
    """Inputs whose size or mtime differ from what `manifest` recorded, that it did not record, or that it
    recorded but are no longer among `inputs` (or no longer exist); [] = the same inputs."""
    recorded = manifest.get("inputs", {})
    now = input_entries(inputs)
    return sorted(k for k in set(recorded) | set(now) if recorded.get(k) != now.get(k))


def files_present(folder: str | Path, files: Mapping[str, Mapping[str, Any]]) -> bool:
    """True when every listed file exists with its recorded size (the cheap completeness check; no hashing)."""
    for rel, entry in files.items():
        try:
            if not isinstance(entry, Mapping) or (Path(folder) / rel).stat().st_size != entry.get("bytes"):
                return False
        except (OSError, ValueError):
            return False
    return True


def files_intact(folder: str | Path, files: Mapping[str, Mapping[str, Any]]) -> bool:
    """True when every listed file is a regular file inside `folder` with its recorded size and sha256.

    The sizes are checked first (a missing or cut file costs no hashing); then every file is hashed, so a
    file changed in place at the same size (a flipped byte, an edited number) is found too.
    """
    root = Path(folder)
    if not files_present(root, files):
        return False
    for rel, entry in files.items():
        path = root / rel
        if (Path(rel).is_absolute() or ".." in Path(rel).parts or path.is_symlink() or not path.is_file()
                or file_entry(path)["sha256"] != entry.get("sha256")):
            return False
    return True


def is_current(folder: str | Path, kind: str, config: Mapping[str, Any], inputs: Iterable[str | Path | None]) -> bool:
    """True when `folder` holds a complete folder of `kind` made with `config` from `inputs` as they are now
    (the `--resume` test: every output at its recorded size and sha256; size, mtime and ctime of the inputs)."""
    man = read_manifest(folder)
    return (man is not None and man.get("kind") == kind and man.get("config") == plain(config)
            and not inputs_changed(man, inputs) and files_intact(folder, man["files"]))


def _listed_below(known: set[str], rel: str) -> bool:
    """True when a known path lies inside the folder `rel` (relative, posix)."""
    prefix = rel + "/"
    return any(k.startswith(prefix) for k in known)


def unknown_files(folder: str | Path) -> list[str]:
    """Files under `folder` that no manifest (of their folder or an enclosing one inside `folder`) lists.

    `manifest.json` files that are valid, and `timings.json` beside one, count as known.
    Hidden depthkit staging folders and claim files are skipped (see `depthkit.io.outfolder`). A symbolic link
    to a folder (never followed) and an empty folder are none depthkit writes either: listed with a trailing `/`
    (they were passed over, and `--resume` left them in a folder it called complete). An empty folder an
    enclosing manifest lists files in (a run's frame folder, emptied) is depthkit's: `--resume` writes it again.
    """
    from depthkit.io.outfolder import is_staging_name

    root = Path(folder)
    known: set[str] = set()
    unknown: list[str] = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not is_staging_name(d))
        rel_dir = Path(dirpath).relative_to(root)
        if rel_dir != Path(".") and not dirnames and not filenames and not _listed_below(known, rel_dir.as_posix()):
            unknown.append(f"{rel_dir.as_posix()}/")  # an empty folder (not one an enclosing manifest lists files in)
        for name in list(dirnames):
            if os.path.islink(os.path.join(dirpath, name)):  # os.walk lists it, never enters it
                dirnames.remove(name)
                unknown.append(f"{(rel_dir / name).as_posix()}/")
        if MANIFEST in filenames:
            m = read_manifest(dirpath)
            if m is not None:
                known.update((rel_dir / rel).as_posix() for rel in m["files"])
                known.add((rel_dir / MANIFEST).as_posix())
                known.add((rel_dir / TIMINGS).as_posix())
        for name in sorted(filenames):
            rel = (rel_dir / name).as_posix()
            if rel not in known and not is_staging_name(name):  # a killed run's claim file is depthkit's too
                unknown.append(rel)
    return unknown
