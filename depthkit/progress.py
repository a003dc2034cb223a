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

    def __enter__(self) -> Progress:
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


class RunProgress:
    """One bar for a multi-frame run: `label: [####----] k/n  done d, failed f, skipped s  r frames/s, eta e s  name`.

    Skipped frames (resumed) are instant and left out of the rate and the ETA. On a TTY the
    line is rewritten in place (at most 10 times a second); in a log file every frame gets a line.
    """

    def __init__(self, total: int, label: str = "run", enabled: bool = True) -> None:
        self.total, self.label, self.enabled = total, label, enabled
        self.counts = {"done": 0, "failed": 0, "skipped": 0}
        self.t0 = time.perf_counter()
        self._tty = sys.stderr.isatty()
        self._last = 0.0

    def start(self) -> None:
        """Restart the clock (call when the workers are ready, so start-up is not in the rate)."""
        self.t0 = time.perf_counter()

    def step(self, status: str, name: str = "") -> None:
        self.counts[status] = self.counts.get(status, 0) + 1
        if not self.enabled:
            return
        finished = sum(self.counts.values())
        now = time.perf_counter()
        if finished < self.total and ((self._tty and now - self._last < 0.1)
                                      or (not self._tty and status == "skipped")):
            return
        self._last = now
        ran = self.counts["done"] + self.counts["failed"]
        rate = ran / max(now - self.t0, 1e-9) if ran else 0.0
        eta = f"eta {(self.total - finished) / rate:.0f} s" if rate > 0 else "eta ?"
        width = 20
        filled = int(width * finished / max(self.total, 1))
        c = self.counts
        line = (f"{self.label}: [{'#' * filled}{'-' * (width - filled)}] {finished}/{self.total}  "
                f"done {c['done']}, failed {c['failed']}, skipped {c['skipped']}  {rate:.2f} frames/s, {eta}  "
                f"{name}").rstrip()
        if self._tty:
            print("\r" + line + "\033[K", end="\n" if finished >= self.total else "", file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        """End a rewritten line that did not reach the total (an interrupted run)."""
        if self.enabled and self._tty and sum(self.counts.values()) < self.total:
            print(file=sys.stderr, flush=True)
