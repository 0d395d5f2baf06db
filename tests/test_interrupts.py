"""Ctrl-C and friends on real `tendonplan` processes: inside an IPOPT solve, in a worker pool, twice,
SIGTERM, and SIGKILL of the main process (its workers must not live on)."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

CLI = [sys.executable, "-m", "tendonplan"]
# IPOPT starts that can run for their whole 20 s budget: tolerances (1e-30, the acceptable level
# too) that no iterate meets, for a target within reach whose approach (straight up, low by the
# base) the arm cannot take, so that some start wanders. The iteration log (print_level 5) tells
# the test when a solve is deep under way.
LONG_SOLVE_PRESET = """\
[ik]
max_iter = 1000000
max_solve_s = 20.0
ipopt_tol = 1e-30
max_starts = 1
diagnose_starts = 1

[ik.extra]
acceptable_tol = 1e-30
print_level = 5
"""
ITERATION_ROW = re.compile(r"^\s*(\d+)r?\s+[-+]?\d\.\d+e[-+]\d+", re.MULTILINE)
DEEP_ITERATION = 300  # well inside a solve, not at its start


class Commands:
    """`tendonplan` processes started by a test, each in a session of its own (so that a signal to
    its process group is what a terminal's Ctrl-C does); whatever is left is killed at the end."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, args: list[str], **kwargs) -> subprocess.Popen:
        kwargs.setdefault("stdout", subprocess.PIPE)
        proc = subprocess.Popen([*CLI, *args], stderr=subprocess.PIPE, text=True,
                                start_new_session=True, **kwargs)
        self.procs.append(proc)
        return proc

    def kill_all(self) -> None:
        for proc in self.procs:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
            for pipe in (proc.stdout, proc.stderr):
                if pipe is not None:
                    pipe.close()


@pytest.fixture
def commands() -> Iterator[Commands]:
    c = Commands()
    yield c
    c.kill_all()


def _wait_for(ready: Callable[[], bool], proc: subprocess.Popen, timeout_s: float, what: str) -> None:
    """Poll until `ready()`; fail if the process ends first or time runs out."""
    start = time.monotonic()
    while not ready():
        if proc.poll() is not None:
            pytest.fail(f"the command ended (code {proc.returncode}) before {what}: "
                        f"{proc.communicate()[1]}")
        if time.monotonic() - start > timeout_s:
            pytest.fail(f"no {what} within {timeout_s} s")
        time.sleep(0.05)


def _children(pid: int) -> list[int]:
    """Processes whose parent is `pid` (a /proc scan)."""
    kids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue  # gone meanwhile
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(entry.name))
    return kids


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for init to reap it is dead)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _stop(proc: subprocess.Popen, sig: signal.Signals, times: int = 1) -> tuple[str, float]:
    """Signal the process `times` times, 50 ms apart: SIGINT to its whole process group (as a
    terminal does), anything else to the process alone (as `kill PID` does). Returns the stderr
    and the seconds from the first signal to the end."""
    start = time.monotonic()
    for i in range(times):
        if i:
            time.sleep(0.05)
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
    _, err = proc.communicate(timeout=15)
    return err, time.monotonic() - start


# --- inside IPOPT ---------------------------------------------------------------------------------


def _ik_in_long_solve(commands: Commands, tmp_path: Path) -> tuple[subprocess.Popen, Path]:
    preset = tmp_path / "long.toml"
    preset.write_text(LONG_SOLVE_PRESET)
    log = tmp_path / "ik.log"
    with log.open("w") as fh:
        proc = commands.start(["ik", "--target", "0.3", "0", "0.2", "--approach", "0", "0", "1",
                               "--preset", str(preset)], stdout=fh,
                              env={**os.environ, "PYTHONUNBUFFERED": "1"})  # the log as it goes

    def deep_in_a_solve() -> bool:
        return any(int(n) >= DEEP_ITERATION for n in ITERATION_ROW.findall(log.read_text()))

    _wait_for(deep_in_a_solve, proc, 60, f"IPOPT iteration {DEEP_ITERATION}")
    return proc, log


@pytest.mark.parametrize(("sig", "code", "line"),
                         [pytest.param(signal.SIGINT, 130, "tendonplan: interrupted", id="SIGINT"),
                          pytest.param(signal.SIGTERM, 143, "tendonplan: terminated", id="SIGTERM")])
def test_signal_inside_ipopt_stops_the_ik(commands: Commands, tmp_path: Path, sig: signal.Signals,
                                          code: int, line: str) -> None:
    """CasADi turns the signal into an aborted solve and carries on; the IK must stop instead."""
    proc, log = _ik_in_long_solve(commands, tmp_path)
    err, took = _stop(proc, sig)
    assert proc.returncode == code, err
    assert err.strip().splitlines()[-1] == line
    assert "Traceback" not in err
    assert "KeyboardInterruptException" in err  # casadi did catch it inside the solve
    assert "status:" not in log.read_text()  # no result printed
    assert took < 5.0


# --- worker processes -----------------------------------------------------------------------------


def _workspace_running(commands: Commands, tmp_path: Path) -> tuple[subprocess.Popen, list[int], Path]:
    """A long `analyze workspace --workers 2`, once it has saved a chunk; its worker pids."""
    out = tmp_path / "ws"
    proc = commands.start(["analyze", "workspace", "--samples", "3e6", "--workers", "2",
                           "--no-plots", "-o", str(out)])
    _wait_for(lambda: len(_children(proc.pid)) >= 2 and any(tmp_path.rglob("chunk_*.npz")),
              proc, 90, "two workers and a finished chunk")
    return proc, _children(proc.pid), out


def _assert_stopped_cleanly(err: str, workers: list[int], out: Path) -> None:
    assert "Traceback" not in err
    assert not [w for w in workers if _alive(w)], "worker processes outlived the command"
    assert not out.exists()  # nothing half-written where the results go
    chunks = list(out.parent.rglob("chunk_*.npz"))
    assert chunks  # the finished chunks stay, whole, for the resume
    for chunk in chunks:
        with np.load(chunk) as data:
            assert len(data["sigma_min"]) > 0


@pytest.mark.parametrize(("sig", "code", "line"),
                         [pytest.param(signal.SIGINT, 130, "tendonplan: interrupted", id="SIGINT"),
                          pytest.param(signal.SIGTERM, 143, "tendonplan: terminated", id="SIGTERM")])
def test_signal_stops_the_workspace_pool(commands: Commands, tmp_path: Path, sig: signal.Signals,
                                         code: int, line: str) -> None:
    proc, workers, out = _workspace_running(commands, tmp_path)
    err, took = _stop(proc, sig)
    assert proc.returncode == code, err
    assert err.strip() == line  # and not a word from the workers
    _assert_stopped_cleanly(err, workers, out)
    assert took < 5.0


def test_second_ctrl_c_exits_at_once(commands: Commands, tmp_path: Path) -> None:
    """Whether the second signal finds the first one's cleanup still running (our handler exits
    with 130) or Python already finalising (default disposition: killed by SIGINT), it ends now."""
    proc, workers, out = _workspace_running(commands, tmp_path)
    err, took = _stop(proc, signal.SIGINT, times=2)
    assert proc.returncode in (130, -signal.SIGINT), err
    assert "tendonplan: interrupted" in err
    _assert_stopped_cleanly(err, workers, out)
    assert took < 3.0


def test_workers_die_with_a_killed_parent(commands: Commands, tmp_path: Path) -> None:
    """SIGKILL gives the main process no say: the workers must notice on their own (PDEATHSIG)."""
    proc, workers, _ = _workspace_running(commands, tmp_path)
    proc.kill()
    proc.communicate(timeout=15)
    start = time.monotonic()
    while any(_alive(w) for w in workers) and time.monotonic() - start < 5.0:
        time.sleep(0.05)
    assert not [w for w in workers if _alive(w)], "workers outlived a SIGKILLed parent by 5 s"
