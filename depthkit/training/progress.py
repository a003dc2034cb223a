"""A dependency-free progress bar on stderr: redrawn in place on a terminal, a few lines in a log file."""
from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """`with Progress(total, "epoch 1/15") as bar: bar.update(loss=0.3)`; silent when `enabled` is False."""

    def __init__(self, total: int, desc: str, enabled: bool = True, stream: TextIO | None = None, width: int = 24) -> None:
        self.total, self.desc, self.enabled = max(int(total), 1), desc, enabled
        self.stream = stream or sys.stderr
        self.width, self.done, self.start = width, 0, time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_logged = -1

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: object) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()

    def update(self, n: int = 1, **stats: float) -> None:
        self.done += n
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.start
        rate = elapsed / max(self.done, 1)
        eta = rate * (self.total - self.done)
        fill = int(self.width * self.done / self.total)
        extra = " ".join(f"{k} {v:.4g}" for k, v in stats.items())
        line = (f"{self.desc} [{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} "
                f"{rate:.2f} s/it eta {eta:.0f} s {extra}")
        if self.tty:
            self.stream.write("\r" + line)
        else:  # a log file: one line at every quarter
            quarter = 4 * self.done // self.total
            if quarter == self._last_logged:
                return
            self._last_logged = quarter
            self.stream.write(line + "\n")
        self.stream.flush()
