"""The independent checker (plan/check.py) on the trajectories of an inspection run, against its
naive forms in the same run.

Each trajectory of `OUT` (a `tendonplan inspect` output folder; `make demo` writes `out/inspect`)
is checked three ways, and the three reports must be the same, field for field:

- **this checker**: the clearance's culls keep distances from earlier states (KeptDistances, plan/
  check_clearance.py), and the statics and cable terms take the whole trajectory at once;
- **coal every state**: the culls take every distance afresh at every state (the structure's
  ball distance by coal, the tubes' closed form), as before the kept distances;
- **state by state**: that, and also the balance, the cable lengths and the limit checks taken
  one state at a time (a naive form of this code, not the last release's: compare that one by
  running this script's first row on its tree).

Prints the time per second of motion and the ratios, and how many geometry states the kept
distances sent back to a fresh distance (structure and tubes, counted separately).

    python benchmarks/checker.py [OUT] [--stops N]
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from tendonplan.errors import UserInputError
from tendonplan.plan import check_arm, check_cables, check_report
from tendonplan.plan.check_clearance import KeptDistances
from tendonplan.plan.check_file import check_file
from tendonplan.report.trajectory import read_trajectory


@contextlib.contextmanager
def stale_as(replacement: Any) -> Iterator[None]:
    """`KeptDistances.stale` replaced for the block: replacement(kept_stale, kd, centres, clear)."""
    kept = KeptDistances.stale
    KeptDistances.stale = lambda kd, centres, clear: replacement(kept, kd, centres, clear)  # type: ignore[method-assign]
    try:
        yield
    finally:
        KeptDistances.stale = kept  # type: ignore[method-assign]


class StaleCount:
    """How many geometry states the kept distances were asked about, and how many went stale."""

    def __init__(self) -> None:
        self.asked = self.stale = 0

    def counting(self) -> contextlib.AbstractContextManager[None]:
        def stale(kept: Any, kd: KeptDistances, centres: np.ndarray, clear: Any) -> np.ndarray:
            out = kept(kd, centres, clear)
            self.asked, self.stale = self.asked + len(centres), self.stale + len(out)
            return out

        return stale_as(stale)


def coal_every_state() -> contextlib.AbstractContextManager[None]:
    """Kept distances that never prove anything: every geometry is asked afresh at every state."""
    return stale_as(lambda kept, kd, centres, clear: np.arange(len(centres)))


@contextlib.contextmanager
def state_by_state() -> Iterator[None]:
    """The balance, the cable lengths and the grid checks one state at a time."""
    Balance, Arm, Collector = check_arm.Balance, check_arm.Arm, check_report.Collector
    saved = Balance.at_many, Arm.lengths_many, Collector.within_each, check_cables.min_residuals

    def at_many(self, Q, dQ, accelerations):  # type: ignore[no-untyped-def]
        parts = [saved[0](self, Q[n:n + 1], dQ[n:n + 1], [a[n:n + 1] for a in accelerations])
                 for n in range(len(Q))]
        return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                [np.concatenate([p[2][i] for p in parts]) for i in range(len(accelerations))])

    def lengths_many(self, Q):  # type: ignore[no-untyped-def]
        return np.concatenate([saved[1](self, Q[n:n + 1]) for n in range(len(Q))])

    def within_each(self, t, term, subject, values, lo, hi, unit, tol):  # type: ignore[no-untyped-def]
        lo, hi = np.broadcast_to(lo, np.shape(values)), np.broadcast_to(hi, np.shape(values))
        for k in range(len(values)):
            self.below(k, t[k], term, subject, values[k], lo[k], unit, tol)
            self.above(k, t[k], term, subject, values[k], hi[k], unit, tol)

    def min_residuals(e, d):  # type: ignore[no-untyped-def]
        parts = [saved[3](e[n:n + 1], d[n:n + 1]) for n in range(len(e))]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    Balance.at_many, Arm.lengths_many, Collector.within_each = at_many, lengths_many, within_each
    check_cables.min_residuals = min_residuals
    try:
        with coal_every_state():
            yield
    finally:
        Balance.at_many, Arm.lengths_many, Collector.within_each, check_cables.min_residuals = saved


WAYS = {"this checker": contextlib.nullcontext, "coal every state": coal_every_state,
        "state by state": state_by_state}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", nargs="?", default="out/inspect", help="an inspect output folder (default "
                    "out/inspect, from `make demo`)")
    ap.add_argument("--stops", type=int, default=0, help="only the first N stops (default 0: all)")
    args = ap.parse_args()
    if args.stops < 0:
        ap.error(f"--stops must be >= 0, got {args.stops}")
    paths = sorted(Path(args.out).glob("stop*/trajectory.csv"))[: args.stops or None]
    if not paths:
        ap.error(f"{args.out}: no stopNNN/trajectory.csv (run `make demo` or `tendonplan inspect -o DIR`)")
    try:
        run(args.out, paths)
    except UserInputError as exc:
        ap.error(str(exc))
    except KeyboardInterrupt:
        sys.exit(130)


def run(out: str, paths: list[Path]) -> None:
    check_file(paths[0])  # imports and caches before timing
    seconds = dict.fromkeys(WAYS, 0.0)
    motion_s = samples = 0.0
    count = StaleCount()
    for path in paths:
        reports = {}
        for name, way in WAYS.items():
            with way(), (count.counting() if name == "this checker" else contextlib.nullcontext()):
                t0 = time.perf_counter()
                reports[name] = check_file(path).to_json()
                seconds[name] += time.perf_counter() - t0
        if any(r != reports["this checker"] for r in reports.values()):
            sys.exit(f"{path}: the reports differ")
        traj = read_trajectory(path)
        motion_s += float(traj.t_s[-1] - traj.t_s[0])
        samples += len(traj.t_s)
    print(f"{len(paths)} trajectories of {out}: {samples:.0f} samples, {motion_s:.1f} s of motion; "
          "the same reports all three ways")
    print(f"kept distances: {count.stale} of {count.asked} geometry states asked afresh "
          f"({100 * count.stale / max(count.asked, 1):.1f} %; the structure's and the tubes' together)")
    print(f"{'checker':<20}{'s':>9}{'s per motion s':>16}{'ratio':>8}")
    for name, s in seconds.items():
        print(f"{name:<20}{s:>9.2f}{s / motion_s:>16.3f}{s / seconds['this checker']:>7.2f}x")


if __name__ == "__main__":
    main()
