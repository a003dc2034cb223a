"""Concurrent and interrupted runs into one `--out`, with real processes: each case was a defect before.

- two or more `batch` (or `evaluate`, `fuse`, `run`) started into the same `--out` in the same instant all
  passed the folder's owner check: fresh runs interleaved their frames in one folder (one failed with "Directory
  not empty" on a frame another had renamed in, another with "cannot write there (No such file or directory)",
  the others said exit 0), and staged reruns each swapped their folder in, each saying it wrote the results that
  the next swap replaced. Now each run claims its `--out` (an flock on `.NAME.depthkit-claim` beside it, held
  until the run ends; the kernel drops it when a run is killed) and the losers are one line, exit 1, naming the
  folder and the winner's pid.
"""
from __future__ import annotations

import hashlib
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
    """frames/ (6 tiny frames), seq/seq (a 3-frame TUM sequence), linear.yaml."""
    root = tmp_path_factory.mktemp("hostile-concurrency")
    write_gradient_frames(root / "frames", 6)
    write_sequence(root / "seq")
    (root / "linear.yaml").write_text(LINEAR)
    return root


def batch_args(inputs: Path, out: Path, *extra: str) -> list[str]:
    return ["-q", "batch", str(inputs / "linear.yaml"), "--dataset", str(inputs / "frames"), "--out", str(out),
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
    """A batch run of the 6 frames, alone."""
    out = tmp_path_factory.mktemp("clean") / "batch"
    done = depthkit(*batch_args(inputs, out))
    assert done.returncode == 0, done.stderr
    return out


# -- claims --------------------------------------------------------------------------------------------------
def test_four_batches_into_one_new_out_at_once_leave_one_whole_run(inputs, clean, tmp_path) -> None:
    out = tmp_path / "batch"
    one_winner(race([batch_args(inputs, out)] * 4, tmp_path / "go"), out)
    assert digest(out) == digest(clean)
    nothing_beside(out)


def test_reruns_and_resumes_into_one_finished_out_at_once_one_runs(inputs, clean, tmp_path) -> None:
    """Two staged reruns and two `--resume` of a 3-frame run (which run the other 3 frames) into one folder."""
    out = tmp_path / "batch"
    done = depthkit(*batch_args(inputs, out, "--limit", "3"))
    assert done.returncode == 0, done.stderr
    results = race([batch_args(inputs, out), batch_args(inputs, out), batch_args(inputs, out, "--resume"),
                    batch_args(inputs, out, "--resume")], tmp_path / "go")
    one_winner(results, out)
    assert digest(out) == digest(clean)
    nothing_beside(out)


def test_three_fuses_into_one_out_at_once_one_swaps_in(inputs, tmp_path) -> None:
    out = tmp_path / "fused"
    one_winner(race([fuse_args(inputs, out)] * 3, tmp_path / "go"), out)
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
