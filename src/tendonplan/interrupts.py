"""Ctrl-C and SIGTERM: stop the command at once, with exit code 128 + signal, even inside IPOPT.

CasADi (3.x) swallows Ctrl-C. Before every evaluation of an NLP function (f, g, their derivatives)
its OracleFunction calls `InterruptHandler::check()`, which for Python is `PyErr_CheckSignals()`:
that runs the Python SIGINT handler, whose KeyboardInterrupt becomes a C++
`KeyboardInterruptException`; casadi's IPOPT callbacks (ipopt_nlp.cpp) log
`WARNING("KeyboardInterruptException")` and rethrow it, IPOPT catches it as a foreign exception and
returns `NonIpopt_Exception_Thrown`, and the solver call returns normally (no exception, the Python
error dropped) with stats()["return_status"] == "NonIpopt_Exception_Thrown" ("unified_return_status"
SOLVER_RET_UNKNOWN, success False). The caller sees an ordinary failed solve and goes on.

So the command line (`cli.main`) installs `handling()`: a SIGINT/SIGTERM handler that records the
signal and raises `Interrupted` (a KeyboardInterrupt) so that Python code stops at once, and every
IPOPT call is followed by `raise_if_interrupted(solver)`, which re-raises what the C side swallowed.
Used as a library without our handler (Python's default SIGINT handling), the solver status alone
tells: `raise_if_interrupted` raises KeyboardInterrupt on it too.

A second signal while the first is being handled (pool shutdown, cleanup) exits at once with
`os._exit(128 + signal)`: nothing can hang it. Exit codes follow the shell's convention: 130 for
SIGINT, 143 for SIGTERM. Worker processes call `become_worker` so that they ignore SIGINT (the
parent coordinates the stop), die quietly on SIGTERM, and die with the parent even if it is
SIGKILLed.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any, Protocol

SIGNALS = (signal.SIGINT, signal.SIGTERM)
# What IPOPT reports when casadi turned a KeyboardInterrupt into a C++ exception: inside an
# evaluation (NonIpopt_Exception_Thrown), inside an iteration callback (User_Requested_Stop;
# tendonplan sets no callback, so no one else asks for that stop).
INTERRUPTED_STATUSES = frozenset({"NonIpopt_Exception_Thrown", "User_Requested_Stop"})
_PR_SET_PDEATHSIG = 1  # linux/prctl.h

_received: list[int] = []  # the signals seen since `handling()` was entered


class Interrupted(KeyboardInterrupt):
    """A SIGINT or SIGTERM that stops the command; `exit_code` is 128 + the signal number."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class _HasStats(Protocol):
    def stats(self) -> dict[str, Any]: ...


def message(signum: int) -> str:
    """The line the command prints when it stops on this signal."""
    return "tendonplan: terminated" if signum == signal.SIGTERM else "tendonplan: interrupted"


def exit_code(exc: BaseException) -> int:
    """128 + the signal that raised `exc`; a bare KeyboardInterrupt counts as SIGINT (130)."""
    return exc.exit_code if isinstance(exc, Interrupted) else 128 + signal.SIGINT


def _on_signal(signum: int, _frame: object) -> None:
    if _received:
        # The first signal's cleanup is still running (or stuck in C code): stop now.
        os.write(2, f"{message(signum)}\n".encode())
        os._exit(128 + signum)
    _received.append(signum)
    raise Interrupted(signum)


@contextlib.contextmanager
def handling() -> Iterator[None]:
    """Our SIGINT/SIGTERM handler for the duration (main thread only: Python's rule).

    Nested in an enclosing `handling()` or `install()` it changes nothing, so the signals seen stay
    known until the process ends and a second one still exits at once.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _on_signal) for s in SIGNALS}
    nested = all(h is _on_signal for h in previous.values())
    if not nested:
        _received.clear()
    try:
        yield
    finally:
        if not nested:
            for s, h in previous.items():
                signal.signal(s, h)
            _received.clear()


def install() -> None:
    """Our handler for the rest of the process (the console script: covers interpreter exit)."""
    for s in SIGNALS:
        signal.signal(s, _on_signal)


def interrupted() -> int | None:
    """The first signal our handler saw, if any."""
    return _received[0] if _received else None


def raise_if_interrupted(solver: _HasStats | None = None) -> None:
    """Re-raise an interrupt that C code (casadi's IPOPT) swallowed; call right after the solve.

    Raises Interrupted if our handler saw a signal, else KeyboardInterrupt if `solver`'s last
    solve was stopped by one (Python's default handler, library use).
    """
    if _received:
        raise Interrupted(_received[0])
    if solver is not None and _solver_status(solver) in INTERRUPTED_STATUSES:
        raise KeyboardInterrupt


def _solver_status(solver: _HasStats) -> str:
    try:
        return str(solver.stats().get("return_status", ""))
    except RuntimeError:  # no stats: the call failed before IPOPT ran
        return ""


# --- worker processes ----------------------------------------------------------------------------


@contextlib.contextmanager
def signals_blocked() -> Iterator[None]:
    """SIGINT/SIGTERM held back while worker processes are forked (they inherit our handler until
    `become_worker` runs); a signal that arrives meanwhile is delivered at the end."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def become_worker(parent: int) -> None:
    """In a worker process: ignore SIGINT (a terminal's Ctrl-C reaches the whole process group; the
    parent decides), die quietly on SIGTERM, and die with the parent `parent` (pid)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, SIGNALS)
    if not _die_with_parent():
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    if os.getppid() != parent:  # the parent died before we could ask to follow it
        os._exit(1)


def _die_with_parent() -> bool:
    """Linux: the kernel SIGKILLs us when the parent goes, however it goes (prctl PDEATHSIG)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent: int, period_s: float = 0.5) -> None:
    """Elsewhere: poll; an orphan is re-parented, so a changed parent pid means it died."""
    while os.getppid() == parent:
        time.sleep(period_s)
    os._exit(1)
