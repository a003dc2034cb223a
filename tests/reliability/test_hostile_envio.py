"""A hostile environment and output location (limits, mounts, the current folder, the first milliseconds): each
case was a defect before.

- `batch --out NAME` with a name over 255 bytes (or a path past PATH_MAX): "NAME/.depthkit-work: File name too
  long", exit 1, where `run` and `evaluate` named the limit (exit 2); `train --out` and `sfm --out` gave the bare
  "NAME: File name too long" too;
- `sfm --out` on a read-only file system: "cannot write beside it (….depthkit-claim: …)", exit 1 (every other
  command: "cannot write in RO (a read-only file system)", exit 2);
- `batch --dataset DS --out DS/sparse` (or DS/depth/x.png) ran, and its output was read as part of DS by every later
  command: "DS/sparse: has no sparse file for frame '0000'", its own --resume included; in a COLMAP model's
  images/, the run's PNGs became "unregistered images" of the model;
- a file-size limit (`ulimit -f`) said "File too large" at best; Open3D's PLY writer "RPly: Failed writing y of
  vertex 321", torch's checkpoint "unexpected pos 64 vs 0": now each names the limit;
- a full disk: `run`, `batch`, `evaluate`, `fuse`, `sfm` left their claim file (`.OUT.depthkit-claim`) behind,
  `evaluate` named --out twice, `train` said only "No space left on device";
- `batch --jobs 2` past the open-file limit (`ulimit -n 12`): "depthkit: error: Too many open files";
- `evaluate` whose report could not be written (`ulimit -f`: the kernel's EFBIG; a full disk the same) kept its
  finished frames "for --resume", but also the report files written before the failure, which its manifest did not
  list: `--resume` refused the folder ("holds files depthkit did not write (per_frame.csv and 1 more)"), and the
  error line did not say the frames were kept;
- `view` of a run whose frame name is no valid UTF-8 (a Latin-1 folder name; any non-ASCII name under LC_ALL=C
  without UTF-8 mode) said "depthkit: path_bytes_b64:Y2Fm6Q==: 48x36, …" (metrics.json read with plain `json`);
- LC_ALL=C PYTHONUTF8=0: `batch` printed its --out "ü/bätch" on stdout as "??/b??tch"; error lines showed "ü" as
  "\\xfc";
- a current folder removed under the shell: `view` and `train` (whatever loads torch or Open3D) ended in "Intel
  oneMKL FATAL ERROR: Cannot load …/libOpen3D.so", exit 2, even with absolute paths;
- Ctrl-C while `depthkit.cli.main` imported `logging` (10-15 ms before its early handler was in): a
  KeyboardInterrupt traceback; now the handler comes first and only os/signal/sys precede it.
"""
from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cases import child_env, write_frame
from cli_result import SIGINT_AT_IMPORT, one_line, refused
from click.testing import CliRunner
from tiny_inputs import write_gradient_frames

from depthkit.cli.main import main
from depthkit.io.manifest import changed_files, read_manifest, unknown_files

LINEAR = "- {stage: predict, plugin: linear}\n"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """in/ (one frame, linear.yaml, a training config in/t.yaml over in/data), frames/ (a 4-frame dataset)."""
    root = tmp_path_factory.mktemp("envio")
    write_frame(root / "in")
    write_gradient_frames(root / "frames", 4)
    return root


def cli(*args: str | Path):
    return CliRunner().invoke(main, [str(a) for a in args], prog_name="depthkit")


def run_args(root: Path, out: Path | str) -> list[str | Path]:
    inp = root / "in"
    return ["run", inp / "linear.yaml", "--rgb", inp / "rgb.png", "--sparse", inp / "sparse.csv",
            "--intrinsics", inp / "k.json", "--out", out]


def limited(limit_bytes: int):
    """A preexec_fn: the child may write no file larger than `limit_bytes` (`ulimit -f`)."""
    return lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, resource.RLIM_INFINITY))


def cli_child(args: list[str | Path]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "depthkit.cli.main", *map(str, args)], capture_output=True,
                          text=True, env=child_env(), timeout=120)


def depthkit_limited(args: list[str | Path], limit_bytes: int, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "depthkit.cli.main", *map(str, args)], capture_output=True,
                          text=True, env=child_env(), cwd=cwd, timeout=120, preexec_fn=limited(limit_bytes))


# -- names and paths too long ------------------------------------------------------------------------------
def too_long(tmp_path: Path, kind: str) -> tuple[Path, str]:
    """(an --out no file system takes, the words of its refusal): a 256-byte name, or a path past PATH_MAX."""
    if kind == "name":
        return tmp_path / ("n" * 256), "the name nnnnnnnnnnnnnnnnnnnnnnnn... is 256 bytes; a file or folder name " \
                                       "may be at most 255"
    return tmp_path.joinpath(*["p" * 200] * 21), "would pass the system's limit of"


@pytest.mark.parametrize("kind", ["name", "path"])
@pytest.mark.parametrize("command", ["batch", "train", "sfm"])
def test_an_out_too_long_is_one_line_naming_the_limit(inputs, tmp_path, command, kind):
    out, words = too_long(tmp_path, kind)
    if command == "batch":
        args: list[str | Path] = ["-q", "batch", inputs / "in" / "linear.yaml", "--dataset", inputs / "frames"]
    elif command == "train":
        args = ["-q", "train", inputs / "in" / "t.yaml"]
    else:
        pytest.importorskip("pycolmap")
        args = ["-q", "sfm", inputs / "frames" / "rgb"]
    where = "out_dir" if command == "train" else "--out"
    one_line(cli(*args, "--out", out), 2, f"{where} {str(out)[:40]}", words)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("inside", [False, True])
def test_sfm_into_a_read_only_file_system_is_a_usage_error(inputs, tmp_path, small_disk, inside):
    """`sfm --out RO/model` was "cannot write beside it (RO/.model.depthkit-claim: Read-only file system)", exit 1
    (every other command: "cannot write in RO (a read-only file system)", exit 2); `--out RO` itself went on to the
    space check ("about 8 MiB may be needed …, 1.0 MiB are free there")."""
    pytest.importorskip("pycolmap")
    ro = small_disk("1m", read_only=True)
    out = ro if inside else ro / "model"
    one_line(cli("-q", "sfm", inputs / "frames" / "rgb", "--out", out), 2,
             f"--out {out}: cannot write in {ro} (a read-only file system)")
    assert list(ro.iterdir()) == []


# -- an --out inside the dataset ---------------------------------------------------------------------------
@pytest.mark.parametrize(("layout", "inside"), [("folder", "sparse"), ("folder", "depth/0009.png"),
                                                ("colmap", "images/out")])
def test_an_out_in_a_folder_the_dataset_layout_reads_is_refused(inputs, tmp_path, layout, inside):
    """`batch --dataset DS --out DS/sparse` ran, and made DS/sparse: every later command on DS (its own --resume
    too) was "DS/sparse: has no sparse file for frame '0000'"; `--out DS/depth/0009.png` made a folder that the
    next run took for a depth file ("is a folder, not a file"); a COLMAP model's `--out DS/images/out`: every later
    run listed the run's 12 PNGs as unregistered images of the model (and --resume ran every frame again, the
    dataset having changed). A folder beside them (DS/results) stays fine."""
    import shutil

    from colmap_frame import write_two_image_model

    ds = tmp_path / "ds"
    if layout == "folder":
        shutil.copytree(inputs / "frames", ds)
    else:
        write_two_image_model(ds)
    before = sorted(str(p.relative_to(ds)) for p in ds.rglob("*"))
    args = ["-q", "batch", inputs / "in" / "linear.yaml", "--dataset", ds, "--no-meshes"]
    first = inside.split("/")[0]
    one_line(cli(*args, "--out", ds / inside), 2, f"--out {ds / inside}: ", f"{ds / first}, a folder the dataset's "
             "layout reads frames from", "write to another folder")
    assert sorted(str(p.relative_to(ds)) for p in ds.rglob("*")) == before
    assert cli(*args, "--out", ds / "results").exit_code == 0
    again = cli(*args, "--out", ds / "results", "--resume")
    assert again.exit_code == 0, again.output
    assert '"skipped": ' + ("4" if layout == "folder" else "2") in (ds / "results" / "timings.json").read_text()


# -- a file-size limit (ulimit -f) -------------------------------------------------------------------------
def test_a_run_past_the_file_size_limit_is_one_line_and_leaves_nothing(inputs, tmp_path):
    """SIGXFSZ (ignored by Python) must not kill the run: the write fails with EFBIG, named, nothing staged."""
    out = tmp_path / "out"
    done = depthkit_limited(["-q", *run_args(inputs, out)], 8 * 1024)
    refused(done, 1, str(out), "(File too large: reached the file-size limit of 8192 bytes (ulimit -f))")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["fuse", "train"])
def test_a_writer_without_an_errno_names_the_file_size_limit(inputs, tmp_path, command):
    """Open3D's PLY writer said "RPly: Failed writing y of vertex 321 (binary output: double)", torch's checkpoint
    "[enforce fail at inline_container.cc:672] . unexpected pos 64 vs 0": nothing about the limit that stopped them."""
    from tiny_inputs import write_sequence

    if command == "fuse":
        seq, _ = write_sequence(tmp_path / "in")
        args: list[str | Path] = ["-q", "fuse", inputs / "in" / "linear.yaml", "--dataset", seq, "--out",
                                  tmp_path / "out"]
        what = f"{tmp_path / 'out' / 'scene.ply'}: Open3D could not write the mesh"
    else:
        args = ["-q", "train", inputs / "in" / "t.yaml", "--out", tmp_path / "out"]
        what = "last.pt: cannot write the checkpoint"
    refused(depthkit_limited(args, 20 * 1024), 1, what, "(reached the file-size limit of 20480 bytes (ulimit -f))")
    assert not (tmp_path / "out").exists()


def test_evaluate_whose_report_hits_the_file_size_limit_keeps_its_frames_for_resume(inputs, tmp_path):
    """The frames' files are small, the report's cdf.png is not: the failure comes after every frame is done."""
    out = tmp_path / "ev"
    args: list[str | Path] = ["-q", "evaluate", inputs / "in" / "linear.yaml", "--dataset", inputs / "frames",
                              "--out", out]
    refused(depthkit_limited(args, 8 * 1024), 1, "cdf.png: cannot write it (File too large: reached the file-size",
            f"the finished frames stay in {out} (marked partial); rerun with --resume to continue")
    assert sorted(p.name for p in out.iterdir()) == ["frames", "manifest.json"]
    assert read_manifest(out)["complete"] is False  # type: ignore[index]
    resumed = cli(*args, "--resume")
    assert resumed.exit_code == 0, resumed.output
    manifest = read_manifest(out)
    assert manifest is not None and manifest["complete"] is True and unknown_files(out) == []
    assert {"cdf.png", "summary.json", "per_frame.csv", "summary.md"} <= {p.name for p in out.iterdir()}
    assert "skipped" in (out / "timings.json").read_text() and '"skipped": 4' in (out / "timings.json").read_text()


def fill(disk: Path) -> None:
    """Fill the file system at `disk` to the last byte (a file there, written until ENOSPC)."""
    import errno

    with open(disk / "filler", "wb", buffering=0) as fh:
        try:
            while True:
                fh.write(b"x" * 4096)
        except OSError as err:
            assert err.errno == errno.ENOSPC, err


@pytest.mark.parametrize("command", ["run", "evaluate", "fuse", "train"])
def test_a_full_disk_is_one_line_naming_out_once_and_leaves_nothing(inputs, tmp_path, small_disk, command):
    """A disk with no byte left: `run`, `batch`/`evaluate`, `fuse` and `sfm` left their claim file
    (`.OUT.depthkit-claim`, made but its pid not written) behind; `evaluate` named --out twice ("--out D/e: no space
    left … (--out D/e: cannot write there (…))"); `train` said only "No space left on device"."""
    from tiny_inputs import write_sequence

    disk = small_disk("64k")
    fill(disk)
    out = disk / "out"
    if command == "run":
        args, needle = ["-q", *run_args(inputs, out)], f"--out {out}: cannot write beside it"
    elif command == "evaluate":
        args = ["-q", "evaluate", inputs / "in" / "linear.yaml", "--dataset", inputs / "frames", "--out", out]
        needle = f"--out {out}: no space left on the device while writing it"
    elif command == "fuse":
        seq, _ = write_sequence(tmp_path / "in")
        args = ["-q", "fuse", inputs / "in" / "linear.yaml", "--dataset", seq, "--out", out]
        needle = f"--out {out}: cannot write beside it"
    else:
        args, needle = ["-q", "train", inputs / "in" / "t.yaml", "--out", out], f"{out}: cannot write there"
    line = refused(cli_child(args), 1, needle, "No space left on device")
    assert line.count(str(out)) <= 2 and line.count("--out") <= 1, line
    assert sorted(p.name for p in disk.iterdir()) == ["filler"]


def test_workers_past_the_open_file_limit_are_one_line_naming_it(inputs, tmp_path):
    """`ulimit -n 12; depthkit batch … --jobs 2`: "depthkit: error: Too many open files", nothing named."""
    out = tmp_path / "out"

    def few_files() -> None:
        resource.setrlimit(resource.RLIMIT_NOFILE, (12, resource.getrlimit(resource.RLIMIT_NOFILE)[1]))

    done = subprocess.run([sys.executable, "-m", "depthkit.cli.main", "-q", "batch", inputs / "in" / "linear.yaml",
                           "--dataset", inputs / "frames", "--out", out, "--jobs", "2", "--no-meshes"],
                          capture_output=True, text=True, env=child_env(), timeout=120, preexec_fn=few_files)
    refused(done, 1, "--jobs 2: cannot start the worker processes: too many open files (this process may hold 12: "
            "ulimit -n); give fewer --jobs")
    assert list(tmp_path.iterdir()) == []


# -- a name that is no valid UTF-8 -------------------------------------------------------------------------
def test_view_names_a_frame_whose_name_is_not_utf8_by_its_bytes(inputs, tmp_path):
    folder = tmp_path / os.fsdecode(b"caf\xe9")
    write_frame(folder)
    out = tmp_path / "out"
    assert cli("-q", "run", folder / "linear.yaml", "--rgb", folder / "rgb.png", "--sparse",
               folder / "sparse.csv", "--intrinsics", folder / "k.json", "--out", out).exit_code == 0
    result = cli("view", out)
    assert result.exit_code == 0, result.output
    assert result.stderr.startswith("depthkit: caf\\xe9: 48x36, "), result.stderr
    assert "path_bytes_b64" not in result.stderr


def test_paths_on_stdout_under_a_c_locale_without_utf8_mode_keep_their_bytes(inputs, tmp_path):
    """LC_ALL=C PYTHONUTF8=0: `batch` printed its --out "ü/bätch" as "??/b??tch" (click re-wrapped the ASCII
    stdout as UTF-8 with errors="replace"), so `out=$(depthkit batch …)` named no folder; an error line showed
    "ü" as "\\xfc"."""
    import shutil

    folder = tmp_path / "ü"
    shutil.copytree(inputs / "frames", folder / "främes")
    env = {**child_env(), "LC_ALL": "C", "LANG": "C", "PYTHONUTF8": "0"}
    for out in (folder / "bätch", tmp_path / os.fsdecode(b"caf\xe9")):
        done = subprocess.run([sys.executable, "-m", "depthkit.cli.main", "-q", "batch", inputs / "in" / "linear.yaml",
                               "--dataset", folder / "främes", "--out", out, "--no-meshes"], capture_output=True,
                              env=env, timeout=120)
        assert done.returncode == 0 and done.stdout == os.fsencode(out) + b"\n", (done.stdout, done.stderr)
        assert read_manifest(out) is not None
    missing = subprocess.run([sys.executable, "-m", "depthkit.cli.main", "-q", *run_args(inputs, tmp_path / "o")[:2],
                              "--rgb", folder / "nope.png", *run_args(inputs, tmp_path / "o")[4:]],
                             capture_output=True, env=env, timeout=120)
    assert missing.returncode == 1 and missing.stderr.startswith(b"depthkit: error: ")
    assert os.fsencode(folder / "nope.png") in missing.stderr, missing.stderr


# -- a current folder that was removed ---------------------------------------------------------------------
def in_a_removed_folder(args: list[str | Path], folder: Path) -> subprocess.CompletedProcess:
    """`depthkit ARGS` started in `folder`, which is removed before depthkit runs (the shell's `cd X; rm -r X`)."""
    folder.mkdir()
    return subprocess.run([sys.executable, "-m", "depthkit.cli.main", *map(str, args)], capture_output=True,
                          text=True, env=child_env(), cwd=folder, timeout=120, preexec_fn=lambda: os.rmdir(folder))


@pytest.mark.parametrize("command", ["view", "train", "run"])
def test_a_removed_current_folder_is_one_line_even_with_absolute_paths(inputs, tmp_path, command):
    """`view OUT` (and anything that loads torch or Open3D) ended in "Intel oneMKL FATAL ERROR: Cannot load
    …/libOpen3D.so", exit 2: MKL cannot start without a current folder."""
    out = tmp_path / "out"
    if command == "view":
        assert cli("-q", *run_args(inputs, out)).exit_code == 0
        args: list[str | Path] = ["view", out, "--save", tmp_path / "p.png"]
    elif command == "train":
        args = ["-q", "train", inputs / "in" / "t.yaml", "--out", tmp_path / "t"]
    else:
        args = ["-q", *run_args(inputs, out)]
    before = sorted(p.name for p in tmp_path.iterdir())
    refused(in_a_removed_folder(args, tmp_path / "gone"), 1, "the current folder no longer exists")
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    help_text = in_a_removed_folder(["run", "--help"], tmp_path / "gone")
    assert help_text.returncode == 0 and help_text.stdout.startswith("Usage: depthkit run"), help_text.stderr


# -- Ctrl-C in the first milliseconds ----------------------------------------------------------------------
@pytest.mark.usefixtures("sigint_default")
def test_ctrl_c_while_the_command_line_imports_logging_is_one_line(inputs, tmp_path):
    """`logging` was imported before the early handler: a real SIGINT then was a KeyboardInterrupt traceback."""
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-c", SIGINT_AT_IMPORT, "logging", "-q",
                           *map(str, run_args(inputs, out))],
                          capture_output=True, text=True, env=child_env(), timeout=120)
    assert done.returncode == 130 and done.stderr.count("\n") == 1, (done.returncode, done.stderr)
    assert done.stderr.startswith("depthkit: error: interrupted by SIGINT"), done.stderr
    assert list(tmp_path.iterdir()) == []


def catches_sigterm(pid: int) -> bool:
    """True once the process catches SIGTERM: depthkit's early handler is in (Python itself never catches it)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            line = next(ln for ln in fh if ln.startswith("SigCgt:"))
    except (OSError, StopIteration):
        return False
    return bool(int(line.split()[1], 16) & (1 << (signal.SIGTERM - 1)))


@pytest.mark.usefixtures("sigint_default")
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc to see the handler")
@pytest.mark.parametrize("delay", [0.0, 0.005, 0.02, 0.05, 0.1])
def test_ctrl_c_in_the_first_moments_of_run_is_one_line(inputs, tmp_path, delay):
    """A real SIGINT `delay` s after the early handler is in (while click, the subcommand and the stages load)."""
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "depthkit.cli.main", "-q", *map(str, run_args(inputs, out))],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=child_env())
    deadline = time.monotonic() + 60
    while proc.poll() is None and not catches_sigterm(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.0005)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if proc.returncode == 0:  # the run was quicker than the delay: it finished whole
        assert read_manifest(out) is not None and changed_files(out) == []
        return
    assert proc.returncode == 130 and len(lines) == 1 and "Traceback" not in err, (proc.returncode, err)
    assert lines[0].startswith("depthkit: error: interrupted by SIGINT"), err
    assert list(tmp_path.iterdir()) == []
