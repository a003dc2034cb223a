"""`python claim_racer.py BARRIER ARGS...`: the real `depthkit ARGS...`, held at the moment it takes its output
folder (`RunFolder.open` for batch/evaluate, `StagedFolder.open` for run/fuse) until the file BARRIER exists
(it creates `BARRIER.PID` when it gets there), so
that several processes started by a test take the same folder in the same instant (the import time of each
process, which varies by seconds on a loaded machine, would otherwise keep them apart)."""
from __future__ import annotations

import os
import sys
import time
from typing import Any


def gated(fn: Any, barrier: str) -> Any:
    """`fn`, waiting first until `barrier` exists (having said so in the file `BARRIER.PID`)."""
    def wait_then(*args: Any, **kwargs: Any) -> Any:
        open(f"{barrier}.{os.getpid()}", "w").close()
        while not os.path.exists(barrier):
            time.sleep(0.0002)
        return fn(*args, **kwargs)
    return wait_then


def main() -> None:
    from depthkit.cli.main import main as cli
    from depthkit.io.outfolder import StagedFolder
    from depthkit.runner.folder import RunFolder

    barrier = sys.argv[1]
    RunFolder.open = gated(RunFolder.open, barrier)  # type: ignore[method-assign]
    StagedFolder.open = gated(StagedFolder.open, barrier)  # type: ignore[method-assign]
    sys.argv = ["depthkit", *sys.argv[2:]]
    cli()


if __name__ == "__main__":
    main()
