"""Progress lines on stderr for multi-frame or multi-step work (quiet with `enabled=False`).

On a terminal the line is rewritten in place, each redraw fitted to the terminal's width (`COLUMNS`, else
stderr's size, never below `MIN_COLUMNS`): a longer line wraps, and every redraw then scrolls. The bar
shrinks first (and goes, on a very narrow terminal), then the end of the line is cut. `TERM=dumb` gets
no escape sequence (the rest of an older, longer line is blanked with spaces). In a log file (no
terminal) every line is written whole.
"""
from __future__ import annotations

import os
import sys
import time
import unicodedata

#: The narrowest terminal a line is fitted to (a smaller or unknown width counts as this).
MIN_COLUMNS = 20
#: The bar's width where the terminal has room.
BAR = 20


def eprint(text: str = "", end: str = "\n") -> None:
    """`text` on stderr, flushed; nothing where `sys.stderr` is None (pythonw, an embedding host): `print(...,
    file=sys.stderr)` writes to stdout there, so progress lines landed in a caller's captured output."""
    stream = sys.stderr
    if stream is not None:
        print(text, end=end, file=stream, flush=True)


def stderr_is_tty() -> bool:
    """Whether stderr is a terminal; False for a stream without `isatty` (a notebook's or a caller's own object,
    which was an AttributeError at the first progress bar) or a closed one."""
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def terminal_columns() -> int:
    """Columns of the terminal stderr writes to: `COLUMNS` when a positive integer, else stderr's size, else 80;
    at least `MIN_COLUMNS`."""
    env = os.environ.get("COLUMNS", "").strip()
    if env.isdigit() and int(env) > 0:
        return max(int(env), MIN_COLUMNS)
    try:
        columns = os.get_terminal_size(sys.stderr.fileno()).columns
    except (OSError, ValueError, AttributeError):
        columns = 0
    return max(columns or 80, MIN_COLUMNS)


def _cells(ch: str) -> int:
    """Terminal cells one character takes: 2 for wide (East Asian) ones, 0 for combining marks."""
    if unicodedata.combining(ch):
        return 0
    return 2 if unicodedata.east_asian_width(ch) in ("W", "F") else 1


def encodable(line: str) -> str:
    """`line` as stderr's encoding can write it: a character it has not (a frame name on LANG=C) as its `\\u...`
    escape, measured as written (and never a UnicodeEncodeError under PYTHONIOENCODING=ascii:strict)."""
    from depthkit.io.paths import shown, without_controls

    encoding = getattr(sys.stderr, "encoding", None) or "utf-8"
    line = shown(line)  # a name's undecodable bytes as \\xNN, as the error lines show them (not \\udcNN)
    # a control character of a frame name (a newline, ESC) as its escape: "n\\nl" broke the line in two in a log
    line = without_controls(line)
    try:
        return line.encode(encoding, "backslashreplace").decode(encoding, "replace")
    except LookupError:
        return line


def fit(line: str, columns: int) -> str:
    """`line` cut to fewer than `columns` cells (the last column is left free, so the cursor never wraps)."""
    room, used = columns - 1, 0
    for i, ch in enumerate(line):
        used += _cells(ch)
        if used > room:
            return line[:i]
    return line


def bar_text(done: int, total: int, width: int) -> str:
    """`[####----]` of `width` cells inside the brackets."""
    filled = int(width * done / max(total, 1))
    return f"[{'#' * filled}{'-' * (width - filled)}]"


def head(label: str, done: int, total: int, columns: int | None) -> str:
    """`label: [####----] k/n` with the bar narrowed to at most half the room `columns` leaves (None: a log
    file, the full bar), so what follows it still shows; without the bar where fewer than 4 cells would be left."""
    count = f"{done}/{total}"
    width = BAR if columns is None else min(BAR, (columns - 1 - len(f"{label}: [] {count}")) // 2)
    return f"{label}: {bar_text(done, total, width)} {count}" if width >= 4 else f"{label}: {count}"


class Redraw:
    """Writes a rewritten progress line on a terminal: fitted, and clearing what an older line left."""

    def __init__(self) -> None:
        self.dumb = os.environ.get("TERM", "").strip().lower() == "dumb"
        self.shown = 0

    def write(self, line: str, columns: int, last: bool) -> None:
        line = fit(encodable(line), columns)
        # TERM=dumb: no escape sequence; the rest of a longer line is blanked with spaces
        used = sum(map(_cells, line))
        tail = " " * max(0, min(self.shown, columns - 1) - used) if self.dumb else "\033[K"
        self.shown = used
        eprint("\r" + line + tail, end="\n" if last else "")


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
        self._tty = stderr_is_tty()
        self._redraw = Redraw()
        self._last_quarter = -1

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.enabled and self._tty and self.done < self.total:  # interrupted: end the rewritten line
            eprint()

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
        columns = terminal_columns() if self._tty else None
        parts = [head(self.label, self.done, self.total, columns), name, f"{per:.2f} s/{self.unit}, eta {eta:.0f} s",
                 extra, *(f"{k} {v:.4g}" for k, v in stats.items())]
        line = " ".join(p for p in parts if p)
        if columns is not None:
            self._redraw.write(line, columns, self.done >= self.total)
        else:
            eprint(encodable(line))


class RunProgress:
    """One bar for a multi-frame run: `label: [####----] k/n  done d, failed f, skipped s  r frames/s, eta e s  name`.

    Skipped frames (resumed) are instant and left out of the rate and the ETA. On a TTY the
    line is rewritten in place (at most 10 times a second); in a log file every frame gets a line.
    """

    def __init__(self, total: int, label: str = "run", enabled: bool = True) -> None:
        self.total, self.label, self.enabled = total, label, enabled
        self.counts = {"done": 0, "failed": 0, "skipped": 0}
        self.t0 = time.perf_counter()
        self._tty = stderr_is_tty()
        self._redraw = Redraw()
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
        c = self.counts
        columns = terminal_columns() if self._tty else None
        line = (f"{head(self.label, finished, self.total, columns)}  "
                f"done {c['done']}, failed {c['failed']}, skipped {c['skipped']}  {rate:.2f} frames/s, {eta}  "
                f"{name}").rstrip()
        if columns is not None:
            self._redraw.write(line, columns, finished >= self.total)
        else:
            eprint(encodable(line))

    def close(self) -> None:
        """End a rewritten line that did not reach the total (an interrupted run)."""
        if self.enabled and self._tty and sum(self.counts.values()) < self.total:
            eprint()
