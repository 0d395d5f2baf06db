"""Cables that wrap a sheave on a joint (the routing's `wraps`): the paper arm's elbow cables L5/L6
re-routed over a sheave of r = 3 cm concentric with the elbow axis, against the straight ones.

The sheave cables run from the shoulder's moving platform along the upper arm (both anchors on one
body: a constant 0.65 m) to the tangent point (0, ±r, 0) at C, then round the sheave: the wrap
angle is θ0 ± α with θ0 the elbow limit, so it stays >= 0 over the limits. A cable at +y that
winds over the top of the sheave lengthens as α grows (Rx(α) carries the forearm towards -y), as
the straight L5 does, so L5 takes sign +1 and L6 sign -1. Oracles: central differences of the
lengths, the closed forms of both elbows' moment arms, the statics' exact path against its LP,
and the independent checker's own lengths, couples and HiGHS LP.
"""

from __future__ import annotations

import copy
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest
import tomli_w
from test_robot_derivatives import _central  # central differences, step 1e-6

from tendonplan.cli import main
from tendonplan.config import from_mapping
from tendonplan.errors import RobotModelError
from tendonplan.plan.check import TrajectoryLimits, check_trajectory
from tendonplan.plan.check_arm import Arm, lp_margin
from tendonplan.plan.ik import IKParams, IKSolver
from tendonplan.report.trajectory import Trajectory
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.robot.arm import PaperArmParams, export_paper_arm, paper_arm_routing, paper_arm_urdf
from tendonplan.robot.batch import BatchKinematics
from tendonplan.robot.routing import Routing, load_routing
from tendonplan.robot.statics import balance_system, solve_tensions
from tendonplan.robot.symbolic import robot_expressions

PARAMS = PaperArmParams()
R_M = 0.03  # sheave radius
L5, L6, ALPHA = 4, 5, 3  # indices of the elbow cables and of α
# Poses whose shoulder and wrist blocks hold; α is set to ±90° in them (degrees).
POSES_DEG = [[-50, 55, -25, 0, 20, -35, 50], [30, -20, 40, 0, -45, 10, 35], [0, 0, 20, 0, 0, 0, 20]]
LIMITS = {"joint_speed_rad_s": 1.0, "joint_accel_rad_s2": 2.0, "cable_speed_m_s": 0.1,
          "cable_accel_m_s2": 0.5, "tension_min_n": 5.0, "tension_max_n": 600.0, "sigma_min": 0.0,
          "tension_margin_n": 0.0}


def sheave_routing() -> dict[str, Any]:
    """The paper arm's routing with L5/L6 over the elbow sheave (module docstring)."""
    data = paper_arm_routing(PARAMS)
    limit = data["robot"]["upper_rad"][ALPHA]
    for i, side in ((L5, 1.0), (L6, -1.0)):
        tangent = [0.0, side * R_M, 0.0]
        data["cables"][i] = {
            "name": f"L{i + 1}",
            "anchors": [{"frame": "shoulder_moving", "xyz": tangent},
                        {"frame": "upper_arm", "xyz": tangent}],
            "wraps": [{"coordinate": "alpha", "radius_m": R_M, "sign": side,
                       "angle_at_zero_rad": limit}],
        }
    return data


def build(data: dict[str, Any]) -> Robot:
    return Robot.from_urdf_string(paper_arm_urdf(PARAMS), from_mapping(Routing, data, "test"))


@pytest.fixture(scope="module")
def sheave() -> Robot:
    return build(sheave_routing())


@pytest.fixture(scope="module")
def straight() -> Robot:
    return build(paper_arm_routing(PARAMS))


def _at_ninety(alpha_deg: float) -> list[np.ndarray]:
    out = []
    for pose in POSES_DEG:
        q = np.radians(pose)
        q[ALPHA] = math.radians(alpha_deg)
        out.append(q)
    return out


# --- lengths and J_L ----------------------------------------------------------------------------


def test_lengths_are_the_constant_run_plus_the_arc(sheave, paper, rng) -> None:
    theta0 = sheave.upper[ALPHA]
    for q in sheave.random_q(20, rng):
        L = sheave.cables.lengths(sheave.state(q, jacobians=False))
        a = q[ALPHA]
        assert L[L5] == pytest.approx(PARAMS.upper_arm_m + R_M * (theta0 + a), abs=1e-12)
        assert L[L6] == pytest.approx(PARAMS.upper_arm_m + R_M * (theta0 - a), abs=1e-12)
        others = [i for i in range(10) if i not in (L5, L6)]
        np.testing.assert_allclose(L[others], paper.cables.lengths(paper.state(q))[others],
                                   atol=1e-15)


def test_jacobian_matches_finite_differences_on_every_back_end(sheave, rng) -> None:
    """CableSet, BatchKinematics and CasADi against central differences of CableSet's lengths,
    and against each other; the straight run's rows are exact zeros on all three."""
    Q = sheave.random_q(25, rng)
    batch = BatchKinematics(sheave)
    L_b, J_b = batch.cable_lengths_and_jacobian(batch.placements(Q))
    fn = robot_expressions(sheave).functions()
    for q, Lb, Jb in zip(Q, L_b, J_b, strict=True):
        L, J = sheave.cables.lengths_and_jacobian(sheave.state(q))
        J_num = _central(lambda x: sheave.cables.lengths(sheave.state(x, jacobians=False)), q)
        out = fn(q=ca.DM(q))
        L_s, J_s = np.array(out["L"]).ravel(), np.array(out["J_L"])
        np.testing.assert_allclose(J, J_num, atol=1e-9)
        np.testing.assert_allclose(Jb, J, atol=1e-12)
        np.testing.assert_allclose(J_s, J, atol=1e-12)
        np.testing.assert_allclose(Lb, L, atol=1e-14)
        np.testing.assert_allclose(L_s, L, atol=1e-14)
        for Jx in (J, Jb, J_s):
            off = np.delete(Jx[[L5, L6]], ALPHA, axis=1)
            assert not off.any()  # the run along the upper arm moves with nothing


def test_the_checker_measures_the_same_lengths(sheave, rng) -> None:
    arm = Arm(sheave, sheave.mount, None)
    for q in sheave.random_q(20, rng):
        np.testing.assert_allclose(arm.lengths(q), sheave.cables.lengths(sheave.state(q)),
                                   atol=1e-14)


def test_the_sheave_arm_is_r_at_every_elbow_angle(sheave, straight) -> None:
    """The remedy: the sheave's moment arm is exactly ±r for every α; the straight cables' is
    k1 k2 cos α / L5, which is 0.0447 m at α = 0 and vanishes at α = ±90°."""
    k1, k2 = PARAMS.elbow_bracket_m, PARAMS.intermediate_link_m
    q = np.radians(POSES_DEG[0])
    for alpha in np.linspace(sheave.lower[ALPHA], sheave.upper[ALPHA], 41):
        q[ALPHA] = alpha
        J = sheave.cables.jacobian(sheave.state(q))
        assert (J[L5, ALPHA], J[L6, ALPHA]) == (R_M, -R_M)
        J_straight = straight.cables.jacobian(straight.state(q))
        L5_straight = math.sqrt(k1**2 + k2**2 + 2 * k1 * k2 * math.sin(alpha))
        assert J_straight[L5, ALPHA] == pytest.approx(k1 * k2 * math.cos(alpha) / L5_straight,
                                                      abs=1e-12)
    q[ALPHA] = 0.0
    assert straight.cables.jacobian(straight.state(q))[L5, ALPHA] == pytest.approx(0.04472136, 1e-7)
    for alpha in (math.pi / 2, -math.pi / 2):
        q[ALPHA] = alpha
        assert abs(straight.cables.jacobian(straight.state(q))[[L5, L6], ALPHA]).max() < 1e-16


# --- statics ------------------------------------------------------------------------------------


@pytest.mark.parametrize("alpha_deg", [90.0, -90.0])
def test_the_sheave_holds_the_elbow_at_ninety_degrees(sheave, straight, alpha_deg: float) -> None:
    """At α = ±90° the straight arm has no tensions at all (no moment arm against gravity); the
    sheave arm holds with a margin over 130 N, exact path and LP agreeing, the elbow's torque
    r (T5 - T6) balancing gravity on α."""
    lim = sheave.tension
    for q in _at_ninety(alpha_deg):
        exact, lp = solve_tensions(sheave, q), solve_tensions(sheave, q, method="lp")
        assert exact.feasible and lp.feasible
        assert exact.margin_n > 130.0
        assert exact.margin_n == pytest.approx(lp.margin_n, abs=1e-6)
        T = exact.tensions
        assert lim.min_n <= T.min() and T.max() <= lim.max_n
        # virtual work on α (not a ball row): r T5 - r T6 = -∂V/∂α
        assert R_M * (T[L5] - T[L6]) == pytest.approx(-sheave.gravity(q)[ALPHA], abs=1e-9)
        J_L, rhs = balance_system(sheave, sheave.state(q))
        assert np.abs(J_L.T @ T - rhs).max() < 1e-9
        held = solve_tensions(straight, q)
        assert not held.feasible and held.tensions is None and "alpha" in held.reason
        assert not solve_tensions(straight, q, method="lp").feasible


def test_every_back_end_writes_the_wrap_into_the_balance(sheave, rng) -> None:
    """statics.balance_system, BatchKinematics.balance_system and the IK's CasADi rows agree,
    the wrap's ±r in the α column included, and the batch verdict is the single one's."""
    Q = np.vstack([sheave.random_q(20, rng), *_at_ninety(90.0), *_at_ninety(-90.0)])
    batch = BatchKinematics(sheave)
    J_b, rhs_b = batch.balance_system(batch.placements(Q))
    feasible, margin, _ = sheave.tension_solver.solve_batch(J_b, rhs_b)
    fn = robot_expressions(sheave).balance_function()
    for i, q in enumerate(Q):
        J_L, rhs = balance_system(sheave, sheave.state(q))
        out = fn(q=ca.DM(q), F=ca.DM.zeros(3))
        np.testing.assert_allclose(J_b[i], J_L, atol=1e-12)
        np.testing.assert_allclose(np.array(out["J_L"]), J_L, atol=1e-12)
        np.testing.assert_allclose(rhs_b[i], rhs, atol=1e-9)
        np.testing.assert_allclose(np.array(out["rhs"]).ravel(), rhs, atol=1e-9)
        assert (J_L[L5, ALPHA], J_L[L6, ALPHA]) == (R_M, -R_M)
        single = solve_tensions(sheave, q)
        assert feasible[i] == single.feasible
        assert margin[i] == pytest.approx(single.margin_n, abs=1e-9)


def _elbow_band(data: dict[str, Any], band_rad: tuple[float, float]) -> dict[str, Any]:
    """The routing with α limited to `band_rad` (a wrap's θ0 the band's top, so it stays on)."""
    data["robot"]["lower_rad"][ALPHA], data["robot"]["upper_rad"][ALPHA] = band_rad
    for cable in data["cables"]:
        for wrap in cable.get("wraps", []):
            wrap["angle_at_zero_rad"] = band_rad[1]
    return data


def test_the_ik_holds_the_elbow_at_ninety_degrees_only_with_the_sheave() -> None:
    """The IK's tension rows see the wrap: with α confined to [88°, 92°] the sheave arm's IK
    reaches a probe pose of α = 90°; the straight arm's finds the pose, but no tensions."""
    band = (math.radians(88.0), math.radians(92.0))
    sheave_arm = build(_elbow_band(sheave_routing(), band))
    straight_arm = build(_elbow_band(paper_arm_routing(PARAMS), band))
    state = sheave_arm.state(_at_ninety(90.0)[0])
    params = IKParams(compile=False)
    res = IKSolver(sheave_arm, params).solve(state.tip_position, state.probe_axis)
    assert res.status == "solved", res.reason
    held = solve_tensions(sheave_arm, res.q)
    assert held.feasible and held.margin_n >= params.tension_margin_n - 1e-6
    res = IKSolver(straight_arm, params).solve(state.tip_position, state.probe_axis)
    assert res.status == "tension-infeasible", res.reason


# --- the independent checker --------------------------------------------------------------------


def _at_rest(robot: Robot, q: np.ndarray, T: np.ndarray) -> Trajectory:
    """Three samples standing at q with tensions T (lengths from the planner's CableSet)."""
    L = robot.cables.lengths(robot.state(q))
    zero = np.zeros(robot.nq)
    rows = (np.tile(v, (3, 1)) for v in (q, zero, L, np.zeros(10), T, L - T / 1000.0))
    meta = {"limits": LIMITS, "tip_force_n": None, "cable_stiffness_n_per_m": 1000.0}
    return Trajectory(np.arange(3) / 100.0, *rows, metadata=meta)


def _check(robot: Robot, traj: Trajectory):
    return check_trajectory(robot, None, None, traj, TrajectoryLimits.from_metadata(traj.metadata, "t"))


@pytest.mark.parametrize("alpha_deg", [90.0, -90.0])
def test_the_checker_gives_the_planners_verdict(sheave, straight, alpha_deg: float) -> None:
    """With its own arc and couples the checker accepts the planner's tensions on the sheave arm,
    finds the same best margin with HiGHS, and finds no tensions for the straight arm."""
    arm = Arm(sheave, sheave.mount, None)
    mid = np.full(10, (LIMITS["tension_min_n"] + LIMITS["tension_max_n"]) / 2)
    for q in _at_ninety(alpha_deg):
        planner = solve_tensions(sheave, q)
        assert _check(sheave, _at_rest(sheave, q, planner.tensions)).ok
        A, tip, (required,) = arm.balance.at(q, np.zeros(7), [np.zeros(7)])
        margin, _ = lp_margin(A, required - tip, np.zeros(len(required)), 5.0, 600.0)
        assert margin == pytest.approx(planner.margin_n, abs=1e-6)
        # mid-range tensions do not balance, but some tensions do: equilibrium only
        assert _check(sheave, _at_rest(sheave, q, mid)).terms() == {"equilibrium"}
        assert _check(straight, _at_rest(straight, q, mid)).terms() == {"equilibrium",
                                                                        "tension_infeasible"}


# --- routing files ------------------------------------------------------------------------------


def _set(data: dict[str, Any], dotted: str, value: Any) -> None:
    *path, last = dotted.split(".")
    for part in path:
        data = data[int(part)] if part.isdigit() else data[part]
    data[int(last) if last.isdigit() else last] = value


def _wrap(**changes: Any) -> list[dict[str, Any]]:
    wrap = {"coordinate": "alpha", "radius_m": R_M, "sign": 1.0, "angle_at_zero_rad": 1.92}
    return [wrap | changes]


ON_ONE_POINT = [{"frame": "shoulder_moving", "xyz": [0.0, 0.0, 0.65]},
                {"frame": "upper_arm", "xyz": [0.0, 0.0, 0.0]}]

# ({dotted key: value} written into the sheave routing, what the one line must contain)
BAD: list[tuple[dict[str, Any], list[str]]] = [
    ({"cables.4.wraps": _wrap(coordinate="beta")},
     ["cables[4].wraps[0].coordinate", "'L5'", "got 'beta'"]),
    ({"cables.4.wraps": _wrap(radius_m=0.0)}, ["cables[4].wraps[0]", "radius_m must be > 0", "got 0.0"]),
    ({"cables.4.wraps": _wrap(radius_m=-0.03)}, ["radius_m must be > 0", "got -0.03"]),
    ({"cables.4.wraps": _wrap(radius_m=5.0)}, ["radius_m must be <= 1", "got 5.0"]),
    ({"cables.4.wraps": _wrap(sign=0.5)}, ["cables[4].wraps[0]", "sign must be 1 or -1", "got 0.5"]),
    ({"cables.4.wraps": _wrap(sign=0.0)}, ["sign must be 1 or -1", "got 0.0"]),
    ({"cables.4.wraps": _wrap(angle_at_zero_rad=1.0)},
     ["cables[4].wraps[0].angle_at_zero_rad", "'L5'", "lower_rad[3] = -1.91986", "got 1.0"]),
    ({"cables.5.wraps": _wrap(sign=-1.0, angle_at_zero_rad=1.9)},
     ["cables[5].wraps[0].angle_at_zero_rad", "'L6'", "upper_rad[3] = 1.91986", "got 1.9"]),
    ({"cables.4.wraps": _wrap(angle_at_zero_rad=1e3)}, ["angle_at_zero_rad must be <= 62.8319"]),
    ({"cables.4.wraps": _wrap(coordinate=True)}, ["coordinate: expected a string", "got True"]),
    ({"cables.4.wraps": [{"coordinate": "alpha", "radius_m": R_M, "sign": 1.0}]},
     ["cables[4].wraps[0]", "angle_at_zero_rad"]),
    ({"cables.4.wraps": _wrap(radius=0.03)}, ["cables[4].wraps[0]", "unknown key(s) 'radius'"]),
    # a coordinate that is not one revolute joint's angle: θm1 drives shoulder_a and shoulder_c
    ({"cables.4.wraps": _wrap(coordinate="theta_m1", angle_at_zero_rad=2.0)},
     ["cables[4].wraps[0].coordinate 'theta_m1'", "shoulder_a, shoulder_c"]),
    # θb1 is one joint's angle, but of the shoulder's ball joint
    ({"cables.4.wraps": _wrap(coordinate="theta_b1", angle_at_zero_rad=2.0)},
     ["cables[4].wraps[0].coordinate 'theta_b1'", "'L5'", "ball joint"]),
    ({"cables.4.anchors.1": {"frame": "shoulder_moving", "xyz": [0.0, R_M, 0.0]}},
     ["cables[4]", "anchors[1] coincides with anchors[0]", "got (0.0, 0.03, 0.0)"]),
    ({"cables.4.anchors": ON_ONE_POINT}, ["cable 'L5'", "anchors[0] (shoulder_moving)",
                                          "anchors[1] (upper_arm)", "zero-length"]),
]


@pytest.mark.parametrize(("values", "needles"), BAD, ids=[str(i) for i in range(len(BAD))])
def test_a_bad_wrap_is_refused_in_one_line(values: dict[str, Any], needles: list[str],
                                           tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = copy.deepcopy(sheave_routing())
    for dotted, value in values.items():
        _set(data, dotted, value)
    routing, urdf = tmp_path / "arm.routing.toml", tmp_path / "arm.urdf"
    routing.write_text(tomli_w.dumps(data), encoding="utf-8")
    urdf.write_text(paper_arm_urdf(PARAMS), encoding="utf-8")
    code = main(["arm", "--json", "--urdf", str(urdf), "--routing", str(routing)])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_limits_from_the_urdf_are_held_too() -> None:
    """Without [robot] limits the wrap is checked against the robot's own (from the URDF)."""
    data = sheave_routing()
    for key in ("lower_rad", "upper_rad"):
        del data["robot"][key]
    data["cables"][L5]["wraps"][0]["angle_at_zero_rad"] = 1.0
    with pytest.raises(RobotModelError, match=r"cables\[4\]\.wraps\[0\]\.angle_at_zero_rad "
                                              r"\(cable 'L5'\).*lower limit in the URDF"):
        build(data)


def test_round_trip_through_toml(sheave, tmp_path: Path, rng) -> None:
    path = tmp_path / "sheave.routing.toml"
    path.write_text(tomli_w.dumps(sheave_routing()), encoding="utf-8")
    routing = load_routing(path)
    assert routing.cables[L5].wraps[0].radius_m == R_M and routing.cables[L6].wraps[0].sign == -1.0
    back = Robot.from_urdf_string(paper_arm_urdf(PARAMS), routing)
    for q in sheave.random_q(10, rng):
        np.testing.assert_array_equal(back.cables.lengths(back.state(q)),
                                      sheave.cables.lengths(sheave.state(q)))


# --- the paper arm's own sheave option ----------------------------------------------------------


def test_the_paper_arm_exports_the_sheave_as_built_here(tmp_path: Path) -> None:
    """`elbow_sheave_radius_m = r` in the arm's parameters writes exactly the routing built by hand
    above (through the exported file too), and 0 keeps the paper's straight cables."""
    params = replace(PARAMS, elbow_sheave_radius_m=R_M)
    assert paper_arm_routing(params) == sheave_routing()
    assert paper_arm_routing(replace(PARAMS, elbow_sheave_radius_m=0.0)) == paper_arm_routing(PARAMS)
    _, routing_file = export_paper_arm(params, tmp_path)
    exported = load_routing(routing_file)
    assert exported == from_mapping(Routing, sheave_routing(), "test")
    robot = paper_arm_robot(params)
    q = _at_ninety(90.0)[0]
    assert robot.cables.jacobian(robot.state(q))[[L5, L6], ALPHA] == pytest.approx([R_M, -R_M], abs=1e-15)
    assert solve_tensions(robot, q).feasible
