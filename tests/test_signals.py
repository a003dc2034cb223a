"""SIGTERM and SIGINT unwind like an exception inside `handle_signals`, and wait inside `signals_blocked`.

Each test sets up the dispositions it tests (Python's own SIGINT handler, SIGTERM's default):
a `pytest` started in the background of a non-interactive shell (`cmd &`, nohup, some CI
runners) inherits SIGINT ignored, and `handle_signals` rightly leaves an ignored signal ignored.
"""
from __future__ import annotations

import os
import signal

import pytest

from depthkit.signals import Interrupted, check, handle_signals, received, signals_blocked


@pytest.fixture(autouse=True)
def default_dispositions():
    """SIGINT -> KeyboardInterrupt and SIGTERM -> default for the test, whatever this process inherited."""
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    yield
    for s, handler in old.items():
        signal.signal(s, handler)


def spin() -> None:
    for _ in range(10**6):  # the handler runs between bytecodes
        pass


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_raises_interrupted_and_finally_runs(signum) -> None:
    cleaned = []
    with pytest.raises(Interrupted) as info, handle_signals():
        try:
            os.kill(os.getpid(), signum)
            spin()
        finally:
            cleaned.append(True)
    assert cleaned == [True] and info.value.signum == signum and info.value.exit_code == 128 + signum
    assert received() == signum
    assert signal.getsignal(signal.SIGTERM) is not None  # old handlers restored


def test_blocked_signal_arrives_after_the_critical_section() -> None:
    order = []
    with pytest.raises(Interrupted), handle_signals():
        with signals_blocked():
            os.kill(os.getpid(), signal.SIGTERM)
            order.append("critical section finished")
        order.append("not reached")
    assert order == ["critical section finished"]


def interrupted_inside_qsort(compare_fn, n: int, wait_s: float) -> None:
    """Sort n ints with C's qsort calling the Python `compare_fn` (as llvmlite's ctypes callbacks run Python inside
    native code), inside `handle_signals`, then wait up to `wait_s` for the signal to come back: Interrupted must
    come out."""
    import ctypes
    import time

    libc = ctypes.CDLL(None)
    compare = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_int))
    values = (ctypes.c_int * n)(*range(n, 0, -1))
    callback = compare(compare_fn)
    with pytest.raises(Interrupted), handle_signals():
        libc.qsort(values, len(values), ctypes.sizeof(ctypes.c_int), callback)
        deadline = time.perf_counter() + wait_s
        while time.perf_counter() < deadline:  # the signal comes back after qsort returned
            time.sleep(0.001)


def test_a_signal_swallowed_by_a_native_callback_is_sent_again(capfd) -> None:
    """numba's LLVM callbacks (ctypes) swallow exceptions: the interruption must still happen, silently.

    (The callback itself is cut short, as any interruption cuts work short; the run unwinds anyway.)
    """
    import time

    sent = []

    def slow_compare(a, b):  # Python code running inside C's qsort, like a ctypes callback of llvmlite
        if not sent:
            sent.append(True)
            os.kill(os.getpid(), signal.SIGTERM)
        t = time.perf_counter()
        while time.perf_counter() - t < 0.002:
            pass
        return a[0] - b[0]

    interrupted_inside_qsort(slow_compare, 40, 5)
    assert "Exception ignored" not in capfd.readouterr().err  # and the interruption still came


@pytest.mark.parametrize("report", ["printed", "unraisable"])
def test_an_import_error_the_signal_caused_and_native_code_reported_is_quiet(capfd, report) -> None:
    """C code that imports a module and reports its failure itself (PyErr_Print -> sys.excepthook, or the
    unraisable hook): an ImportError raised while the Interrupted was on its way stays quiet, and the
    signal comes again."""
    import sys
    import time
    from types import SimpleNamespace

    with pytest.raises(Interrupted) as info, handle_signals():
        try:
            try:
                raise Interrupted(signal.SIGTERM)
            except Interrupted:
                raise ImportError("partially initialised module")  # noqa: B904 (the context is the point)
        except ImportError as err:
            if report == "printed":
                sys.excepthook(type(err), err, err.__traceback__)
            else:
                sys.unraisablehook(SimpleNamespace(exc_type=type(err), exc_value=err,
                                                   exc_traceback=err.__traceback__, err_msg=None, object=None))
        deadline = time.perf_counter() + 5
        while time.perf_counter() < deadline:
            time.sleep(0.001)
    assert info.value.signum == signal.SIGTERM
    assert capfd.readouterr().err == ""


def test_debris_of_an_interruption_reported_by_native_code_is_quiet(monkeypatch) -> None:
    """A `__del__` of an object the signal cut short in its `__init__` fails later ("Exception ignored ...",
    e.g. llvmlite's object cache): after a signal that report says nothing; before one it is reported."""
    import sys
    from types import SimpleNamespace

    reported = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: reported.append(str(u.exc_value)))

    def report(err):
        sys.unraisablehook(SimpleNamespace(exc_type=type(err), exc_value=err, exc_traceback=None,
                                           err_msg="Exception ignored in", object=None))

    with pytest.raises(Interrupted), handle_signals():
        report(AttributeError("before any signal"))
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            spin()
        finally:
            report(AttributeError("'_ObjectCacheRef' object has no attribute '_ptr'"))
    assert reported == ["before any signal"]


def test_a_second_signal_during_the_clean_up_is_ignored() -> None:
    cleaned = []
    with pytest.raises(Interrupted) as info, handle_signals():
        try:
            os.kill(os.getpid(), signal.SIGINT)
            spin()
        finally:
            os.kill(os.getpid(), signal.SIGTERM)  # e.g. a second Ctrl-C, or a supervisor's SIGTERM
            spin()
            cleaned.append(True)
    assert cleaned == [True] and info.value.signum == signal.SIGINT


def test_blocks_nest_and_only_the_outermost_restores_the_handlers() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with handle_signals():
        mine = signal.getsignal(signal.SIGTERM)
        assert mine is not before
        with handle_signals():
            assert signal.getsignal(signal.SIGTERM) is mine
        assert signal.getsignal(signal.SIGTERM) is mine  # the inner block left the outer's handler in
        with pytest.raises(Interrupted):
            os.kill(os.getpid(), signal.SIGTERM)
            spin()
    assert signal.getsignal(signal.SIGTERM) is before


def test_check_raises_for_a_signal_whose_exception_was_lost() -> None:
    with handle_signals():
        check()  # nothing came: no-op
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            spin()
        except Interrupted:
            pass  # e.g. an interrupted native import that became an ImportError someone handled
        with pytest.raises(Interrupted):
            check()
    check()  # outside a block it never raises


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_ignored_on_entry_stays_ignored(signum) -> None:
    signal.signal(signum, signal.SIG_IGN)  # as nohup / `cmd &` leave it
    with handle_signals():
        assert signal.getsignal(signum) is signal.SIG_IGN
        with signals_blocked():
            os.kill(os.getpid(), signum)
        os.kill(os.getpid(), signum)
        spin()
    assert signal.getsignal(signum) is signal.SIG_IGN and received() is None


def test_a_keyboard_interrupt_without_a_signal_is_codes_own() -> None:
    from depthkit.signals import raised_by_code

    assert not raised_by_code(KeyboardInterrupt())  # outside a block nobody can tell it from a Ctrl-C
    with handle_signals():
        assert raised_by_code(KeyboardInterrupt())
        assert not raised_by_code(Interrupted(signal.SIGINT))
        with pytest.raises(Interrupted):
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(100):  # the handler runs between bytecodes
                pass
        assert not raised_by_code(KeyboardInterrupt())  # a signal came: a plain one may be its echo


def test_a_signal_that_comes_while_the_redelivery_is_armed_is_not_lost(monkeypatch, capfd) -> None:
    """`Timer.start` waits for its thread; on a loaded machine the timer's own signal came in that wait, raised inside
    the unraisable hook (where Python drops it) and left `raised` set, so no delivery came again: the run went on.
    Here the timer's start sends the signal itself, the worst timing, every time."""
    import threading

    import depthkit.signals as signals_module

    class LateStart(threading.Timer):
        def start(self) -> None:
            os.kill(os.getpid(), signal.SIGTERM)  # delivered in the main thread inside this hook
            spin()
            super().start()

    monkeypatch.setattr(signals_module.threading, "Timer", LateStart)
    sent = []

    def first_compare(a, b):
        if not sent:
            sent.append(True)
            os.kill(os.getpid(), signal.SIGTERM)
            spin()  # Interrupted raised here, inside C's qsort: ctypes swallows it
        return a[0] - b[0]

    interrupted_inside_qsort(first_compare, 8, 10)
    assert "Exception ignored" not in capfd.readouterr().err
