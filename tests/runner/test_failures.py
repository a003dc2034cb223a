"""Bad frames, `--on-error`, `failures.csv`, `--resume` and the run options' bad input, through the real CLI."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from depthkit.cli.main import main

FRAMES = ("0001", "0002", "0009", "0014")


def invoke(args: list[str]):
    return CliRunner().invoke(main, args, catch_exceptions=False)


def one_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


@pytest.fixture
def small_nyu(tmp_path, nyu_dir) -> Path:
    """Four real NYU frames in a folder of the test's own (the third one's RGB truncated)."""
    ds = tmp_path / "nyu4"
    for sub in ("rgb", "depth"):
        (ds / sub).mkdir(parents=True)
        for name in FRAMES:
            shutil.copy(nyu_dir / sub / f"{name}.png", ds / sub / f"{name}.png")
    shutil.copy(nyu_dir / "intrinsics.json", ds / "intrinsics.json")
    (ds / "rgb" / "0009.png").write_bytes((nyu_dir / "rgb" / "0009.png").read_bytes()[:2000])
    return ds


@pytest.fixture
def linear(tmp_path) -> Path:
    path = tmp_path / "linear.yaml"
    path.write_text("- {stage: predict, plugin: linear}\n")
    return path


def test_a_bad_frame_is_recorded_and_the_others_complete(small_nyu, linear, tmp_path, nyu_dir) -> None:
    out = tmp_path / "eval"
    result = invoke(["-q", "evaluate", str(linear), "--dataset", str(small_nyu), "--out", str(out)])
    assert result.exit_code == 1
    line = one_line(result.stderr)
    assert "1 of 4 frames failed" in line and "0009" in line and "failures.csv" in line
    rows = (out / "failures.csv").read_text().splitlines()
    assert rows[0] == "frame,stage,reason" and rows[1].startswith("0009,load,") and "0009.png" in rows[1]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] == ["0009"] and summary["frames"] == 3
    assert [r["frame"] for r in summary["per_frame"]] == ["0001", "0002", "0014"]
    assert "1 failed" in (out / "summary.md").read_text()
    # the metrics of the frames that ran equal those of a run over just those frames
    good = tmp_path / "good"
    shutil.copytree(small_nyu, good)
    for sub in ("rgb", "depth"):
        (good / sub / "0009.png").unlink()
    clean = invoke(["-q", "evaluate", str(linear), "--dataset", str(good), "--out", str(tmp_path / "clean")])
    assert clean.exit_code == 0
    assert json.loads((tmp_path / "clean" / "summary.json").read_text())["mae"] == summary["mae"]
    # fixed frame + --resume: only 0009 runs, and the summary equals a clean run over all four
    shutil.copy(nyu_dir / "rgb" / "0009.png", small_nyu / "rgb" / "0009.png")
    before = {p.parent.name: p.stat().st_mtime_ns for p in (out / "frames").glob("*/record.json")}
    resumed = invoke(["-q", "evaluate", str(linear), "--dataset", str(small_nyu), "--out", str(out), "--resume"])
    assert resumed.exit_code == 0, resumed.stderr
    after = {p.parent.name: p.stat().st_mtime_ns for p in (out / "frames").glob("*/record.json")}
    assert {k: after[k] for k in before} == before and "0009" in after
    full = tmp_path / "full"
    assert invoke(["-q", "evaluate", str(linear), "--dataset", str(small_nyu), "--out", str(full)]).exit_code == 0
    assert (out / "summary.json").read_bytes() == (full / "summary.json").read_bytes()
    assert (out / "per_frame.csv").read_bytes() == (full / "per_frame.csv").read_bytes()
    assert (out / "cdf.png").read_bytes() == (full / "cdf.png").read_bytes()
    assert (out / "failures.csv").read_text() == "frame,stage,reason\n"


def test_resume_recomputes_a_frame_whose_input_changed_or_whose_pipeline_differs(small_nyu, linear, tmp_path) -> None:
    shutil.copy(small_nyu / "rgb" / "0001.png", small_nyu / "rgb" / "0009.png")  # a readable 0009
    out = tmp_path / "b"
    assert invoke(["-q", "batch", str(linear), "--dataset", str(small_nyu), "--samples", "50", "--out",
                   str(out)]).exit_code == 0
    mtimes = {n: (out / n / "depth.png").stat().st_mtime_ns for n in FRAMES}
    time.sleep(0.01)
    os.utime(small_nyu / "depth" / "0002.png")  # an input touched: 0002 runs again
    again = invoke(["-q", "batch", str(linear), "--dataset", str(small_nyu), "--samples", "50", "--out", str(out),
                    "--resume"])
    assert again.exit_code == 0
    now = {n: (out / n / "depth.png").stat().st_mtime_ns for n in FRAMES}
    assert [n for n in FRAMES if now[n] != mtimes[n]] == ["0002"]
    other = invoke(["-q", "batch", str(linear), "--dataset", str(small_nyu), "--samples", "60", "--out", str(out),
                    "--resume"])
    assert other.exit_code == 0
    assert json.loads((out / "0001" / "metrics.json").read_text())["samples"] == 60  # other sampling: all rerun


def test_on_error_stop_stops_at_the_first_failure(small_nyu, linear, tmp_path) -> None:
    out = tmp_path / "stop"
    result = invoke(["-q", "batch", str(linear), "--dataset", str(small_nyu), "--samples", "50", "--out", str(out),
                     "--on-error", "stop"])
    assert result.exit_code == 1
    line = one_line(result.stderr)
    assert "0009" in line and "--on-error stop" in line and "--resume" in line
    assert not (out / "0014").exists()  # nothing after the failure ran
    assert json.loads((out / "manifest.json").read_text())["complete"] is False


def test_rerun_replaces_the_folder_whole_and_refuses_foreign_folders(small_nyu, linear, tmp_path) -> None:
    shutil.copy(small_nyu / "rgb" / "0001.png", small_nyu / "rgb" / "0009.png")
    out = tmp_path / "b"
    args = ["-q", "batch", str(linear), "--dataset", str(small_nyu), "--samples", "50", "--out", str(out)]
    assert invoke(args).exit_code == 0
    assert invoke(args + ["--limit", "2"]).exit_code == 0  # the old run's 0009/ and 0014/ go with it
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["0001", "0002"]
    assert not list(tmp_path.glob(".b.*"))  # no staging left beside it
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    refused = invoke(args[:-1] + [str(foreign)])
    assert refused.exit_code == 2 and "--overwrite" in one_line(refused.stderr)
    assert (foreign / "notes.txt").read_text() == "keep me" and len(list(foreign.iterdir())) == 1
    own = invoke(args[:-1] + [str(small_nyu / "rgb"), "--overwrite"])  # inside the dataset: its own folder stays
    assert own.exit_code == 2 and "even --overwrite" in one_line(own.stderr)
    assert (small_nyu / "rgb" / "0009.png").is_file()
    inside = invoke(args[:-1] + [str(small_nyu / "out"), "--limit", "1"])  # a new folder inside it: as run allows
    assert inside.exit_code == 0 and (small_nyu / "out" / "0001" / "depth.png").is_file()


@pytest.mark.parametrize("jobs", ["0", "-2", "many", "1.5"])
def test_bad_jobs(jobs, linear, tmp_path, nyu_dir) -> None:
    result = invoke(["batch", str(linear), "--dataset", str(nyu_dir), "--out", str(tmp_path / "o"), "--jobs", jobs])
    assert result.exit_code == 2 and "--jobs" in one_line(result.stderr)
    assert not (tmp_path / "o").exists()


def test_unreachable_ray_address_fails_fast_in_one_line(linear, tmp_path, nyu_dir) -> None:
    pytest.importorskip("ray")
    import socket

    with socket.socket() as s:  # a loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    result = invoke(["evaluate", str(linear), "--dataset", str(nyu_dir), "--limit", "1", "--out", str(tmp_path / "o"),
                     "--backend", "ray", "--ray-address", f"127.0.0.1:{port}"])
    assert time.monotonic() - t0 < 15
    line = one_line(result.stderr)
    assert result.exit_code == 1 and f"127.0.0.1:{port}" in line and "10 s" in line
    assert not (tmp_path / "o").exists()


def test_ray_missing_names_the_install_command(linear, tmp_path, nyu_dir) -> None:
    fake = tmp_path / "noray"
    fake.mkdir()
    (fake / "ray.py").write_text("raise ImportError('No module named ray')\n")  # Ray absent from this interpreter
    env = {**os.environ, "PYTHONPATH": f"{fake}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.run([sys.executable, "-m", "depthkit.cli.main", "batch", str(linear), "--dataset", str(nyu_dir),
                           "--out", str(tmp_path / "o"), "--backend", "ray"], capture_output=True, text=True, env=env)
    assert proc.returncode == 2 and "pip install 'depthkit[ray]'" in one_line(proc.stderr)
    assert not (tmp_path / "o").exists()


def test_evaluate_where_every_frame_fails_names_the_first_reason(tmp_path, nyu_dir, linear) -> None:
    """Nothing ran, so nothing is kept: the one line says which frame failed where and why."""
    data = tmp_path / "data"
    for sub in ("rgb", "depth"):
        (data / sub).mkdir(parents=True)
    shutil.copy(nyu_dir / "intrinsics.json", data)
    for name in ("0001", "0002"):
        shutil.copy(nyu_dir / "depth" / f"{name}.png", data / "depth")
        (data / "rgb" / f"{name}.png").write_bytes(b"not an image")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "depthkit.cli.main", "evaluate", str(linear), "--dataset", str(data),
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    line = [x for x in proc.stderr.splitlines() if x.startswith("depthkit: error:")]
    assert len(line) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "0001.png: not a readable RGB image" in line[0], line[0]
    assert not out.exists()


def test_a_broken_checkpoint_is_refused_before_any_frame(tmp_path, nyu_dir) -> None:
    """The pipeline's own files are read once, up front: one line naming the file, not one failure per frame."""
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    pipe = tmp_path / "ednet.yaml"
    pipe.write_text(f"- {{stage: predict, plugin: ednet, params: {{checkpoint: {bad}}}}}\n")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "depthkit.cli.main", "evaluate", str(pipe), "--dataset", str(nyu_dir),
                           "--limit", "2", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    line = [x for x in proc.stderr.splitlines() if x.startswith("depthkit: error:")]
    assert len(line) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "bad.pt" in line[0] and "not a depthkit checkpoint" in line[0], line[0]
    assert not out.exists()


def test_a_frame_with_a_250_byte_name_is_written(tmp_path, nyu_dir, linear) -> None:
    """The frame's folder name is valid; the private folder it is assembled in (`NAME.PID.XXXXXXXX`) used to
    pass 255 bytes, and the frame failed with "File name too long"."""
    name = "n" * 250
    ds = tmp_path / "long"
    for sub in ("rgb", "depth"):
        (ds / sub).mkdir(parents=True)
        shutil.copy(nyu_dir / sub / "0001.png", ds / sub / f"{name}.png")
    shutil.copy(nyu_dir / "intrinsics.json", ds / "intrinsics.json")
    out = tmp_path / "b"
    result = invoke(["-q", "batch", str(linear), "--dataset", str(ds), "--samples", "50", "--no-meshes",
                     "--out", str(out)])
    assert result.exit_code == 0, result.stderr
    assert (out / name / "depth.npy").is_file() and not (out / ".depthkit-work").exists()
