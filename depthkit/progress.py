"""Progress lines on stderr for multi-frame or multi-step work (quiet with `enabled=False`)."""
from __future__ import annotations

import sys
import time


class Progress:
    """`label: [####----] k/n name  s/<unit>, eta  stats` on stderr; one line rewritten in place on a TTY.

    In a log file (no TTY) every step gets a line, or with `log_quarters` only the first
    step of each quarter (for long training epochs). Usable as a context manager.
    """

    def __init__(self, total: int, label: str = "depthkit", enabled: bool = True, unit: str = "frame",
                 log_quarters: bool = False) -> None:
        self.total = total
        self.label = label
        self.enabled = enabled
        self.unit = unit
        self.log_quarters = log_quarters
        self.done = 0
        self.t0 = time.perf_counter()
        self._tty = sys.stderr.isatty()
        self._last_quarter = -1

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: object) -> None:
        if self.enabled and self._tty and self.done < self.total:  # interrupted: end the rewritten line
            print(file=sys.stderr, flush=True)

    def step(self, name: str = "", extra: str = "", **stats: float) -> None:
        """One unit done; `stats` (e.g. loss=0.3) are shown as `key value` after `extra`."""
        self.done += 1
        if not self.enabled:
            return
        if not self._tty and self.log_quarters:
            quarter = 4 * self.done // max(self.total, 1)
            if quarter == self._last_quarter:
                return
            self._last_quarter = quarter
        elapsed = time.perf_counter() - self.t0
        per = elapsed / max(self.done, 1)
        eta = per * (self.total - self.done)
        width = 20
        filled = int(width * self.done / max(self.total, 1))
        bar = "#" * filled + "-" * (width - filled)
        parts = [f"{self.label}: [{bar}] {self.done}/{self.total}", name, f"{per:.2f} s/{self.unit}, eta {eta:.0f} s",
                 extra, *(f"{k} {v:.4g}" for k, v in stats.items())]
        line = " ".join(p for p in parts if p)
        if self._tty:
            end = "\n" if self.done >= self.total else ""
            print("\r" + line, end=end, file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)
