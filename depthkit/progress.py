"""Progress lines on stderr for multi-frame work (quiet with `enabled=False`)."""
from __future__ import annotations

import sys
import time


class Progress:
    """`[k/n] name  s/frame  eta` lines on stderr; a single line rewritten in place on a TTY."""

    def __init__(self, total: int, label: str = "depthkit", enabled: bool = True) -> None:
        self.total = total
        self.label = label
        self.enabled = enabled
        self.done = 0
        self.t0 = time.perf_counter()
        self._tty = sys.stderr.isatty()

    def step(self, name: str = "", extra: str = "") -> None:
        self.done += 1
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.t0
        per = elapsed / max(self.done, 1)
        eta = per * (self.total - self.done)
        width = 20
        filled = int(width * self.done / max(self.total, 1))
        bar = "#" * filled + "-" * (width - filled)
        line = f"{self.label}: [{bar}] {self.done}/{self.total} {name} {per:.2f} s/frame, eta {eta:.0f} s {extra}".rstrip()
        if self._tty:
            end = "\n" if self.done >= self.total else ""
            print("\r" + line, end=end, file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)
