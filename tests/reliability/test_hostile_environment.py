"""A hostile environment and concurrent runs, through the real command line (one child process each): each case
was a defect before.

- a `run` (or `evaluate`) whose --out was, or lay inside, the folder a running `batch` was writing replaced it or
  wrote into it: the batch's outputs were taken from under it, and the batch still said it wrote them, exit 0;
- `fuse --poses estimate` with a full temporary folder (TMPDIR) blamed --out ("no space left on the device while
  writing it") and left its frame cache behind in TMPDIR;
- OMP_NUM_THREADS=abc (or 0, -1): libgomp (loaded by torch) printed "libgomp: Invalid value for environment variable
  OMP_NUM_THREADS" and a blank line among depthkit's own;
- HOME unwritable: matplotlib's two warnings about its config folder came out as "depthkit: mkdir -p failed …";
- a C locale without UTF-8 mode (LC_ALL=C PYTHONUTF8=0): `depthkit pipelines` was an internal error
  (UnicodeDecodeError reading the shipped YAML files with the locale's encoding).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cases import child_env, write_frame
from cli_result import depthkit, refused
from tiny_inputs import write_gradient_frames, write_sequence

from depthkit.io.manifest import changed_files, read_manifest

LINEAR = "- {stage: predict, plugin: linear}\n"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """in/ (one frame, linear.yaml, a 4-frame dataset in in/data and a training config in/t.yaml), frames/ (a
    12-frame dataset for a batch), seq/ (a 3-frame TUM sequence)."""
    root = tmp_path_factory.mktemp("hostile-env")
    write_frame(root / "in")
    write_gradient_frames(root / "frames", 12)
    write_sequence(root / "seq")
    (root / "linear.yaml").write_text(LINEAR)
    return root


def run_args(root: Path, out: Path) -> list[str | Path]:
    inp = root / "in"
    return ["-q", "run", inp / "linear.yaml", "--rgb", inp / "rgb.png", "--sparse", inp / "sparse.csv",
            "--intrinsics", inp / "k.json", "--out", out]


# -- concurrent runs ---------------------------------------------------------------------------------------
def test_a_run_into_the_folder_a_batch_is_writing_is_refused(inputs, tmp_path):
    """The batch is stopped (SIGSTOP) once it owns its folder, so the second commands meet it mid-run for sure."""
    out = tmp_path / "batch"
    batch = subprocess.Popen([sys.executable, "-m", "depthkit.cli.main", "-q", "batch", str(inputs / "linear.yaml"),
                              "--dataset", str(inputs / "frames"), "--out", str(out)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=child_env())
    try:
        owner = out / ".depthkit-work" / ".depthkit-owner"
        deadline = time.monotonic() + 60
        while not owner.is_file() and batch.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert owner.is_file(), "the batch never took its folder"
        os.kill(batch.pid, signal.SIGSTOP)
        try:
            frames_before = sorted(p.name for p in out.iterdir())
            pid = f"another depthkit process (pid {batch.pid}) is writing"
            refused(depthkit(*run_args(inputs, out)), 1, f"--out {out}: is the folder {pid}")
            refused(depthkit(*run_args(inputs, out / "0000")), 1, f"--out {out / '0000'}: lies inside {out}", pid)
            refused(depthkit(*run_args(inputs, out / ".depthkit-work" / "x")), 1, pid)
            refused(depthkit("-q", "evaluate", inputs / "linear.yaml", "--dataset", inputs / "in" / "data",
                             "--out", out / "ev"), 1, f"--out {out / 'ev'}: lies inside {out}", pid)
            assert sorted(p.name for p in out.iterdir()) == frames_before
        finally:
            os.kill(batch.pid, signal.SIGCONT)
        _, err = batch.communicate(timeout=120)
    finally:
        if batch.poll() is None:
            batch.kill()
    assert batch.returncode == 0, err
    assert read_manifest(out)["kind"] == "batch" and not (out / "ev").exists()
    assert sorted(p.name for p in out.iterdir() if p.name.isdigit()) == [f"{i:04d}" for i in range(12)]
    assert all(changed_files(out / f"{i:04d}") == [] for i in range(12))


def test_two_runs_into_one_out_leave_one_whole_run(inputs, tmp_path):
    """Started together: either both finish (the last swap wins whole) or one is refused in one line."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "depthkit.cli.main", *map(str, run_args(inputs, out))]
    procs = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=child_env())
             for _ in range(2)]
    results = [(p.wait(timeout=120), p.stderr.read()) for p in procs]  # type: ignore[union-attr]
    assert any(code == 0 for code, _ in results), results
    for code, err in results:
        if code != 0:
            refused(subprocess.CompletedProcess([], code, "", err), 1)
    assert changed_files(out) == [] and read_manifest(out)["kind"] == "run"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no staging or old folder left beside it


# -- the environment ---------------------------------------------------------------------------------------
def test_fuse_with_a_full_temporary_folder_names_it_and_leaves_nothing(inputs, tmp_path, small_disk):
    tmp = small_disk("12k")  # room for Python's probe of TMPDIR, not for one parked frame
    out = tmp_path / "fused"
    done = depthkit("-q", "fuse", inputs / "linear.yaml", "--dataset", inputs / "seq" / "seq", "--poses", "estimate",
                    "--out", out, env={"TMPDIR": str(tmp)})
    line = refused(done, 1, f"{tmp}/depthkit-fuse-", "cannot keep frame", "in the temporary folder (No space left on "
                   "device)", "set TMPDIR to a folder with more space")
    assert str(out) not in line
    assert not out.exists() and list(tmp.iterdir()) == []
    assert [p.name for p in tmp_path.iterdir()] == [tmp.name]


@pytest.mark.parametrize("value", ["abc", "4,2"])
def test_a_bad_omp_num_threads_is_one_warning_not_libgomp_noise(inputs, tmp_path, value):
    done = depthkit("train", inputs / "in" / "t.yaml", "--out", tmp_path / "t", env={"OMP_NUM_THREADS": value},
                    cwd=inputs / "in")
    assert done.returncode == 0, done.stderr
    assert "libgomp" not in done.stderr
    lines = [ln for ln in done.stderr.splitlines() if "OMP_NUM_THREADS" in ln]
    warning = (f"depthkit: OMP_NUM_THREADS={value!r} is not a number of threads (a positive whole number, e.g. 4): "
               f"ignored, OpenMP uses its default")
    assert lines == ([] if value == "4,2" else [warning])
    assert "" not in [ln.strip() for ln in done.stderr.splitlines()]


def test_an_unwritable_home_adds_no_matplotlib_lines(inputs, tmp_path, small_disk):
    home = small_disk("64k", read_only=True)
    done = depthkit("evaluate", inputs / "linear.yaml", "--dataset", inputs / "in" / "data", "--out", tmp_path / "ev",
                    env={"HOME": str(home), "MPLCONFIGDIR": "", "XDG_CONFIG_HOME": "", "XDG_CACHE_HOME": ""})
    assert done.returncode == 0, done.stderr
    assert "matplotlib" not in done.stderr.lower() and "mkdir" not in done.stderr
    assert (tmp_path / "ev" / "cdf.png").is_file()


def test_pipelines_under_a_c_locale_without_utf8_mode(inputs, tmp_path):
    env = {"LC_ALL": "C", "LANG": "C", "PYTHONUTF8": "0"}
    listed = depthkit("pipelines", env=env)
    assert listed.returncode == 0 and listed.stderr == "" and "nyu-objects" in listed.stdout, listed.stderr
    shown = depthkit("pipelines", "nyu-objects", env=env)
    assert shown.returncode == 0 and "stage" in shown.stdout, shown.stderr

