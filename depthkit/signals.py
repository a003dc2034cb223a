"""SIGINT and SIGTERM as a clean unwind: both raise `Interrupted`, so `finally` blocks run.

Python raises `KeyboardInterrupt` for SIGINT by default, but SIGTERM kills the
process on the spot and leaves half-written staging folders behind. Inside
`handle_signals()` either signal raises `Interrupted` (a `KeyboardInterrupt`, so no
`except Exception` swallows it) in the main thread, once: later signals are then
ignored until the outermost block ends, so a second Ctrl-C cannot cut the clean-up
short. `signals_blocked()` defers them (whatever handler is in force) around a short
critical section (swapping an output folder into place, removing a staging folder) so
that it is never cut in half.

A signal whose exception is lost on the way still stops the work:
- Python runs handlers between bytecodes, also inside a Python function that C code
  calls back (numba's LLVM object cache via ctypes, a `__del__`, a weakref callback):
  there the exception cannot propagate and Python would print "Exception ignored …".
  The `sys.unraisablehook` (and `sys.excepthook`, which C code's `PyErr_Print` calls) of the block
  says nothing and sends the signal again 10 ms later, when control is most likely back in ordinary
  code; so for an exception raised while the `Interrupted` was on its way (an import it cut short);
- an interrupted native `import` turns it into an ImportError: code that handles errors
  calls `check()` at safe points (after each frame, before a swap), and the CLI asks
  `received()` before it reports an error.

The blocks nest (the CLI's, a command's, the runner's): only the outermost one installs
and restores the handlers. A signal ignored on entry (nohup, `cmd &` in a
non-interactive shell) stays ignored. Outside the main thread (where Python cannot
install handlers) the blocks do nothing.
"""
from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

CAUGHT = (signal.SIGINT, signal.SIGTERM)
#: Seconds after which a signal swallowed by native code is sent again.
REDELIVER_SECONDS = 0.01


class Interrupted(KeyboardInterrupt):
    """Raised by the handlers of `handle_signals`; `exit_code` is 128 + the signal number."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class _State:
    depth = 0  # nesting of handle_signals blocks in the main thread
    signum: int | None = None  # the signal the current (or last) outermost block saw
    raised = False  # its Interrupted is on the way up: later signals are ignored
    swallowing = False  # a hook is arming the redelivery of a swallowed Interrupted (`_swallowed`)


_state = _State()


def _raise(signum: int, _frame: Any) -> None:
    _state.signum = signum
    if _state.raised:
        return
    _state.raised = True
    raise Interrupted(signum)


def received() -> int | None:
    """The signal the current (or the last) outermost `handle_signals` block saw, or None.

    E.g. to tell an ImportError that a Ctrl-C caused inside a native module's import from a real one.
    """
    return _state.signum


def raised_by_code(err: BaseException) -> bool:
    """Whether a `KeyboardInterrupt` came from code (a plugin's `raise KeyboardInterrupt`), not from a signal.

    Inside a `handle_signals` block (main thread, SIGINT ours or ignored) a real Ctrl-C raises
    `Interrupted` and is recorded in `received()`, so a plain `KeyboardInterrupt` while no signal
    came is code's own. Outside a block nobody can tell them apart: False (treat it as a Ctrl-C).
    """
    return (isinstance(err, KeyboardInterrupt) and not isinstance(err, Interrupted) and _state.depth > 0
            and _state.signum is None and threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGINT) in (_raise, signal.SIG_IGN))


def check() -> None:
    """Raise `Interrupted` again if a signal came inside the block but its exception was lost on the way."""
    if _state.depth and _state.signum is not None:
        raise Interrupted(_state.signum)


@contextlib.contextmanager
def handle_signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise `Interrupted` (once) inside the block; the old handlers come back after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _state.depth += 1
    if _state.depth > 1:  # an enclosing block has the handlers in
        try:
            yield
        finally:
            _state.depth -= 1
        return
    _state.signum, _state.raised = None, False
    old = {s: signal.getsignal(s) for s in CAUGHT}
    old_hook, old_excepthook = sys.unraisablehook, sys.excepthook
    try:
        for s in CAUGHT:
            # An ignored signal stays ignored, on purpose: a shell starts `depthkit batch … &` (in a
            # script) or `nohup depthkit …` with SIGINT ignored so that a Ctrl-C in the terminal does
            # not reach the background job, and like other Unix tools depthkit honours that. (Tests
            # that send SIGINT to a child must give it SIGINT at its default: tests/conftest.py.)
            if old[s] is not signal.SIG_IGN:
                signal.signal(s, _raise)
        sys.unraisablehook = _redeliver(old_hook)
        sys.excepthook = _redeliver_printed(old_excepthook)
        yield
    finally:
        _state.depth -= 1
        sys.unraisablehook, sys.excepthook = old_hook, old_excepthook
        for s, handler in old.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)


def _signal_of(err: BaseException | None) -> int | None:
    """The signal number when `err` is an `Interrupted`, or was raised while one was on its way (an
    import the signal cut short turns into an ImportError whose context is the `Interrupted`); else None."""
    for _ in range(32):  # a chain of causes/contexts, never a cycle for long
        if err is None:
            return None
        if isinstance(err, Interrupted):
            return err.signum
        err = err.__cause__ or err.__context__
    return None


def _swallowed(err: BaseException | None) -> bool:
    """Native code reported an exception the signal caused instead of raising it: say nothing, signal again soon."""
    signum = _signal_of(err)
    if signum is None:
        return False
    timer = threading.Timer(REDELIVER_SECONDS, _send_again, (signum,))
    timer.daemon = True
    # `raised` stays True while the timer starts: `start` waits for the new thread, and a signal that came in that
    # wait (the timer's own, on a loaded machine) raised inside this hook, where Python drops it, and with `raised`
    # then True no delivery came again: the interruption was lost
    _state.swallowing = True
    try:
        timer.start()
    finally:
        _state.swallowing = False
        _state.raised = False  # it never got out: the next delivery raises again
    return True


def _redeliver(previous: Any) -> Any:
    """An `unraisablehook` for an `Interrupted` that native code swallowed: quiet, and the signal again soon.

    After a signal, any other "Exception ignored" report is quiet too: it is the interruption's own
    debris (a `__del__` of an object whose `__init__` the signal cut short, e.g. llvmlite's object
    cache while numba loads its cached kernels), and the run is ending with its one line anyway.
    """
    def hook(unraisable: Any) -> None:
        if not _swallowed(unraisable.exc_value) and _state.signum is None:
            previous(unraisable)
    return hook


def _redeliver_printed(previous: Any) -> Any:
    """The same for native code that prints an exception (`PyErr_Print`, through `sys.excepthook`): an
    `Interrupted` that an import inside C code reported this way would otherwise print a traceback."""
    def hook(kind: Any, value: BaseException, tb: Any) -> None:
        if not _swallowed(value) and _state.signum is None:
            previous(kind, value, tb)
    return hook


def _send_again(signum: int) -> None:
    while _state.depth and _state.swallowing:  # the hook that armed this timer has not finished arming it
        time.sleep(REDELIVER_SECONDS)
    if _state.depth and not _state.raised:  # the block is still open and nothing is on its way up
        os.kill(os.getpid(), signum)


@contextlib.contextmanager
def signals_blocked() -> Iterator[None]:
    """Hold SIGINT/SIGTERM back until the block ends; then they take effect as they would have.

    Done with a recording handler rather than the signal mask: the kernel hands a
    process-directed signal to any thread that does not block it (torch and Open3D
    run thread pools), and Python then runs its handler in the main thread anyway.
    Outside the main thread this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    old = {s: signal.getsignal(s) for s in CAUGHT}
    for s in CAUGHT:
        if old[s] is not signal.SIG_IGN:
            signal.signal(s, lambda signum, _frame: pending.append(signum))
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        if pending:
            _deliver(pending[0], old[signal.Signals(pending[0])])


def _deliver(signum: int, handler: Any) -> None:
    """Act on a signal that arrived during `signals_blocked` as the handler in force would have."""
    if handler is signal.SIG_IGN:
        return
    if handler in (signal.SIG_DFL, None):
        os.kill(os.getpid(), signum)  # default action (terminate), now that the critical section is done
        return
    handler(signum, None)
