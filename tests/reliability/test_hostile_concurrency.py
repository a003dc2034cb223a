"""Concurrent and interrupted runs into one `--out`, with real processes. The SIGTERM-then-`--resume` case (two
workers, a fresh folder) held before and is pinned here; each other case was a defect before:

- two or more `batch` (or `evaluate`, `fuse`, `run`) started into the same `--out` in the same instant all
  passed the folder's owner check: fresh runs interleaved their frames in one folder (one failed with "Directory
  not empty" on a frame another had renamed in, another with "cannot write there (No such file or directory)",
  the others said exit 0), and staged reruns each swapped their folder in, each saying it wrote the results that
  the next swap replaced. Now each run claims its `--out` (an flock on `.NAME.depthkit-claim` beside it, held
  until the run ends; the kernel drops it when a run is killed) and the losers are one line, exit 1, naming the
  folder and the winner's pid;
- `--out` deleted while a batch ran: the frame writer made it again (with its parents) and the run wrote the
  remaining frames into it, exit 0, its first frames gone; replaced by a file: an OSError line from the clean-up
  ("Not a directory"); a finished frame folder deleted mid-run: exit 0 with summary.json and per_frame.csv
  counting it and the manifest marking the folder complete. Now each is one line, exit 1, and nothing is made
  again or changed at `--out` (a deleted frame: the folder stays partial, `--resume` writes it again);
- `batch --out P --overwrite` (or `--resume`) while another batch wrote P/sub replaced (or resumed) P under it.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cases import child_env
from tiny_inputs import write_gradient_frames, write_sequence

from depthkit.io.manifest import changed_files, read_manifest

HERE = Path(__file__).resolve().parent
LINEAR = "- {stage: predict, plugin: linear}\n"
BUSY = re.compile(r"^depthkit: error: --out (\S+): (?:is the folder )?another depthkit process \(pid (\d+)\) is "
                  r"writing")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """frames/ (4 tiny frames), seq/seq (a 3-frame TUM sequence), linear.yaml."""
    root = tmp_path_factory.mktemp("hostile-concurrency")
    write_gradient_frames(root / "frames", 4)
    write_sequence(root / "seq")
    (root / "linear.yaml").write_text(LINEAR)
    return root


def batch_args(inputs: Path, out: Path, *extra: str, dataset: str = "frames") -> list[str]:
    return ["-q", "batch", str(inputs / "linear.yaml"), "--dataset", str(inputs / dataset), "--out", str(out),
            "--no-meshes", *extra]


def fuse_args(inputs: Path, out: Path) -> list[str]:
    return ["-q", "fuse", str(inputs / "linear.yaml"), "--dataset", str(inputs / "seq" / "seq"), "--poses", "dataset",
            "--out", str(out)]


def depthkit(*args: str | Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "depthkit.cli.main", *map(str, args)], capture_output=True,
                          text=True, env=child_env(), timeout=timeout)


def race(commands: list[list[str]], barrier: Path) -> list[tuple[int, str, int]]:
    """Start every command (held at its folder claim by claim_racer.py), release them at once; (code, stderr, pid)."""
    procs = [subprocess.Popen([sys.executable, str(HERE / "claim_racer.py"), str(barrier), *cmd],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=child_env())
             for cmd in commands]
    try:
        deadline = time.monotonic() + 90  # every racer has read its inputs and waits at its claim
        while time.monotonic() < deadline and any(p.poll() is None and not Path(f"{barrier}.{p.pid}").exists()
                                                  for p in procs):
            time.sleep(0.02)
        barrier.touch()
        return [(p.wait(timeout=120), p.stderr.read(), p.pid) for p in procs]  # type: ignore[union-attr]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()


def one_winner(results: list[tuple[int, str, int]], out: Path) -> None:
    """Exactly one run finished; every other one is one line, exit 1, naming `out` and the winner's pid."""
    winners = [pid for code, _, pid in results if code == 0]
    assert len(winners) == 1, results
    for code, err, pid in results:
        if pid == winners[0]:
            continue
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code == 1 and len(lines) == 1, (code, err)
        m = BUSY.match(lines[0])
        assert m and m.group(1) == str(out) and int(m.group(2)) == winners[0], lines[0]


def digest(folder: Path) -> dict[str, str]:
    """{relpath: sha256} of every file under `folder` but timings.json (its seconds differ run to run)."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "timings.json"}


def nothing_beside(out: Path) -> None:
    """No staging folder, claim file or other leftover beside `out`."""
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}")] == []


@pytest.fixture(scope="module")
def clean(inputs, tmp_path_factory) -> Path:
    """A batch run of the 4 frames, alone."""
    out = tmp_path_factory.mktemp("clean") / "batch"
    done = depthkit(*batch_args(inputs, out))
    assert done.returncode == 0, done.stderr
    return out


# -- claims --------------------------------------------------------------------------------------------------
def test_three_batches_into_one_new_out_at_once_leave_one_whole_run(inputs, clean, tmp_path) -> None:
    out = tmp_path / "batch"
    one_winner(race([batch_args(inputs, out)] * 3, tmp_path / "go"), out)
    assert digest(out) == digest(clean)
    nothing_beside(out)


def test_two_resumes_into_one_folder_at_once_one_runs(inputs, clean, tmp_path) -> None:
    """Two `--resume` of a 2-frame run (each would run the other 2 frames) into one folder (staged reruns race as
    the fuses below do)."""
    out = tmp_path / "batch"
    done = depthkit(*batch_args(inputs, out, "--limit", "2"))
    assert done.returncode == 0, done.stderr
    results = race([batch_args(inputs, out, "--resume")] * 2, tmp_path / "go")
    one_winner(results, out)
    assert digest(out) == digest(clean)
    nothing_beside(out)


def test_two_fuses_into_one_out_at_once_one_swaps_in(inputs, tmp_path) -> None:
    out = tmp_path / "fused"
    one_winner(race([fuse_args(inputs, out)] * 2, tmp_path / "go"), out)
    assert read_manifest(out)["kind"] == "fuse" and changed_files(out) == []
    nothing_beside(out)


def test_a_killed_runs_claim_is_taken_over(inputs, clean, tmp_path) -> None:
    """While the batch runs (stopped by SIGSTOP, so surely mid-run) a second one is refused; once it is killed
    (kill -9 leaves its claim file behind), `--resume` takes the folder over and finishes it."""
    out = tmp_path / "batch"
    first = subprocess.Popen([sys.executable, "-m", "depthkit.cli.main", *batch_args(inputs, out)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=child_env())
    try:
        claim = tmp_path / ".batch.depthkit-claim"
        deadline = time.monotonic() + 60
        while first.poll() is None and time.monotonic() < deadline and not (out / "manifest.json").is_file():
            time.sleep(0.005)
        os.kill(first.pid, signal.SIGSTOP)
        assert claim.read_text().split()[0] == str(first.pid)
        done = depthkit(*batch_args(inputs, out, "--resume"))
        assert done.returncode == 1 and BUSY.match(done.stderr.strip()), done.stderr
        assert int(BUSY.match(done.stderr.strip()).group(2)) == first.pid  # type: ignore[union-attr]
    finally:
        first.kill()
        first.wait(timeout=30)
    assert claim.is_file()  # what kill -9 leaves: nobody holds it
    done = depthkit(*batch_args(inputs, out, "--resume"))
    assert done.returncode == 0, done.stderr
    assert digest(out) == digest(clean)
    nothing_beside(out)


# -- --out changed under a run -------------------------------------------------------------------------------
def stopped_mid_run(inputs: Path, out: Path, *extra: str) -> subprocess.Popen:
    """A 12-frame batch into `out`, stopped (SIGSTOP) once its frame 0001 is in place."""
    args = batch_args(inputs, out, *extra, dataset="frames12")
    proc = subprocess.Popen([sys.executable, "-m", "depthkit.cli.main", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=child_env())
    deadline = time.monotonic() + 60
    while proc.poll() is None and time.monotonic() < deadline and not (out / "0001" / "manifest.json").is_file():
        time.sleep(0.002)
    os.kill(proc.pid, signal.SIGSTOP)
    assert proc.poll() is None and not (out / "0011").exists(), "the batch ended before it could be stopped"
    return proc


def resumed(proc: subprocess.Popen) -> tuple[int, str]:
    os.kill(proc.pid, signal.SIGCONT)
    err = proc.communicate(timeout=120)[1]
    return proc.returncode, err


@pytest.fixture(scope="module")
def frames12(inputs) -> Path:
    return write_gradient_frames(inputs / "frames12", 12)


def gone_line(code: int, err: str, out: Path, needle: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 1 and len(lines) == 1 and lines[0].startswith(f"depthkit: error: --out {out}: "), (code, err)
    assert needle in lines[0] and "Traceback" not in err, lines[0]


@pytest.mark.parametrize("replace", [False, True])
def test_out_deleted_or_replaced_by_a_file_mid_run_is_one_line_and_not_made_again(inputs, frames12, tmp_path,
                                                                                   replace) -> None:
    """Before: the run made the folder again (its frame writer made missing parents), wrote the rest of the
    frames into it and ended with exit 0, a "complete" folder without the first frames; a file put in its place
    was an internal error of the frame writer or replaced."""
    out = tmp_path / "batch"
    proc = stopped_mid_run(inputs, out)
    try:
        import shutil

        shutil.rmtree(out)
        if replace:
            out.write_text("mine\n")
    finally:
        code, err = resumed(proc)
    gone_line(code, err, out, "the folder was deleted or replaced while this run was writing it")
    assert (out.read_text() == "mine\n") if replace else not out.exists()
    nothing_beside(out)


def test_a_finished_frame_deleted_mid_run_is_one_line_and_resume_writes_it_again(inputs, frames12, tmp_path):
    """Before: exit 0, summary.json and per_frame.csv counting the deleted frame as completed, the manifest
    marking the folder complete without it."""
    import shutil

    out = tmp_path / "batch"
    proc = stopped_mid_run(inputs, out)
    try:
        shutil.rmtree(out / "0000")
    finally:
        code, err = resumed(proc)
    gone_line(code, err, out, "the frame folder 0000, written by this run, was deleted while the run went on; "
                              "rerun with --resume")
    assert read_manifest(out)["complete"] is False
    done = depthkit(*batch_args(inputs, out, "--resume", dataset="frames12"))
    assert done.returncode == 0, done.stderr
    frames = [f"{i:04d}" for i in range(12)]
    assert sorted(p.name for p in out.iterdir() if p.name.isdigit()) == frames
    assert all(changed_files(out / name) == [] for name in frames)
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["completed"], summary["failed"], summary["not_run"]) == (12, [], [])
    assert (out / "failures.csv").read_text().splitlines() == ["frame,stage,reason"]


def test_sigterm_mid_batch_with_two_workers_is_one_line_and_resume_finishes_it(inputs, frames12, tmp_path):
    """A fresh folder stopped by SIGTERM keeps its finished frames, marked partial; `--resume` runs only the rest
    and the folder then holds every frame once, with failures.csv and summary.json agreeing."""
    out = tmp_path / "batch"
    proc = stopped_mid_run(inputs, out, "--jobs", "2")
    os.kill(proc.pid, signal.SIGTERM)  # delivered once it runs again
    code, err = resumed(proc)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 143 and len(lines) == 1, (code, err)
    assert lines[0] == (f"depthkit: error: interrupted by SIGTERM; the finished frames stay in {out} (marked "
                        f"partial); rerun with --resume to continue")
    assert read_manifest(out)["complete"] is False and not (out / ".depthkit-work").exists()
    kept = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("*/manifest.json")}
    assert kept and len(kept) < 12
    done = depthkit(*batch_args(inputs, out, "--resume", dataset="frames12"))
    assert done.returncode == 0, done.stderr
    assert {p.parent.name: p.stat().st_mtime_ns for p in out.glob("*/manifest.json") if p.parent.name in kept} == kept
    frames = [f"{i:04d}" for i in range(12)]
    assert sorted(p.name for p in out.iterdir() if p.name.isdigit()) == frames
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["completed"], summary["failed"], summary["not_run"]) == (12, [], [])
    assert [r["frame"] for r in summary["per_frame"]] == frames
    assert (out / "failures.csv").read_text().splitlines() == ["frame,stage,reason"]
    assert json.loads((out / "timings.json").read_text())["skipped"] == len(kept)
    nothing_beside(out)


def test_a_folder_holding_one_another_run_is_writing_is_not_replaced(inputs, clean, frames12, tmp_path) -> None:
    """Before: `batch --out P --overwrite` (or `--resume`) while a batch wrote P/sub replaced P as a whole (or
    resumed it), taking P/sub from under the running batch; only the checks of folders at or above --out
    asked who was writing. Now a folder that holds a claimed one is refused in one line, exit 1."""
    import shutil

    top = tmp_path / "top"
    shutil.copytree(clean, top)
    before = digest(top)
    proc = stopped_mid_run(inputs, top / "sub")
    try:
        for extra in ("--overwrite", "--resume"):
            done = depthkit(*batch_args(inputs, top, extra))
            lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
            assert done.returncode == 1 and lines == [
                f"depthkit: error: --out {top}: holds {top / 'sub'}, a folder another depthkit process (pid "
                f"{proc.pid}) is writing; wait for it to finish, or choose another folder"], done.stderr
    finally:
        code, err = resumed(proc)
    assert code == 0, err
    assert {k: v for k, v in digest(top).items() if not k.startswith("sub/")} == before
    assert read_manifest(top / "sub")["complete"] is True
