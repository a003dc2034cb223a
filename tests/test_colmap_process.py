"""pycolmap phases in a child process: COLMAP's native abort becomes one error with COLMAP's reason."""
from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("pycolmap")

from depthkit.colmap_process import ColmapStopped, _reason, run_phase  # noqa: E402


def extract_job(folder: Path, images: Path, names: list[str]) -> dict:
    return {"database": str(folder / "database.db"), "images": str(images), "threads": 1, "names": names,
            "chunk": 8, "single_camera": True, "camera_model": None, "camera_params": None}


def test_reason_is_the_fatal_line_or_the_uncaught_exception() -> None:
    glog = "E20261224 07:00:00.1 1 x.cc:3] noise\nF20261224 07:00:00.2 1 database.cc:42] Check failed: ok \n@ 0x1 f\n"
    assert _reason(glog) == "Check failed: ok"
    cxx = ("terminate called after throwing an instance of 'std::runtime_error'\n"
           "  what():  [database_sqlite.cc:1737] SQLite error: database or disk is full\n"
           "*** Aborted at 1798096147 (unix time) ***\nPC: @     0x7f3d2aca8eec (libc.so.6+0x8aeeb)\n")
    assert _reason(cxx) == "SQLite error: database or disk is full"
    assert _reason("") == ""


def test_a_python_error_in_the_child_comes_back_as_itself(tmp_path: Path) -> None:
    said: list[str] = []
    with pytest.raises(RuntimeError, match="database"):
        run_phase("extract", extract_job(tmp_path / "missing" / "folder", tmp_path, ["a.png"]), said.append)


def test_colmap_ending_its_process_is_one_error_and_depthkit_lives_on(small_disk, tum_dir: Path) -> None:
    """A database write on a full disk: COLMAP aborts (SIGABRT, a native stack trace) in the child only."""
    disk = small_disk("600k")
    (disk / "images").mkdir()
    first = sorted((tum_dir / "rgb").iterdir())[0]
    names = [f"{i}.png" for i in range(6)]
    for name in names:
        (disk / "images" / name).symlink_to(first.resolve())
    said: list[str] = []
    with pytest.raises(ColmapStopped) as caught:
        run_phase("extract", extract_job(disk, disk / "images", names), said.append)
    err = caught.value
    assert "phase extract (signal SIGABRT" in str(err) and err.reason == "SQLite error: database or disk is full"
    assert "stack trace" in err.log  # the native trace went to the log, not to our stderr
