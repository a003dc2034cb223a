"""Hostile resumes and Ray settings, in process (CliRunner): each case was a defect before.

- a frame file changed in place at the same size was skipped by `--resume` and kept (a wrong result);
- an evaluate frame's record.json that is not a record (with a manifest that agrees) was an internal error;
- `--resume` with fewer frames than the earlier run left the other frames' folders beside the new summary;
- RAY_ADDRESS in the environment, `--ray-address ''`, an over-long host name and a Ray that fails to import
  with an error other than ImportError were internal errors or silently ignored.
"""
from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames

from depthkit.cli.main import main
from depthkit.errors import DataError, UsageError

W, H = 48, 36


@pytest.fixture(scope="module")
def frames(tmp_path_factory) -> Path:
    """Three frames of tilted planes (rgb/, depth/ in mm, intrinsics.json) and linear.yaml beside them."""
    root = tmp_path_factory.mktemp("hostile-resume")
    ds = write_gradient_frames(root / "frames", 3, W, H)
    (root / "linear.yaml").write_text("stages:\n  - {stage: predict, plugin: linear}\n")
    return ds


def cli(*args: object) -> tuple[int, str]:
    res = CliRunner().invoke(main, ["-q", *map(str, args)], catch_exceptions=False)
    return res.exit_code, res.stderr


def command(kind: str, frames: Path, out: Path, *extra: object) -> list[object]:
    return [kind, frames.parent / "linear.yaml", "--dataset", frames, "--samples", 20, "--out", out, *extra]


def digest(folder: Path) -> dict[str, str]:
    """sha256 of every file under `folder` but timings.json (wall seconds) and summary.md (s/frame)."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name not in ("timings.json", "summary.md")}


@pytest.fixture(scope="module")
def clean(frames, tmp_path_factory) -> dict[str, Path]:
    """A clean batch and evaluate run of the three frames."""
    root = tmp_path_factory.mktemp("clean")
    for kind in ("batch", "evaluate"):
        assert cli(*command(kind, frames, root / kind))[0] == 0
    return {"batch": root / "batch", "evaluate": root / "evaluate"}


def copy_of(run: Path, tmp_path: Path) -> Path:
    import shutil

    shutil.copytree(run, tmp_path / "out")
    return tmp_path / "out"


@pytest.mark.parametrize("rel", ["0001/depth.npy", "0001/metrics.json"])
def test_a_frame_file_changed_in_place_at_its_size_is_run_again(frames, clean, tmp_path, rel) -> None:
    out = copy_of(clean["batch"], tmp_path)
    data = bytearray((out / rel).read_bytes())
    at = data.index(b"0.0") + 2 if rel.endswith(".json") else len(data) - 5  # a digit of a metric; a depth value
    data[at] = data[at] ^ 0x01
    (out / rel).write_bytes(bytes(data))
    assert cli(*command("batch", frames, out, "--resume"))[0] == 0
    assert digest(out) == digest(clean["batch"])


@pytest.mark.parametrize("record", [[], "x", {}, {"row": {"frame": "0001", "mae": "zz"}, "sums": {"n": 1}}])
def test_an_evaluate_record_that_is_not_a_record_is_run_again(frames, clean, tmp_path, record) -> None:
    from depthkit.io.manifest import file_entry, read_manifest, write_manifest_data

    out = copy_of(clean["evaluate"], tmp_path)
    frame = out / "frames" / "0001"
    (frame / "record.json").write_text(json.dumps(record))
    man = read_manifest(frame)
    man["files"]["record.json"] = file_entry(frame / "record.json")  # a manifest that agrees with it
    write_manifest_data(frame, man)
    code, err = cli(*command("evaluate", frames, out, "--resume"))
    assert (code, err) == (0, "")
    assert digest(out) == digest(clean["evaluate"])


@pytest.mark.parametrize("kind", ["batch", "evaluate"])
def test_resume_with_fewer_frames_equals_a_clean_run_of_them(frames, clean, tmp_path, kind) -> None:
    out = copy_of(clean[kind], tmp_path)
    assert cli(*command(kind, frames, out, "--limit", 2, "--resume"))[0] == 0
    assert cli(*command(kind, frames, tmp_path / "two", "--limit", 2))[0] == 0
    assert digest(out) == digest(tmp_path / "two")


def test_ray_addresses_that_are_not_one(monkeypatch) -> None:
    from depthkit.runner.ray_backend import parse_address
    from depthkit.runner.run import check_backend

    with pytest.raises(UsageError, match=r"^--ray-address: empty"):
        check_backend("ray", "")
    with pytest.raises(UsageError, match="expected HOST:PORT"):
        parse_address("a" * 64 + ".example.org:6379")  # a label over 63 characters: idna refuses it
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")  # ray.init() would connect there: probed, and named
    with pytest.raises(DataError, match=r"^RAY_ADDRESS=127\.0\.0\.1:1 \(the environment's Ray address\): no Ray"):
        check_backend("ray", None)
    monkeypatch.setenv("RAY_ADDRESS", "garbage")
    with pytest.raises(UsageError, match=r"^RAY_ADDRESS=garbage .*expected HOST:PORT"):
        check_backend("ray", None)


def test_a_ray_that_fails_to_import_is_one_line(monkeypatch) -> None:
    import importlib.abc

    from depthkit.runner.ray_backend import import_ray

    class Broken(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "ray":
                raise RuntimeError("broken install")
            return None

    monkeypatch.delitem(sys.modules, "ray", raising=False)
    monkeypatch.setattr(sys, "meta_path", [Broken(), *sys.meta_path])
    with pytest.raises(UsageError, match=r"Ray is installed but fails to import \(RuntimeError: broken install\)"):
        import_ray()


def test_a_dead_writers_pid_reused_by_another_process_does_not_lock_the_folder(frames, clean, tmp_path) -> None:
    """`.depthkit-owner` holds the writer's pid and start time: pid 1 started at another time is not the writer."""
    from depthkit.runner.folder import process_start

    out = copy_of(clean["batch"], tmp_path)
    (out / ".depthkit-work").mkdir()
    owner = out / ".depthkit-work" / ".depthkit-owner"
    owner.write_text(f"1 {process_start(1)}\n")  # pid 1 runs, and started then: a live writer
    code, err = cli(*command("batch", frames, out, "--resume"))
    assert code == 1 and "another depthkit process (pid 1) is writing this folder" in err
    owner.write_text("1 1\n")  # pid 1 runs, but started at another time: the writer was killed, its pid reused
    assert cli(*command("batch", frames, out, "--resume")) == (0, "")
    assert digest(out) == digest(clean["batch"])


def test_evaluates_cdf_plot_ignores_an_unknown_mplbackend(tmp_path) -> None:
    """MPLBACKEND=bogus made `import matplotlib` raise: evaluate was an internal error after every frame ran."""
    import os
    import subprocess

    code = ("import sys; from pathlib import Path; from depthkit.evaluation import write_cdf_png\n"
            "write_cdf_png(Path(sys.argv[1]), [{'count': 3, 'quantiles': [0.0, 0.1, 0.2]}],"
            " {'frames': 1, 'samples': 20, 'mae': 0.1, 'rmse': 0.1})")
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path / "cdf.png")], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "MPLBACKEND": "bogus"})
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "cdf.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
