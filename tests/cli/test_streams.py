"""Standard streams that are closed, full or gone: one line and the right exit code, outputs unchanged."""
from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reliability"))
from cases import child_env, tree_hash  # noqa: E402

CLI = [sys.executable, "-m", "depthkit.cli.main"]


def closing(*fds: int):
    """A preexec_fn that closes the child's standard descriptors `fds`, as `cmd >&- 2>&-` does."""
    def close() -> None:
        for fd in fds:
            os.close(fd)
    return close


def full_stderr() -> None:
    """A preexec_fn that points the child's descriptor 2 at /dev/full (every write: ENOSPC), as `2>/dev/full` does."""
    full = os.open("/dev/full", os.O_WRONLY)
    os.dup2(full, 2)
    os.close(full)


def test_a_run_with_stdout_and_stderr_closed_writes_the_same_outputs(tmp_path, samples_dir) -> None:
    """Closed descriptors 1 and 2 get /dev/null first: no file the run opens can take their place. A standard
    error that cannot be written (a full device) loses its messages, not the run."""
    def run(name: str, prepare) -> dict[str, str]:
        out = tmp_path / name
        done = subprocess.run([*CLI, "run", str(samples_dir / "room.yaml"), "--out", str(out)],
                              stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                              stderr=None if prepare is full_stderr else subprocess.PIPE, preexec_fn=prepare,
                              env=child_env())
        assert done.returncode == 0, done
        return tree_hash(out)

    runs = {"plain": closing(), "closed": closing(0, 1, 2)}
    if os.path.exists("/dev/full"):
        runs["stderr-full"] = full_stderr
    with ThreadPoolExecutor(2) as pool:
        found = dict(zip(runs, pool.map(run, runs, runs.values()), strict=True))
    plain = found["plain"]
    assert any(p.endswith(".ply") for p in plain)
    for name, tree in found.items():
        assert set(tree) == set(plain), name
        assert sorted(p for p in plain if plain[p] != tree[p]) in ([], ["timings.json"]), name


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full on this system")
@pytest.mark.parametrize("args", [["pipelines", "list"], ["--help"], ["--version"]])
def test_stdout_on_a_full_device_is_one_line(args) -> None:
    with open("/dev/full", "w") as full:
        done = subprocess.run([*CLI, *args], stdout=full, stderr=subprocess.PIPE, text=True, env=child_env())
    assert done.returncode == 1
    assert done.stderr == "depthkit: error: cannot write to standard output (No space left on device)\n"


@pytest.mark.parametrize("args", [["plugins", "list"], ["--help"], ["pipelines", "show", "nyu"]])
def test_a_closed_stdout_pipe_is_a_quiet_exit_141(args) -> None:
    """`depthkit plugins | head -0`: the reader went away; no message, and 128 + SIGPIPE as a shell reports for
    any Unix tool a closed pipe cut short. Was: exit 1 (click's own EPIPE handling), or 0 when only the last
    flush failed."""
    child = subprocess.Popen([*CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=child_env())
    assert child.stdout is not None and child.stderr is not None
    child.stdout.close()
    err = child.stderr.read().decode()
    assert child.wait(timeout=60) == 141, err
    assert err == "" if args[0] != "pipelines" else err.endswith("nyu.yaml\n") and err.count("\n") == 1, err


def test_a_broken_pipe_of_the_commands_own_is_named_not_silent(capsys) -> None:
    """A BrokenPipeError from a worker's pipe (stdout and stderr fine) was a silent exit 1, as click makes any
    EPIPE; it is one line now."""
    import errno

    from depthkit.cli.errors import PipeError, run_guarded

    def worker_gone():
        raise PipeError(BrokenPipeError(errno.EPIPE, "Broken pipe"))

    assert run_guarded(worker_gone) == 1
    assert capsys.readouterr().err == "depthkit: error: Broken pipe\n"


def test_bad_input_with_stderr_closed_still_exits_1_and_writes_nothing(tmp_path, samples_dir) -> None:
    out = tmp_path / "out"
    done = subprocess.run([*CLI, "run", str(samples_dir / "room.yaml"), "--rgb", str(tmp_path / "nope.png"),
                           "--out", str(out)], stdout=subprocess.PIPE, preexec_fn=closing(2), env=child_env())
    assert done.returncode == 1 and not out.exists() and done.stdout == b""


def test_a_removed_current_folder_is_named(tmp_path, samples_dir) -> None:
    gone = tmp_path / "gone"
    gone.mkdir()

    def enter_and_remove() -> None:
        os.chdir(gone)
        os.rmdir(gone)

    done = subprocess.run([*CLI, "run", str(samples_dir / "room.yaml"), "--out", "out"], capture_output=True,
                          text=True, preexec_fn=enter_and_remove, env=child_env())
    assert done.returncode == 1
    assert done.stderr.startswith("depthkit: error: the current folder no longer exists")
    assert done.stderr.count("\n") == 1
