"""SIGINT/SIGTERM at random moments of `depthkit batch`, and `kill -9` then `--resume` (real CLI, subprocesses)."""
from __future__ import annotations

import hashlib
import random
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

DEPTHKIT = [sys.executable, "-m", "depthkit.cli.main"]
pytestmark = pytest.mark.usefixtures("sigint_default")  # the children must not inherit an ignored SIGINT


def tree(folder: Path, skip: tuple[str, ...] = ()) -> dict[str, str]:
    """{relpath: sha256} of every file under `folder` (files named in `skip` left out)."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name not in skip}


def batch_cmd(pipe: Path, data: Path, out: Path, *extra: str, limit: int = 2) -> list[str]:
    return [*DEPTHKIT, "-q", "batch", str(pipe), "--dataset", str(data), "--samples", "100", "--limit", str(limit),
            "--no-meshes", "--out", str(out), *extra]


def staging(out: Path) -> list[Path]:
    return [p for p in out.parent.glob(f".{out.name}.*") if "staging" in p.name or "old" in p.name]


def one_trial(args: tuple[int, str, Path, Path, Path, dict[str, str], dict[str, str], float, int]) -> str:
    """Rerun into a finished folder, signal it at a random moment; '' when everything held, else what broke
    ('stopped' when the signal stopped the run and the old folder is untouched)."""
    seed, sig, pipe, data, root, before, clean, window, trials = args
    rng = random.Random(seed)
    out = root / f"out{seed}"
    proc = subprocess.Popen(batch_cmd(pipe, data, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not staging(out) and proc.poll() is None and time.monotonic() - t0 < 60:
        time.sleep(0.002)  # the run is under way once its staging folder exists
    time.sleep(window * (seed + rng.random()) / trials)  # stratified: trial k signals in the k-th slice of the window
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT if sig == "INT" else signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    lines = [line for line in err.splitlines() if line.strip()]
    if "Traceback" in err or len(lines) > 1:
        return f"trial {seed} {sig}: stderr {err!r}"
    if staging(out):
        return f"trial {seed} {sig}: staging left: {staging(out)}"
    if tree(out) == before:  # stopped in time: the old folder is untouched and the exit code says why
        expected = 130 if sig == "INT" else 143
        if proc.returncode == expected:
            return "stopped"
        return f"trial {seed} {sig}: exit code {proc.returncode}, stderr {err!r}"
    if tree(out, ("timings.json",)) == clean:  # the swap had happened: the new run is whole
        return "" if proc.returncode in (0, 130, 143, -2, -15) else f"trial {seed}: exit code {proc.returncode}"
    now = tree(out)
    diff = sorted(k for k in set(now) | set(before) if now.get(k) != before.get(k))
    return (f"trial {seed} {sig}: --out is neither the old folder nor the new run "
            f"(rc {proc.returncode}, {err!r}, differs: {diff[:6]})")


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory, nyu_dir):
    """One finished 2-frame batch folder (shared by the SIGINT and SIGTERM trials) and how long it took."""
    root = tmp_path_factory.mktemp("batch-signals")
    pipe = root / "linear.yaml"
    pipe.write_text("- {stage: predict, plugin: linear}\n")
    ref = root / "ref"
    t0 = time.monotonic()
    subprocess.run(batch_cmd(pipe, nyu_dir, ref), check=True, capture_output=True)
    return pipe, ref, time.monotonic() - t0


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["INT", "TERM"])
def test_signals_at_random_moments_leave_the_previous_folder_as_it_was(tmp_path, nyu_dir, finished_run, sig) -> None:
    pipe, ref, seconds = finished_run
    window = max(0.5, seconds * 0.8)  # past the run's end too: some trials finish first
    clean = tree(ref, ("timings.json",))
    trials = []
    for seed in range(12):  # 20 until the suite neared 10 minutes on 2 cores
        out = tmp_path / f"out{seed}"
        subprocess.run(["cp", "-a", str(ref), str(out)], check=True)
        trials.append((seed, sig, pipe, nyu_dir, tmp_path, tree(out), clean, window, 12))
    with ThreadPoolExecutor(2) as pool:
        outcomes = list(pool.map(one_trial, trials))
    problems = [p for p in outcomes if p not in ("", "stopped")]
    assert not problems, problems
    stopped = outcomes.count("stopped")
    print(f"SIG{sig}: {stopped} of {len(trials)} runs stopped with the old folder intact, the rest finished first")
    assert stopped >= len(trials) // 4, f"only {stopped} of {len(trials)} signals came before the run ended"


@pytest.mark.slow
def test_kill_9_then_resume_equals_a_clean_run(tmp_path, nyu_dir) -> None:
    pipe = tmp_path / "linear.yaml"
    pipe.write_text("- {stage: predict, plugin: linear}\n")
    clean_out = tmp_path / "clean"
    subprocess.run(batch_cmd(pipe, nyu_dir, clean_out, limit=4), check=True, capture_output=True)
    out = tmp_path / "killed"
    proc = subprocess.Popen(batch_cmd(pipe, nyu_dir, out, "--jobs", "2", limit=4), stderr=subprocess.PIPE)
    t0 = time.monotonic()
    while (not any((out / n / "manifest.json").is_file() for n in ("0001", "0002", "0009"))
           and time.monotonic() - t0 < 60):
        time.sleep(0.005)
    proc.kill()  # SIGKILL to the driver only: its workers die with it (PR_SET_PDEATHSIG)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    done_before = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("*/manifest.json")}
    assert done_before, "no frame finished before the kill"
    resumed = subprocess.run(batch_cmd(pipe, nyu_dir, out, "--resume", limit=4), capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert tree(out, ("timings.json",)) == tree(clean_out, ("timings.json",))
    assert not staging(out) and not (out / ".depthkit-work").exists()
    for name, mtime in done_before.items():  # skipped frames are not rewritten
        assert (out / name / "manifest.json").stat().st_mtime_ns == mtime, name


def test_ctrl_c_while_the_workers_start_is_one_line(tmp_path, nyu_dir, finished_run) -> None:
    """A Ctrl-C reaches the terminal's whole process group. The pool's workers have a session of their own
    (depthkit.runner.child), so one still importing cannot print a KeyboardInterrupt traceback; the driver
    stops them."""
    import os

    pipe = finished_run[0]
    proc = subprocess.Popen(batch_cmd(pipe, nyu_dir, tmp_path / "out", "--jobs", "2"), stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
    workers: list[int] = []
    deadline = time.monotonic() + 60
    while not workers and time.monotonic() < deadline and proc.poll() is None:
        workers = [int(k) for k in children.read_text().split()
                   if b"depthkit.runner.child" in Path(f"/proc/{k}/cmdline").read_bytes()]
    assert workers, "no worker started"
    assert os.getsid(workers[0]) != os.getsid(proc.pid)
    os.killpg(proc.pid, signal.SIGINT)  # as the terminal does: the driver's group
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 130, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "interrupted by SIGINT" in lines[0], err
    time.sleep(0.5)
    assert not any(Path(f"/proc/{w}").exists() and "Z" not in Path(f"/proc/{w}/stat").read_text().split()[2]
                   for w in workers)
