"""Output folders of multi-frame runs (`batch`, `evaluate`): fresh, staged rerun, resume; frame commits.

The model (documented in the README):
- a **fresh** `--out` (absent or empty) is filled in place, frame by frame; each frame folder is
  assembled in `OUT/.depthkit-work/` and renamed into place whole, and `OUT/manifest.json`
  says `"complete": false` until the end, so a killed run leaves a folder `--resume` continues;
- a **rerun** into a folder depthkit wrote (it has a manifest), without `--resume`, is staged
  beside it (`.OUT.depthkit-staging-PID-XXXX`, `depthkit.io.outfolder.StagedFolder`) and swapped in whole at
  the end; an error, Ctrl-C or
  SIGTERM removes the staging and leaves the old folder byte-identical;
- **`--resume`** continues in place: frames whose folder is complete and whose manifest records
  the same inputs and configuration are skipped and not rewritten;
- a non-empty folder depthkit did not write is refused unless `--overwrite` (then staged).
Leftovers of a killed run (a staging or work folder whose process is gone) are cleaned at the
next start (`depthkit.io.outfolder.recover_stale`); the swap itself is one atomic exchange.
The refusals (empty `--out`, an input's folder, a foreign folder) are `check_output_folder`'s.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from depthkit.errors import DataError, NoSpaceError, UsageError
from depthkit.io.manifest import (
    MANIFEST,
    TIMINGS,
    make_manifest,
    read_manifest,
    write_manifest,
    write_manifest_data,
    write_run_manifest,
)
from depthkit.io.outfolder import hidden_stem
from depthkit.io.text import read_json
from depthkit.runner.worker import WORK_DIR

OWNER = ".depthkit-owner"
#: The run-level files `batch` and `evaluate` write beside their frames once the frames are done (the reporter's
#: and `write_common`'s); the folder's manifest lists them only when the run got that far.
REPORT_FILES = ("per_frame.csv", "failures.csv", "summary.md", "summary.json", "cdf.png", "pipeline.yaml")


def check_report_names(names: Sequence[str], source: Callable[[int], str]) -> None:
    """A one-line DataError, before anything is written, for a `batch` frame whose folder (`OUT/NAME`) would take
    the place of a file the run writes beside its frames (`summary.json`, `manifest.json`, ...): every frame ran,
    then "OUT/per_frame.csv: exists and is not a regular file ... not replaced" left a folder with no manifest.
    `source(i)` names frame i's input file."""
    taken = {*REPORT_FILES, MANIFEST, TIMINGS, WORK_DIR}
    for i, name in enumerate(names):
        if name in taken:
            raise DataError(f"{source(i)}: frame '{name}' would be written to the folder OUT/{name}, the name of a "
                            f"file batch writes beside its frames ({', '.join(sorted(taken))}); rename the frame's "
                            "files")


# -- one frame's folder ----------------------------------------------------------
def batch_row(metrics: dict[str, Any]) -> dict[str, Any]:
    """The per_frame.csv row of a batch frame, from its metrics.json."""
    row = {"frame": metrics.get("frame"), "samples": metrics.get("samples"), "objects": metrics.get("objects"),
           "gt_pixels": metrics.get("gt_pixels")}
    row.update((metrics.get("metrics") or {}).get("final") or {})
    return row


def assemble_frame(frame: Any, folder: Path, spec: Any, inputs: Iterable[Path] | Mapping[str, Any]) -> dict[str, Any]:
    """Write `frame`'s outputs (and timings.json) and then its manifest into `folder`; returns its batch row.

    `inputs`: the frame's input files, or their entries as stat'ed when the frame started (`input_entries`)."""
    from depthkit.io.outputs import write_frame_files

    folder.mkdir(parents=True, exist_ok=True)
    write_frame_files(frame, folder, meshes=spec.meshes, simplify=spec.simplify, **getattr(spec, "outputs", {}))
    metrics = read_json(folder / "metrics.json") or {}
    write_manifest(folder, "frame", inputs, spec.frame_config())
    return batch_row(metrics)


#: The private folders `assembling` made, by path: an open fd of each (its inode cannot be reused while held).
_ASSEMBLING: dict[str, int] = {}


def _made_again(tmp: Path) -> bool:
    """True when `tmp`, made by `assembling`, is no longer that folder: the run's folder was deleted under the
    run, and the frame writer (which makes its folder's parents) made the path again."""
    fd = _ASSEMBLING.get(str(tmp))
    if fd is None:
        return False
    try:
        return not os.path.samestat(os.fstat(fd), os.stat(tmp))
    except OSError:
        return True


def commit_frame(folder: Path, final: Path) -> None:
    """Move an assembled frame folder to `final` in one rename (an older `final` is removed first).

    A DataError instead when the run's folder was deleted while the frame was being written (its private
    folder is not the one `assembling` made): the frame is not put into a folder that is not the run's."""
    if _made_again(folder.parent):
        raise DataError(f"{final.parent}: the folder was deleted or replaced while this run was writing it")
    if final.is_symlink() or final.is_file():
        final.unlink()
    elif final.exists():
        shutil.rmtree(final)
    os.rename(folder, final)


@contextlib.contextmanager
def assembling(root: Path | None, name: str) -> Iterator[Path]:
    """A fresh private path where frame `name` is assembled, removed afterwards (whatever is left in it).

    `ROOT/.depthkit-work/NAME.PID.XXXX/frame` (so a run's leftovers stay inside its own folder
    and name the process that made them), or under the system's temporary folder when `root` is None.
    """
    if root is None:
        tmp = Path(tempfile.mkdtemp(prefix=f"depthkit-{hidden_stem(name)}.{os.getpid()}."))
    else:
        work = Path(root) / WORK_DIR
        work.mkdir(exist_ok=True)  # not its parents: a run folder deleted under the run is not made again
        tmp = Path(tempfile.mkdtemp(prefix=f"{hidden_stem(name)}.{os.getpid()}.", dir=work))  # ≤ 255 bytes
        _ASSEMBLING[str(tmp)] = os.open(tmp, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        yield tmp / "frame"
    except Exception as err:
        from depthkit.io.outfolder import out_of_space

        full = out_of_space(err, tmp)  # before the partial frame is removed and frees the space again
        if full is None or isinstance(err, NoSpaceError):
            raise
        shown = str(Path(root) / name) if root is not None else name
        what = f" ({full.replace(str(tmp / 'frame'), shown)})" if full else ""
        raise NoSpaceError(f"{shown}: no space left on the device while writing it{what}") from None
    finally:
        again = _made_again(tmp)
        shutil.rmtree(tmp, ignore_errors=True)
        fd = _ASSEMBLING.pop(str(tmp), None)
        if fd is not None:
            os.close(fd)
        if again and root is not None:  # what the writer made again of the deleted run folder: empty, removed
            for made in (Path(root) / WORK_DIR, Path(root)):
                with contextlib.suppress(OSError):
                    made.rmdir()


def pack_folder(folder: Path) -> dict[str, bytes]:
    """Every file under `folder` as `{relpath: bytes}` (for workers that hand outputs to the driver)."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def unpack_frame(files: dict[str, bytes], root: Path, name: str) -> None:
    """Write a packed frame folder under `root/.depthkit-work/` and commit it to `root/name`."""
    with assembling(root, name) as folder:
        for rel, data in files.items():
            path = folder / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        commit_frame(folder, root / name)


# -- the run's folder --------------------------------------------------------------
def process_start(pid: int) -> str | None:
    """When process `pid` started (clock ticks since boot, /proc/PID/stat field 22), or None where unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat[stat.rindex(")") + 1:].split()[19]
    except (OSError, ValueError, IndexError):
        return None


def owner_line() -> str:
    """The text of this process's `.depthkit-owner`: its pid and start time (so a reused pid is not taken for it)."""
    return f"{os.getpid()} {process_start(os.getpid()) or ''}".strip() + "\n"


def _owner_pid(folder: Path) -> int:
    """The pid in `folder/.depthkit-owner` (see `owner_in`)."""
    return owner_in(folder / OWNER)


def owner_in(path: Path) -> int:
    """The pid in the `owner_line` file `path` while that process still runs, else -1 (none, unreadable, or the
    pid now belongs to a process that started at another time: the writer was killed and its pid reused). A
    named pipe by that name is none depthkit wrote (reading it waited for ever, in every command whose --out lay
    below it)."""
    from depthkit.io.paths import is_regular

    if not is_regular(path):
        return -1
    try:
        fields = path.read_text().split()
        pid = int(fields[0])
    except (OSError, ValueError, IndexError):
        return -1
    if len(fields) > 1 and process_start(pid) not in (None, fields[1]):
        return -1
    return pid


def running_owner(folder: Path) -> int:
    """The pid of the process writing the run folder `folder` (its `.depthkit-work/.depthkit-owner`), else -1."""
    return _owner_pid(Path(folder) / WORK_DIR)


def _entries(folder: Path) -> list[Path]:
    """What `folder` holds ([] when it cannot be listed)."""
    try:
        return list(folder.iterdir())
    except OSError:
        return []


def check_resumable(out: Path, given: str | os.PathLike) -> None:
    """`--resume` into `out` (named `given` in the line) that holds files but no manifest.json (deleted by hand,
    mid-way or after): a UsageError. It said "folder holds files depthkit did not write" (of its own report files),
    or, with frame folders only, ran every frame again, staged, without a word."""
    from depthkit.io.manifest import unknown_files
    from depthkit.io.outfolder import is_staging_name

    if not out.is_dir() or (out / MANIFEST).exists():
        return  # none yet (a fresh run), or a manifest: resumed, or a broken one refused by check_output_folder
    if not any(not is_staging_name(e.name) and e.name != WORK_DIR for e in _entries(out)):
        return  # empty: a fresh run
    again = "again without --resume" + (" with --overwrite" if unknown_files(out) else "")
    raise UsageError(f"--resume: --out {given} holds no {MANIFEST} (deleted?), so there is no run to continue and "
                     f"its frames cannot be told to be this run's; run it {again} to write every frame afresh, or "
                     "choose another folder")


class RunFolder:
    """The output folder of one multi-frame run; `work` is where this run writes.

    `open()` picks the mode ("fresh", "staged" or "resume") and prepares `work`;
    `finish()` marks the folder complete (and swaps a staged run in); `abort()` removes a
    staging folder (the old contents stay) or leaves a fresh/resumed folder partial.
    `protected_files` (e.g. the pipeline file) and `protected_trees` (the dataset) may not be
    inside, or hold, `--out`.
    """

    def __init__(self, out: str | Path, kind: str, resume: bool = False, overwrite: bool = False,
                 protected_files: Iterable[str | Path] = (), protected_trees: Iterable[str | Path] = ()) -> None:
        self.kind = kind
        self.resume = resume
        self.overwrite = overwrite
        if str(out).strip() == "":
            raise UsageError("--out: empty path; give the folder to write to")
        from depthkit.io.outfolder import physical

        self.out = physical(out)  # `L/../x` where the kernel puts it, as the checks of --out see it
        self.given = out
        self.files = [p for p in protected_files if p]
        self.trees = [p for p in protected_trees if p]
        self.work: Path = self.out
        self.mode = ""
        self.created = False
        self.claimed = False
        self._held: int | None = None  # an open fd of `work` once open: its inode cannot be reused while held
        self.staged: Any = None

    # -- opening ---------------------------------------------------------------------
    def open(self, config: dict[str, Any], inputs: dict[str, Any]) -> Path:
        """Claim `--out` (see `depthkit.io.outfolder.claim_folder`: of runs that start at once, one wins; the
        claim lasts until `finish` or `abort`), pick the mode and prepare `work`; returns `work`."""
        from depthkit.io.outfolder import check_writable_parent, claim_folder

        # the claim file goes beside --out: a read-only place was "cannot write beside it (….depthkit-claim: …)", exit 1
        check_writable_parent(self.given, "--out")
        from depthkit.signals import signals_blocked

        with signals_blocked():  # a Ctrl-C between the claim and its record left the claim file beside --out
            claim_folder(self.out, f"--out {self.given}")
            self.claimed = True
        try:
            return self._open(config, inputs)
        except BaseException:
            self.abort()
            raise

    def _open(self, config: dict[str, Any], inputs: dict[str, Any]) -> Path:
        from depthkit.io.outfolder import StagedFolder, check_output_folder, pid_alive, recover_stale

        out = self.out
        recover_stale(out)
        work = out / WORK_DIR
        if work.is_dir() and not pid_alive(_owner_pid(work)):
            shutil.rmtree(work, ignore_errors=True)  # a killed run's half-assembled frames
        busy = _owner_pid(work)
        if busy != os.getpid() and pid_alive(busy):
            raise DataError(f"--out {self.given}: another depthkit process (pid {busy}) is writing this folder")
        if self.resume:
            check_resumable(out, self.given)
        check_output_folder(self.given, self.files, self.trees, overwrite=self.overwrite)
        man = read_manifest(out) if out.is_dir() else None
        if out.is_dir() and any(out.iterdir()):
            if man is not None and self.resume:
                if man.get("kind") != self.kind:
                    raise UsageError(f"--resume: {self.given} holds a '{man.get('kind')}' run, not '{self.kind}'")
                self.mode = "resume"
            else:
                self.mode = "staged"
        else:
            self.mode = "fresh"
        try:
            if self.mode == "staged":
                self.staged = StagedFolder(out, kind=self.kind, manifest=False,  # known to abort() before it exists
                                           shown=f"--out {self.given}")
                self.work = self.staged.open().path
            else:
                self.created = not out.exists()
                out.mkdir(parents=True, exist_ok=True)
                self.work = out
            (self.work / WORK_DIR).mkdir(exist_ok=True)
            (self.work / WORK_DIR / OWNER).write_text(owner_line())
            write_manifest_data(self.work, make_manifest(self.kind, {}, inputs, config, complete=False))
            self._held = os.open(self.work, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        except (OSError, DataError) as err:  # atomic writes raise DataError (naming their file) from the OSError
            self.abort()
            cause = err if isinstance(err, OSError) else err.__cause__
            why = (cause.strerror or str(cause)) if isinstance(cause, OSError) else str(err)
            raise DataError(f"--out {self.given}: cannot write there ({why})") from None
        return self.work

    # -- closing ---------------------------------------------------------------------
    def in_place(self) -> bool:
        """True while `work` is still the folder `open` prepared (not deleted, renamed or replaced under the run)."""
        if self._held is None:
            return True
        try:
            return os.path.samestat(os.fstat(self._held), os.stat(self.work))
        except OSError:
            return False

    def check_in_place(self, frame_dirs: Iterable[str] = ()) -> None:
        """A one-line DataError when `work` was deleted, moved or replaced while the run was writing it, or one of
        `frame_dirs` (frames this run finished) is gone: the run would otherwise write the rest into a new folder,
        or report frames that are no longer there, and call the folder complete."""
        if not self.in_place():
            where = "the folder" if self.staged is None else "the staging folder beside it"
            raise DataError(f"--out {self.given}: {where} was deleted or replaced while this run was writing it; "
                            f"the run stopped (run it again)")
        gone = [d for d in frame_dirs if not (self.work / d / MANIFEST).is_file()]
        if gone:
            more = f" and {len(gone) - 1} more" if len(gone) > 1 else ""
            again = "rerun with --resume to write them again" if self.staged is None else "run it again"
            raise DataError(f"--out {self.given}: the frame folder {gone[0]}{more}, written by this run, was deleted "
                            f"while the run went on; {again}")

    def finish(self, config: dict[str, Any], inputs: dict[str, Any], frame_dirs: Iterable[str]) -> None:
        """Write the complete manifest (last) and, for a staged run, swap the folder in."""
        from depthkit.signals import signals_blocked

        self.check_in_place()
        shutil.rmtree(self.work / WORK_DIR, ignore_errors=True)
        frame_dirs = list(frame_dirs)
        if self.mode == "resume":
            self.drop_stale_frames(frame_dirs)
        with signals_blocked():
            write_run_manifest(self.work, self.kind, inputs, config, frame_dirs)
            if self.staged is not None:
                self.staged.commit()
                self.work = self.out
            self.mode = "done"
            self.release()

    def release(self) -> None:
        """Give up the claim on `--out` (once; see `open`)."""
        from depthkit.io.outfolder import release_folder

        if self._held is not None:
            os.close(self._held)
            self._held = None
        if self.claimed:
            self.claimed = False
            release_folder(self.out)

    def explain(self, exc: BaseException) -> NoSpaceError | None:
        """A one-line error for a run-level write that failed for want of space (call before `abort`), else None."""
        from depthkit.io.outfolder import out_of_space
        from depthkit.runner.run import FrameFailed

        if not isinstance(exc, Exception) or isinstance(exc, (NoSpaceError, FrameFailed)):
            return None  # a failed frame's line already says why
        full = out_of_space(exc, self.work)
        if full is None:
            return None
        head = f"--out {self.given}: "
        full = full.replace(str(self.work), str(self.given)).removeprefix(head)  # open()'s own line names --out too
        what = f" ({full})" if full else ""
        return NoSpaceError(f"{head}no space left on the device while writing it{what}")

    def abort(self) -> None:
        """After an error or a signal: drop a staging folder; a fresh/resumed folder stays partial. Then the claim
        is released; an abort after that touches nothing (the folder may be another run's by then)."""
        if not self.claimed:
            return
        if not self.in_place():  # deleted or replaced under the run: what is there now is not this run's
            self.mode = "lost"
        elif self.mode == "staged" and self.staged is not None:
            self.staged.discard()
        elif self.mode in ("fresh", "resume"):
            shutil.rmtree(self.work / WORK_DIR, ignore_errors=True)
            self.drop_unlisted_reports()
            if self.mode == "fresh" and {p.name for p in _entries(self.out)} <= {MANIFEST}:
                (self.out / MANIFEST).unlink(missing_ok=True)  # nothing finished: leave no trace
                if self.created:
                    self.out.rmdir()
                self.mode = "nothing"
        self.release()

    def drop_unlisted_reports(self) -> None:
        """A fresh or resumed folder left partial: remove the report files the run wrote before it failed (a full
        disk, a file-size limit, a signal while writing them) that its manifest does not list, so `--resume`
        does not refuse them as files depthkit did not write."""
        man = read_manifest(self.work)
        listed = set(man["files"]) if man is not None else set()
        for name in REPORT_FILES:
            path = self.work / name
            if name not in listed and path.is_file() and not path.is_symlink():
                with contextlib.suppress(OSError):
                    path.unlink()

    def drop_stale_frames(self, frame_dirs: list[str]) -> None:
        """A resumed run: remove the frame folders of frames this run no longer has (e.g. a smaller --limit),
        so the folder holds what a clean run would write. Only folders with a frame manifest are removed."""
        keep = set(frame_dirs)
        parents = {str(Path(d).parent) for d in frame_dirs} or {"." if self.kind == "batch" else "frames"}
        for parent in parents:
            base = self.work / parent
            if not base.is_dir():
                continue
            for entry in sorted(base.iterdir()):
                rel = entry.relative_to(self.work).as_posix()
                if rel in keep or entry.name.startswith(".") or not entry.is_dir() or entry.is_symlink():
                    continue
                man = read_manifest(entry)
                if man is not None and man.get("kind") == "frame":
                    shutil.rmtree(entry, ignore_errors=True)

    def remove_frame(self, name: str) -> None:
        """Drop an outdated frame folder (its frame failed in this run)."""
        path = self.work / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
            if path.parent != self.work:  # evaluate's frames/ left empty: no folder depthkit leaves (unknown_files)
                with contextlib.suppress(OSError):
                    path.parent.rmdir()
