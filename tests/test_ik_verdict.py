"""The IK's independent re-check on its own: hand-made answers that a (pretend) NLP called solved.

Each wrong answer sits just on the wrong side of one check (σmin, probe direction, tension
margin, sign of the tip force) and must be rejected with that check's status and reason; the
same answer nudged just to the valid side must be accepted, so each test fails if its check is
removed. Defaults throughout (IKParams()): σ ≥ 0.06 + 0.01, tension margin 1 N, 1 mm, 2°.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy.optimize import brentq

from tendonplan.plan.ik import IKParams, IKSolver, pose_verdict
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.robot.statics import balance_system, solve_tensions

Q3 = np.radians([-50, 55, -25, -60, 20, -35, 50])  # arm-model.md's third reference pose
STEP = 1e-5  # how far past a threshold the candidates sit (the verdict's own slack is 1e-6)
PRM = IKParams()


@pytest.fixture(scope="module")
def arm() -> Robot:
    return paper_arm_robot()


def _root(f: Callable[[float], float], lo: float, hi: float) -> float:
    return brentq(f, lo, hi, xtol=1e-14, rtol=1e-14)


def _aim(robot: Robot, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The target that q reaches exactly: its tip and probe axis (so only the checked quantity
    can be wrong)."""
    st = robot.state(q)
    return st.tip_position, st.probe_axis


# --- σmin just under threshold + margin ------------------------------------------------------


def _pose_with_sigma(robot: Robot, sigma: float) -> np.ndarray:
    """On the line t·Q3 from the stretched (σ = 0) rest pose: the point with σmin = sigma."""
    t = _root(lambda t: robot.sigma_min(t * Q3) - sigma, 0.4, 0.5)  # σ 0.066 .. 0.0996
    return t * Q3


def test_pose_just_under_the_sigma_bound_is_singular(arm: Robot) -> None:
    required = PRM.sigma_threshold + PRM.sigma_margin
    under = _pose_with_sigma(arm, required - STEP)
    assert arm.sigma_min(under) == pytest.approx(required - STEP, abs=1e-12)
    status, reason = pose_verdict(arm, under, None, *_aim(arm, under))
    assert status == "singular"
    assert "σmin = 0.06999 < 0.07" in reason
    over = _pose_with_sigma(arm, required + STEP)
    assert pose_verdict(arm, over, None, *_aim(arm, over)) == ("solved", "")


# --- anti-parallel probe ---------------------------------------------------------------------


def _tilted(axis: np.ndarray, deg: float) -> np.ndarray:
    """`axis` turned by deg about a perpendicular."""
    perp = np.cross(axis, [1.0, 0.0, 0.0])
    perp /= np.linalg.norm(perp)
    return math.cos(math.radians(deg)) * axis + math.sin(math.radians(deg)) * perp


def test_reversed_probe_is_unreachable(arm: Robot) -> None:
    """The NLP's approach rows u·z = w·z = 0 hold for z = ±d; only the re-check's angle tells
    the probe pointing away from the target direction from the one pointing along it."""
    tip, axis = _aim(arm, Q3)
    status, reason = pose_verdict(arm, Q3, None, tip, -axis)
    assert status == "unreachable"
    assert "misses the target by 0 mm and 180°" in reason
    # The boundary of the 2° tolerance, either side, then the probe as it is.
    assert pose_verdict(arm, Q3, None, tip, _tilted(axis, PRM.angle_tol_deg + 0.01))[0] == "unreachable"
    assert pose_verdict(arm, Q3, None, tip, _tilted(axis, PRM.angle_tol_deg - 0.01)) == ("solved", "")
    assert pose_verdict(arm, Q3, None, tip, axis) == ("solved", "")


# --- tensions just short of the margin -------------------------------------------------------


def _down(f: float) -> np.ndarray:
    return np.array([0.0, 0.0, -f])


def _force_for_margin(robot: Robot, margin: float) -> float:
    """The downward tip force under which Q3's best tensions have exactly `margin` (20..30 N
    takes it from +40 N to -20 N)."""
    return _root(lambda f: solve_tensions(robot, Q3, _down(f)).margin_n - margin, 20.0, 30.0)


def test_best_tensions_just_short_of_the_margin_are_rejected(arm: Robot) -> None:
    f_short = _force_for_margin(arm, PRM.tension_margin_n - STEP)
    best = solve_tensions(arm, Q3, _down(f_short))
    assert best.feasible and best.margin_n == pytest.approx(PRM.tension_margin_n - STEP, abs=1e-9)
    status, reason = pose_verdict(arm, Q3, best.tensions, *_aim(arm, Q3), _down(f_short))
    assert status == "tension-infeasible"
    assert "margin 0.99999 N" in reason and "required margin 1 N" in reason
    f_ok = _force_for_margin(arm, PRM.tension_margin_n + STEP)
    ok = solve_tensions(arm, Q3, _down(f_ok))
    assert pose_verdict(arm, Q3, ok.tensions, *_aim(arm, Q3), _down(f_ok)) == ("solved", "")


def _tensions_with_margin(robot: Robot, q: np.ndarray, margin: float) -> np.ndarray:
    """Tensions that balance q's load exactly but keep only `margin`: the best ones moved along
    a null direction of J_Lᵀ (a pretend NLP that stopped short of the max-margin point)."""
    J_L, _ = balance_system(robot, robot.state(q))
    null = np.linalg.svd(J_L.T)[2][-1]  # J_Lᵀ is 7×10: a 3-D null space
    best = solve_tensions(robot, q).tensions
    lim = robot.tension

    def margin_at(lam: float) -> float:
        T = best + lam * null
        return float(np.minimum(T - lim.min_n, lim.max_n - T).min())

    lam = _root(lambda lam: margin_at(lam) - margin, 0.0, 1e4)
    return best + lam * null


def test_answer_tensions_just_short_of_the_margin_are_rejected(arm: Robot) -> None:
    """The pose holds with 133 N to spare, but the tensions the answer carries keep 1 N - 1e-5."""
    short = _tensions_with_margin(arm, Q3, PRM.tension_margin_n - STEP)
    J_L, rhs = balance_system(arm, arm.state(Q3))
    assert np.abs(J_L.T @ short - rhs).max() < 1e-9  # they do balance the load
    assert pose_verdict(arm, Q3, None, *_aim(arm, Q3)) == ("solved", "")
    status, reason = pose_verdict(arm, Q3, short, *_aim(arm, Q3))
    assert status == "tension-infeasible"
    assert "the answer's tensions leave cable" in reason and "required margin 1 N" in reason
    ok = _tensions_with_margin(arm, Q3, PRM.tension_margin_n + STEP)
    assert pose_verdict(arm, Q3, ok, *_aim(arm, Q3)) == ("solved", "")


# --- a tip force of the wrong sign ------------------------------------------------------------


def test_tensions_for_the_reversed_force_do_not_hold_the_pose(arm: Robot) -> None:
    """A 40 N downward push at Q3 needs 79 N more than the cables have (margin -78.8 N); an NLP
    that wrote the force with the wrong sign finds tensions for the 40 N upward pull (168.7 N to
    spare). The re-check solves the statics under the right force and says so."""
    F = _down(40.0)
    wrong = solve_tensions(arm, Q3, -F)
    assert wrong.feasible and wrong.margin_n == pytest.approx(168.650345, abs=1e-5)
    status, reason = pose_verdict(arm, Q3, wrong.tensions, *_aim(arm, Q3), F)
    assert status == "tension-infeasible"
    assert "best balance leaves cable" in reason and "margin -78.8 N" in reason
    # For the force those tensions do balance, the same answer is right.
    assert pose_verdict(arm, Q3, wrong.tensions, *_aim(arm, Q3), -F) == ("solved", "")


def test_answer_tensions_for_the_reversed_force_are_rejected(arm: Robot) -> None:
    """With 10 N the pose holds either way (92.7 N and 173.1 N to spare), so only the answer's
    own tensions can be wrong: they balance -F, so under F they leave twice the force's share
    of the load (its torques, 2 Jᵀ F) unbalanced."""
    F = _down(10.0)
    wrong, right = solve_tensions(arm, Q3, -F), solve_tensions(arm, Q3, F)
    assert wrong.feasible and right.feasible
    assert pose_verdict(arm, Q3, None, *_aim(arm, Q3), F) == ("solved", "")
    _, rhs = balance_system(arm, arm.state(Q3), F)
    _, rhs_reversed = balance_system(arm, arm.state(Q3), -F)
    expected = np.abs(rhs_reversed - rhs).max()  # the residual of tensions that balance -F
    status, reason = pose_verdict(arm, Q3, wrong.tensions, *_aim(arm, Q3), F)
    assert status == "tension-infeasible"
    assert f"|J_Lᵀ T - rhs| = {expected:.3g} N·m" in reason
    assert pose_verdict(arm, Q3, right.tensions, *_aim(arm, Q3), F) == ("solved", "")


# --- through IKSolver.solve, with a pretend NLP -----------------------------------------------


@pytest.fixture(scope="module")
def ik(arm: Robot) -> IKSolver:
    return IKSolver(arm, IKParams(library_size=200))


def _candidates(robot: Robot) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(q, target, approach, force) of each wrong answer, as the pretend NLP returns it."""
    required = PRM.sigma_threshold + PRM.sigma_margin
    under = _pose_with_sigma(robot, required - STEP)
    tip, axis = _aim(robot, Q3)
    return {
        "singular": (under, *_aim(robot, under), np.zeros(3)),
        "unreachable": (Q3, tip, -axis, np.zeros(3)),
        "tension-infeasible": (Q3, tip, axis, _down(_force_for_margin(robot, 1.0 - STEP))),
        "wrong-sign": (Q3, tip, axis, _down(40.0)),
    }


@pytest.mark.parametrize("case", ["singular", "unreachable", "tension-infeasible", "wrong-sign"])
def test_solver_does_not_trust_an_nlp_that_says_solved(
    ik: IKSolver, arm: Robot, case: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every IPOPT start (and every relaxed start of the diagnosis) returns the wrong answer."""
    q, target, approach, force = _candidates(arm)[case]
    monkeypatch.setattr(ik, "_run", lambda *args, **kwargs: (q.copy(), 3))
    res = ik.solve(target, approach, force)
    expected = "tension-infeasible" if case == "wrong-sign" else case
    assert res.status == expected and not res.solved
    # The diagnosis's closest-reach step prefixes "closest pose found: " to a miss.
    assert res.reason.endswith(pose_verdict(arm, q, None, target, approach, force)[1])
    np.testing.assert_array_equal(res.q, q)


def test_solver_accepts_the_nudged_answer(ik: IKSolver, arm: Robot,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    over = _pose_with_sigma(arm, PRM.sigma_threshold + PRM.sigma_margin + STEP)
    monkeypatch.setattr(ik, "_run", lambda *args, **kwargs: (over.copy(), 3))
    res = ik.solve(*_aim(arm, over))
    assert res.status == "solved" and res.sigma_min == pytest.approx(0.07 + STEP, abs=1e-12)
