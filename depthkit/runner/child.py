"""Worker processes in a session of their own, so that a Ctrl-C at the terminal reaches the driver only.

multiprocessing's `spawn` starts a child in the driver's process group. A Ctrl-C at the terminal goes to
the whole group, and it reached a child still importing, before it could ignore SIGINT: a KeyboardInterrupt
traceback under the driver's one line (seen with `--jobs 2` in the first second of a run).
`ChildProcess` starts `python -m depthkit.runner.child` with `start_new_session=True`. The child takes
spawn's own preparation data (sys.path, the working folder, the main module), so it unpickles what a
spawned child would, then calls `target(conn, *args)`. The driver stops its children itself.

    child = ChildProcess("depthkit.runner.local:_pool_main", spec, out_dir)
    child.conn.recv(); child.join(5); child.is_alive()
"""
from __future__ import annotations

import contextlib
import importlib
import os
import socket
import subprocess
import sys
from typing import Any


class ChildProcess:
    """A running child: `conn` (a duplex `multiprocessing.connection.Connection`), `sentinel` (an fd that
    becomes readable when the child ends, for `multiprocessing.connection.wait`), and the few
    `multiprocessing.Process` methods the pool uses."""

    def __init__(self, target: str, *args: Any) -> None:
        from multiprocessing import spawn
        from multiprocessing.connection import Connection

        from depthkit.io.paths import root_while_cwd_gone

        ours, theirs = socket.socketpair()
        ended_r, ended_w = os.pipe()  # the child holds the write end: EOF here once it has ended
        # the current folder removed: the child starts in / (spawn's preparation data reads os.getcwd())
        with root_while_cwd_gone():
            try:
                self.popen = subprocess.Popen([sys.executable, "-m", "depthkit.runner.child", str(theirs.fileno())],
                                              pass_fds=(theirs.fileno(), ended_w), stdin=subprocess.DEVNULL,
                                              start_new_session=True)
            except BaseException:
                ours.close()
                os.close(ended_r)
                raise
            finally:
                theirs.close()
                os.close(ended_w)
            self.conn = Connection(ours.detach())
            self.sentinel = ended_r
            data = spawn.get_preparation_data("depthkit-worker")
        data["authkey"] = bytes(data["authkey"])  # an AuthenticationString pickles only inside Process.start
        self.conn.send(data)
        self.conn.send((target, args))

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def exitcode(self) -> int | None:
        """None while running; the exit status, or −N for a child ended by signal N (as multiprocessing)."""
        return self.popen.poll()

    def is_alive(self) -> bool:
        return self.popen.poll() is None

    def join(self, timeout: float | None = None) -> None:
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.popen.wait(timeout)

    def terminate(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            self.popen.terminate()

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            self.popen.kill()

    def close(self) -> None:
        """Close the connection and the sentinel (after the child has ended)."""
        with contextlib.suppress(OSError):
            self.conn.close()
        with contextlib.suppress(OSError):
            os.close(self.sentinel)


def die_with_parent(signum: int) -> None:
    """Linux: this process gets `signum` when the process that started it ends (even by kill -9), so no
    orphan writes on; a parent already gone ends it now. Elsewhere a no-op (its closed pipe stops it later)."""
    parent = os.getppid()
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signum)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return
    if os.getppid() != parent:  # it ended between the two calls (a parent may itself be pid 1, in a container)
        os._exit(1)


def main() -> None:
    """The child: prepare as a spawned child would, then run the target it is sent. A start-up failure is
    sent to the driver as `("error", text)`; a driver gone, before that or while the target talks to it, ends
    the child without a word."""
    from multiprocessing import spawn
    from multiprocessing.connection import Connection

    conn = Connection(int(sys.argv[1]))
    try:
        data = conn.recv()
        target, args = conn.recv()
    except (EOFError, OSError):  # the driver went away, or stopped, while this child started: nothing to say
        sys.exit(1)
    try:
        spawn.prepare(data)
        module, _, name = target.partition(":")
        run = getattr(importlib.import_module(module), name)
    except Exception as err:  # noqa: BLE001 - one line for the driver, which reports it
        # an OSError here is the child's own (was taken for "the driver went away": "died while starting (exit code
        # None)"), e.g. `python -` whose main module '<stdin>' spawn re-imports as a file
        main_path = data.get("init_main_from_path") if isinstance(err, OSError) else None
        why = (f"it re-imports the main module {main_path}, which is no file it can read "
               f"({getattr(err, 'strerror', None) or type(err).__name__}); run the code from a script file, "
               f"or with one job"
               if main_path else f"{type(err).__name__}: {err}")
        with contextlib.suppress(OSError):
            conn.send(("error", f"a worker could not start: {why}"))
        sys.exit(1)
    try:
        run(conn, *args)
    except (BrokenPipeError, ConnectionResetError, EOFError):  # the driver went away (Ctrl-C) mid-reply: no word
        sys.exit(1)


if __name__ == "__main__":
    main()
