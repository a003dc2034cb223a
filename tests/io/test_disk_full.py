"""A full disk: one line that says so and names the output, exit 1, and nothing half-written left behind.

Each test mounts a small tmpfs (root only; skipped elsewhere) and runs the real command into it, so the
writers fail as they do on a full disk: numpy's short write ("N requested and M written", no errno), RPly's
failed PLY write (Open3D 0.20 still returns True), ENOSPC from Python, torch's zip writer.
"""
from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from depthkit.errors import DataError, NoSpaceError
from depthkit.io.outfolder import free_bytes, out_of_space

REPO = Path(__file__).resolve().parents[2]


def write_frame(folder: Path) -> None:
    """The reliability suite's tiny frame, dataset (`data/`) and training config (`t.yaml`)."""
    sys.path.insert(0, str(REPO / "tests" / "reliability"))
    try:
        from cases import write_frame as write
    finally:
        sys.path.remove(str(REPO / "tests" / "reliability"))
    write(folder)


def depthkit(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1")
    env.pop("DEPTHKIT_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "depthkit.cli.main", "-q", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd or REPO, env=env)


def one_line(done: subprocess.CompletedProcess, *needles: str) -> str:
    assert done.returncode == 1, (done.returncode, done.stderr)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, done.stderr  # no RPly or COLMAP lines beside ours
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert "depthkit-staging" not in lines[0] and "Traceback" not in done.stderr
    return lines[0]


def test_out_of_space_reads_the_errno_through_the_chain_and_the_free_space(tmp_path: Path) -> None:
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert out_of_space(full, tmp_path) == ""  # the errno says it all
    try:
        try:
            raise full
        except OSError as err:
            raise DataError("x.png: cannot write it") from err
    except DataError as wrapped:
        assert out_of_space(wrapped, tmp_path) == "x.png: cannot write it"
    assert free_bytes(tmp_path) > 1 << 20  # a roomy disk: a writer's error without errno is its own
    assert out_of_space(DataError("69312 requested and 5088 written"), tmp_path) is None
    assert out_of_space(ValueError("a bug"), tmp_path) is None


def test_a_data_error_on_a_nearly_full_disk_stays_itself(small_disk) -> None:
    disk = small_disk("64k")
    assert free_bytes(disk) < 1 << 20
    assert out_of_space(DataError("rgb.png: not a readable RGB image"), disk) is None  # not a write
    assert out_of_space(DataError("depth.png: cannot write it (…)"), disk) == "depth.png: cannot write it (…)"
    assert out_of_space(OSError("69312 requested and 5088 written"), disk) == "69312 requested and 5088 written"


# 2m: the disk fills at a PLY, in RPly's write or in the header's units comment written after it (io.meshes)
@pytest.mark.parametrize("size,writer", [("300k", "requested and"), ("2m", ".ply")])
def test_run_into_a_full_disk_says_so_and_leaves_nothing(small_disk, size: str, writer: str) -> None:
    disk = small_disk(size)
    done = depthkit("run", "samples/room.yaml", "--out", str(disk / "out"))
    one_line(done, f"{disk / 'out'}: no space left on the device", writer, "nothing was written there")
    assert not list(disk.iterdir())


def test_a_batch_stops_at_the_first_frame_the_disk_cannot_hold(small_disk, tmp_path: Path) -> None:
    write_frame(tmp_path / "in")
    disk = small_disk("48k")
    out = disk / "b"
    done = depthkit("batch", str(tmp_path / "in" / "linear.yaml"), "--dataset", str(tmp_path / "in" / "data"),
                    "--samples", "20", "--no-meshes", "--out", str(out))
    line = one_line(done, "no space left on the device", "every later frame would fail too", "--resume")
    failures = (out / "failures.csv").read_text().splitlines()
    assert len(failures) == 2 and "no space left on the device" in failures[1], failures  # stopped: one frame
    assert line.startswith(f"depthkit: error: frame {failures[1].split(',')[0]} failed")


def test_a_checkpoint_the_disk_cannot_hold_is_named(small_disk, tmp_path: Path) -> None:
    write_frame(tmp_path / "in")
    disk = small_disk("200k")
    done = depthkit("train", "t.yaml", "--out", str(disk / "t"), cwd=tmp_path / "in")
    one_line(done, f"{disk / 't'}/", ".pt: cannot write the checkpoint (no space left on the device)")


def test_sfm_refuses_a_disk_too_small_for_its_database(small_disk, tmp_path: Path) -> None:
    from depthkit.sfm import check_space, space_needed

    check_space(tmp_path / "model", 5, 640 * 480, "exhaustive")  # a roomy disk
    assert space_needed(34, 640 * 480, "exhaustive") < 40 << 20  # what 34 TUM frames may take, 8.4 MB measured
    disk = small_disk("3m")
    with pytest.raises(DataError, match=r"--out .*model: about \d+ MiB may be needed .* 5 images, 3\.0 MiB are free"):
        check_space(disk / "model", 5, 640 * 480, "exhaustive")
    assert not list(disk.iterdir())


def test_a_read_only_file_system_is_refused_before_any_work(small_disk) -> None:
    from depthkit.errors import UsageError
    from depthkit.io.outfolder import check_output_folder, check_writable_place

    disk = small_disk("1m", read_only=True)
    for check in (check_output_folder, check_writable_place):
        with pytest.raises(UsageError, match=r"cannot write in .*disk0 \(a read-only file system\)"):
            check(disk / "out")
    from depthkit.training.trainer import check_previous_run

    with pytest.raises(UsageError, match=r"out_dir .*disk0/t: cannot write in .*disk0 \(a read-only file system\)"):
        check_previous_run(disk / "t", False, False)  # train checks before torch is imported
    with pytest.raises(UsageError, match=r"out_dir .*disk0: cannot write in .*disk0 \(a read-only"):
        check_previous_run(disk, True, False)  # an existing run folder is written into
    done = depthkit("view", str(REPO / "samples" / "room"), "--no-window", "--save", str(disk / "p.png"))
    assert done.returncode == 2 and "--save" in done.stderr and "(a read-only file system)" in done.stderr, done.stderr


def test_no_space_error_is_a_data_error() -> None:
    assert issubclass(NoSpaceError, DataError) and NoSpaceError.exit_code == 1
