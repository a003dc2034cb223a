"""Output folders: checked before work, staged beside --out, swapped in whole, nothing left on failure."""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
from pathlib import Path

import pytest

from depthkit.errors import DataError, UsageError
from depthkit.io import outfolder
from depthkit.io.manifest import MANIFEST, read_manifest, unknown_files
from depthkit.io.outfolder import StagedFolder, check_output_folder, prepare_output, recover_stale, stage_subfolder


def tree_hash(root: Path) -> dict[str, str]:
    """{relative path: sha256} of every file (and '/' for folders) under `root`, hidden ones included."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        out[rel] = "/" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def make_readonly(path: Path) -> None:
    """Make a folder unwritable, also for root (immutable attribute); skip where that is impossible."""
    if os.geteuid() != 0:
        path.chmod(0o555)
        return
    if subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode != 0:
        pytest.skip("running as root without chattr: cannot make a folder read-only")


def undo_readonly(path: Path) -> None:
    if os.geteuid() == 0:
        subprocess.run(["chattr", "-i", str(path)], capture_output=True)
    else:
        path.chmod(0o755)


def write_run(out: Path, files: dict[str, str], **kw) -> Path:
    with prepare_output(out, **kw) as staged:
        for rel, text in files.items():
            (staged.path / rel).parent.mkdir(parents=True, exist_ok=True)
            (staged.path / rel).write_text(text)
    return out


def staging_left(parent: Path) -> list[str]:
    return [p.name for p in parent.iterdir() if outfolder.is_staging_name(p.name)]


def test_fresh_folder_gets_files_and_manifest(tmp_path) -> None:
    inp = tmp_path / "in" / "rgb.png"
    inp.parent.mkdir()
    inp.write_bytes(b"x" * 10)
    out = write_run(tmp_path / "a" / "b" / "out", {"depth.png": "d", "objects/o.ply": "m", "timings.json": "{}"},
                    inputs=[inp], config={"seed": 0})
    m = read_manifest(out)
    assert m["kind"] == "run" and m["config"] == {"seed": 0}
    assert set(m["files"]) == {"depth.png", "objects/o.ply"}  # timings.json is never hashed
    assert m["files"]["depth.png"] == {"sha256": hashlib.sha256(b"d").hexdigest(), "bytes": 1}
    assert m["inputs"][str(inp)]["bytes"] == 10
    assert staging_left(out.parent) == []
    assert oct(out.stat().st_mode & 0o777) != oct(0o700)  # not mkdtemp's private mode


def test_rerun_replaces_a_depthkit_folder_as_a_whole(tmp_path) -> None:
    out = write_run(tmp_path / "out", {"error.png": "old", "objects/o1.ply": "a", "objects/o2.ply": "b"})
    write_run(out, {"depth.png": "new"})
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == ["depth.png", MANIFEST]
    assert staging_left(tmp_path) == []


def test_refuses_a_folder_depthkit_did_not_write(tmp_path) -> None:
    out = tmp_path / "photos"
    out.mkdir()
    (out / "holiday.jpg").write_text("irreplaceable")
    with pytest.raises(UsageError, match="did not write .*holiday.jpg.*--overwrite"):
        prepare_output(out)
    write_run(out, {"depth.png": "d"}, overwrite=True)
    assert not (out / "holiday.jpg").exists()


def test_a_broken_manifest_is_named_as_the_reason(tmp_path) -> None:
    out = write_run(tmp_path / "out", {"depth.png": "d"})
    (out / MANIFEST).write_text("{cut sho")
    with pytest.raises(UsageError, match=r"depth.png and 1 more\); .*manifest.json is not a valid depthkit manifest"):
        prepare_output(out)
    assert (out / "depth.png").read_text() == "d"


def test_refuses_a_depthkit_folder_with_a_user_file_added(tmp_path) -> None:
    out = write_run(tmp_path / "out", {"depth.png": "d"})
    (out / "notes.txt").write_text("mine")
    with pytest.raises(UsageError, match="notes.txt"):
        prepare_output(out)


def test_empty_folder_and_nested_manifests_are_fine(tmp_path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    write_run(empty, {"a.txt": "a"})
    batch = tmp_path / "batch"
    batch.mkdir()
    write_run(batch / "f1", {"depth.png": "1"}, kind="frame")  # a resumable batch killed before its own manifest
    assert unknown_files(batch) == []
    (batch / "f1" / "stray.txt").write_text("?")
    assert unknown_files(batch) == ["f1/stray.txt"]


@pytest.mark.parametrize("out,needle", [("", "empty path"), ("   ", "empty path")])
def test_refuses_empty_out(out, needle) -> None:
    with pytest.raises(UsageError, match=needle):
        check_output_folder(out)


def test_refuses_out_holding_an_input(tmp_path) -> None:
    frame = tmp_path / "captures" / "room"
    frame.mkdir(parents=True)
    rgb = frame / "rgb.png"
    rgb.write_bytes(b"png")
    for out in (frame, frame.parent, tmp_path):
        with pytest.raises(UsageError, match="input .*rgb.png"):
            check_output_folder(out, inputs=[rgb])
    link = tmp_path / "link"
    link.symlink_to(frame)
    with pytest.raises(UsageError, match="rgb.png"):
        check_output_folder(link, inputs=[rgb])
    check_output_folder(frame / "out", inputs=[rgb])  # a folder below the inputs is fine


def test_out_inside_an_input_tree_must_be_new_or_depthkit_s(tmp_path) -> None:
    """The rule of `run` for an input's folder holds for a dataset too: inside is fine, being or holding it is not;
    inside a dataset a folder with other files may be the dataset's own, so --overwrite does not replace it."""
    data = tmp_path / "data"
    (data / "rgb").mkdir(parents=True)
    (data / "rgb" / "0001.png").write_bytes(b"png")
    check_output_folder(data / "results", trees=[data])
    check_output_folder(tmp_path / "results", trees=[data])
    for out in (data, tmp_path):
        with pytest.raises(UsageError, match="would replace the input folder"):
            check_output_folder(out, trees=[data], overwrite=True)
    with pytest.raises(UsageError, match="lies inside the input folder .* even --overwrite"):
        check_output_folder(data / "rgb", trees=[data], overwrite=True)


def test_refuses_the_current_folder_and_home_even_with_overwrite(tmp_path, monkeypatch) -> None:
    here = tmp_path / "work"
    here.mkdir()
    monkeypatch.chdir(here)
    for out in (".", str(here), str(tmp_path)):
        with pytest.raises(UsageError, match="current folder"):
            check_output_folder(out, overwrite=True)
    check_output_folder("sub", overwrite=True)
    monkeypatch.chdir(tmp_path.parent)
    with pytest.raises(UsageError, match="home folder"):
        check_output_folder(os.path.expanduser("~"), overwrite=True)


def test_refuses_a_file_or_a_path_through_a_file(tmp_path) -> None:
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(UsageError, match="exists and is not a folder"):
        check_output_folder(f)
    with pytest.raises(UsageError, match="file.txt is a file"):
        check_output_folder(f / "sub")


def test_refuses_unwritable_places_before_work(tmp_path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    make_readonly(ro)
    try:
        with pytest.raises(UsageError, match="cannot write in"):
            check_output_folder(ro / "out")
    finally:
        undo_readonly(ro)
    out = write_run(tmp_path / "out", {"objects/o.ply": "a"})
    make_readonly(out / "objects")
    try:
        with pytest.raises(UsageError, match="objects is not writable"):
            check_output_folder(out)
    finally:
        undo_readonly(out / "objects")


@pytest.mark.parametrize("error", [DataError("disk full"), KeyboardInterrupt()])
def test_failure_leaves_previous_contents_byte_identical(tmp_path, error) -> None:
    out = write_run(tmp_path / "out", {"depth.png": "old", "objects/o.ply": "mesh"})
    before = tree_hash(tmp_path)
    with pytest.raises(type(error)), prepare_output(out) as staged:
        (staged.path / "depth.png").write_text("new")
        raise error
    assert tree_hash(tmp_path) == before


def test_failure_on_a_fresh_path_leaves_nothing(tmp_path) -> None:
    with pytest.raises(DataError), prepare_output(tmp_path / "a" / "b" / "out"):
        raise DataError("boom")
    assert list(tmp_path.iterdir()) == []  # the parents it created are gone too


def test_fallback_swap_without_renameat2(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(outfolder, "_exchange", lambda a, b: False)
    out = write_run(tmp_path / "out", {"a.txt": "1"})
    write_run(out, {"b.txt": "2"})
    assert sorted(p.name for p in out.iterdir()) == ["b.txt", MANIFEST]
    assert staging_left(tmp_path) == []


def test_stale_folders_of_a_killed_run_are_cleared(tmp_path) -> None:
    out = write_run(tmp_path / "out", {"a.txt": "1"})
    dead = 2 ** 22 + 12345  # above pid_max's default: no such process
    stale = tmp_path / f".out.depthkit-staging-{dead}-0123abcd"
    stale.mkdir()
    (stale / "depth.png").write_text("half")
    alive = tmp_path / f".out.depthkit-staging-{os.getpid()}-0123abcd"
    alive.mkdir()
    foreign = tmp_path / ".out.depthkit-staging-notours"
    foreign.mkdir()
    write_run(out, {"a.txt": "2"})
    assert not stale.exists() and alive.exists() and foreign.exists()
    # killed between the two renames of the fallback swap: the previous folder comes back
    old = tmp_path / f".out.depthkit-old-{dead}-0123abcd"
    out.rename(old)
    assert recover_stale(out) == [old]
    assert (out / "a.txt").read_text() == "2"


def test_a_long_valid_out_name_is_staged_and_its_leftovers_found(tmp_path) -> None:
    """A 250-byte name is a valid folder name, but `.<name>.depthkit-staging-<pid>-<hex>` is not: the hidden
    siblings use `hidden_stem` (head + digest), and `recover_stale` looks for the same stem."""
    from depthkit.io.outfolder import STAGING_TAG, hidden_stem

    name = "o" * 250
    assert hidden_stem("out") == "out" and hidden_stem(name) == hidden_stem(name) != name
    assert len(f".{hidden_stem(name)}{STAGING_TAG}{2 ** 22}-0123abcd".encode()) <= 255
    out = write_run(tmp_path / name, {"a.txt": "1"})
    dead = 2 ** 22 + 12345
    stale = tmp_path / f".{hidden_stem(name)}{STAGING_TAG}{dead}-0123abcd"
    stale.mkdir()
    write_run(out, {"a.txt": "2"})  # a rerun: staged beside it, swapped in
    assert (out / "a.txt").read_text() == "2" and not stale.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
    wide = "é" * 127  # 254 bytes: the head is cut at a character, not inside one
    assert hidden_stem(wide).encode().decode() == hidden_stem(wide) and hidden_stem(wide).startswith("é")


def test_subfolder_is_written_atomically_inside_a_run_folder(tmp_path) -> None:
    run = tmp_path / "batch"
    run.mkdir()
    with stage_subfolder(run, "0001", inputs=[], config={"seed": 1}) as sub:
        (sub.path / "depth.png").write_text("a")
    assert read_manifest(run / "0001")["kind"] == "frame"
    with pytest.raises(DataError), stage_subfolder(run, "0001") as sub:
        (sub.path / "depth.png").write_text("b")
        raise DataError("frame failed")
    assert (run / "0001" / "depth.png").read_text() == "a"
    assert sorted(p.name for p in run.iterdir()) == ["0001"]
    with pytest.raises(UsageError):
        stage_subfolder(run, "../x")


def test_symlinked_out_keeps_the_link(tmp_path) -> None:
    real = write_run(tmp_path / "real", {"a.txt": "1"})
    link = tmp_path / "link"
    link.symlink_to(real)
    write_run(link, {"b.txt": "2"})
    assert link.is_symlink() and (real / "b.txt").exists() and not (real / "a.txt").exists()


def test_staged_folder_path_needs_open(tmp_path) -> None:
    with pytest.raises(RuntimeError, match="before open"):
        _ = StagedFolder(tmp_path / "x").path
    assert json.loads((write_run(tmp_path / "y", {}) / MANIFEST).read_text())["files"] == {}


def test_a_signal_while_the_manifest_hashes_the_files_discards_the_staging(tmp_path) -> None:
    """SIGTERM during commit's manifest (sha256 of every file, before the swap): no staging left, old folder kept."""
    import signal
    import threading

    from depthkit.signals import Interrupted, handle_signals

    out = tmp_path / "out"
    write_run(out, {"a.txt": "old"})
    before = tree_hash(tmp_path)
    previous = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        with pytest.raises(Interrupted), handle_signals(), prepare_output(out) as staged:
            with open(staged.path / "big.bin", "wb") as fh:
                fh.truncate(256 * 2**20)  # sparse: no disk, but hashing reads 256 MiB of zeros
            threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGTERM)).start()
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert staging_left(tmp_path) == []
    assert tree_hash(tmp_path) == before


def test_busy_writer_asks_the_train_lock_not_only_its_pid(tmp_path) -> None:
    """A killed `train` leaves `.depthkit-lock` behind; once its pid belongs to an unrelated live process, a folder
    inside the training folder is still free (the flock is released). A held lock keeps it busy."""
    import sys

    folder = tmp_path / "train"
    folder.mkdir()
    lock = folder / outfolder.LOCK_NAME
    lock.write_text(f"{os.getppid()}\n")  # a live process that holds no lock: the killed run's reused pid
    assert outfolder.busy_writer(folder / "eval") is None
    check_output_folder(folder / "eval")
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDWR); "
         "fcntl.flock(fd, fcntl.LOCK_EX); os.ftruncate(fd, 0); os.write(fd, f'{os.getpid()}\\n'.encode()); "
         "print('held', flush=True); time.sleep(60)", str(lock)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "held\n"
        assert outfolder.busy_writer(folder / "eval") == (folder, holder.pid)
        with pytest.raises(DataError, match=f"another depthkit process \\(pid {holder.pid}\\)"):
            check_output_folder(folder / "eval")
    finally:
        holder.kill()
        holder.wait()


def test_a_claim_is_exclusive_reentrant_and_a_killed_holders_claim_is_free(tmp_path) -> None:
    """`claim_folder`: a second process is refused (DataError naming the folder and the holder's pid) while the
    first holds it, the holder may claim again (a staged rerun), and the claim file that kill -9 leaves behind
    is free and is no file "depthkit did not write" in the folder around it."""
    import signal
    import sys

    target = tmp_path / "parent" / "out"
    code = ("import sys, time; from depthkit.io.outfolder import claim_folder; claim_folder(sys.argv[1], 'OUT'); "
            "print('held', flush=True); time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(target)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "held\n"
        claim = outfolder.claim_path(target)
        assert claim == tmp_path / "parent" / ".out.depthkit-claim" and claim.is_file()
        with pytest.raises(DataError, match=f"^OUT: another depthkit process \\(pid {holder.pid}\\) is writing"):
            outfolder.claim_folder(target, "OUT")
        assert outfolder.busy_writer(target / "sub") == (target, holder.pid)
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
    assert claim.is_file() and outfolder.busy_writer(target) is None
    assert unknown_files(tmp_path / "parent") == []
    outfolder.claim_folder(target, "OUT")
    outfolder.claim_folder(target, "OUT")  # re-entrant
    outfolder.release_folder(target)
    assert claim.is_file()
    outfolder.release_folder(target)
    assert not claim.exists() and list((tmp_path / "parent").iterdir()) == []
    fresh = tmp_path / "new" / "deeper" / "out"
    outfolder.claim_folder(fresh, "OUT")
    outfolder.release_folder(fresh)
    assert not (tmp_path / "new").exists()  # the parents it made, removed again (nothing was written there)
