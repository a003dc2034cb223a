"""The checks the hostile tests share: a command refused in one line, in process (CliRunner) or as a program."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def one_line(result, code: int, *needles: str) -> str:
    """The one stderr line of a refused command: exit `code`, "depthkit: error: ", no internal error, each needle."""
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert result.exit_code == code and len(lines) == 1, (result.exit_code, result.output)
    assert lines[0].startswith("depthkit: error: ") and "internal error" not in lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def depthkit(*args: str | Path, env: dict[str, str] | None = None, cwd: Path | None = None,
             timeout: float = 120) -> subprocess.CompletedProcess:
    """`python -m depthkit.cli.main ARGS` in a child process (`cases.child_env`, plus `env`)."""
    from cases import child_env

    return subprocess.run([sys.executable, "-m", "depthkit.cli.main", *map(str, args)], capture_output=True,
                          text=True, env={**child_env(), **(env or {})}, cwd=cwd, timeout=timeout)


def refused(done: subprocess.CompletedProcess, code: int, *needles: str) -> str:
    """The one stderr line of a refused command: exit `code`, "depthkit: error: ", no traceback, each needle."""
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert done.returncode == code and len(lines) == 1, (done.returncode, done.stderr)
    assert lines[0].startswith("depthkit: error: ") and "internal error" not in lines[0], lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


#: The child: the command line run as a program (`python -m depthkit.cli.main ARGS`), with a real SIGINT sent to
#: itself at the moment the module named by argv[1] is first imported.
SIGINT_AT_IMPORT = """
import os, runpy, signal, sys
target = sys.argv.pop(1)
class Trap:
    def find_spec(self, name, path=None, target_=None):
        if name == target:
            sys.meta_path.remove(self)
            os.kill(os.getpid(), signal.SIGINT)
        return None
sys.meta_path.insert(0, Trap())
sys.argv[0] = "depthkit"
runpy.run_module("depthkit.cli.main", run_name="__main__")
"""
