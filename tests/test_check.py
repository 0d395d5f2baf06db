"""The independent checker (plan/check.py): a safe trajectory passes, each planted fault is caught
with its term, time and value, the CLI's exit codes and one-line errors, and the CSV round trip.

Test trajectories are made here with the planner's own functions, so they are an oracle the
checker does not share: L and J_L from CableSet, the generalized forces from Pinocchio's RNEA in
paper coordinates (the virtual-work form, regular wherever θb ≠ 0), and the max-margin tensions
of the planner's TensionSolver. The path is a straight segment in q with cubic time scaling
s(τ) = 3τ² − 2τ³ between two poses in `rect` from the carrier stop (5, 0, 0) that the planner's
validity terms accept.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import trimesh
from test_motion import ACROSS_ELBOW, TILTED

from tendonplan.cli import main
from tendonplan.cli.common import paper_arm_record
from tendonplan.errors import UserInputError
from tendonplan.plan.check import CheckParams, TrajectoryLimits, check_trajectory
from tendonplan.plan.check_arm import BalanceMinors, cross
from tendonplan.plan.check_file import check_file
from tendonplan.plan.validity import CollisionTerm, LimitsTerm, SigmaTerm, TensionTerm, ValidityChecker
from tendonplan.report.trajectory import Trajectory, read_trajectory, write_trajectory
from tendonplan.robot import Robot
from tendonplan.scene import CarrierPose, ClearanceParams, CollisionWorld, build_scene, load_scene
from tendonplan.scene.cables import Cable
from tendonplan.scene.scene import Corridor, Scene

# Under the top tier's inner cable of the left rack (an IK answer from the stop (5, 0, 0), as in
# test_motion.py), and a pose reached by a straight move from it that the planner accepts.
START = np.array([-0.9678269870517063, 0.5056438892978938, -0.5902006426640252, -0.5676139760993523,
                  -0.7738694351132377, 0.24696713794350267, 0.5772651303394581])
MOVE = np.array([0.2, 0.2, 0.2, 0.3, 0.2, 0.2, 0.1])
POSE = CarrierPose(5.0, 0.0, 0.0)
RATE_HZ = 100.0
# The paper arm's cables change by about 0.05 m per radian, so the domain's 0.1 m/s binds only
# beyond the 1 rad/s joint limit; a cable limit of 0.015 m/s lets a compressed timing break the
# cable speed alone (the 2 s move peaks at 0.011 m/s, the 1 s one at 0.022 m/s).
LIMITS = {"joint_speed_rad_s": 1.0, "joint_accel_rad_s2": 2.0, "cable_speed_m_s": 0.015,
          "cable_accel_m_s2": 0.5, "tension_min_n": 5.0, "tension_max_n": 600.0, "sigma_min": 0.065,
          "tension_margin_n": 0.5}
PAPER_RECORD = paper_arm_record()


# --- trajectories made with the planner's functions ----------------------------------------------


def cubic(qa: np.ndarray, qb: np.ndarray, duration_s: float) -> tuple[np.ndarray, ...]:
    """t, q, q̇, q̈ of the straight move qa -> qb in `duration_s`, at RATE_HZ."""
    t = np.linspace(0.0, duration_s, round(duration_s * RATE_HZ) + 1)
    tau = t / duration_s
    s, ds, dds = 3 * tau**2 - 2 * tau**3, (6 * tau - 6 * tau**2) / duration_s, (6 - 12 * tau) / duration_s**2
    delta = qb - qa
    return t, qa + s[:, None] * delta, ds[:, None] * delta, dds[:, None] * delta


def sample(robot: Robot, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
           force: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """L, L̇ = J_L q̇ and the max-margin tensions holding the motion: J_Lᵀ T = −Eᵀ τ_RNEA + Jᵀ F."""
    state = robot.state(q)
    L, J_L = robot.cables.lengths_and_jacobian(state)
    tau = pin.rnea(robot.model, robot.model.createData(), robot.E @ q, robot.E @ dq, robot.E @ ddq)
    rhs = -robot.E.T @ tau
    if force is not None:
        rhs = rhs + state.position_jacobian().T @ force
    result = robot.tension_solver.solve(J_L, rhs)
    assert result.feasible, result.reason
    return L, J_L @ dq, result.tensions


def timed(robot: Robot, qa: np.ndarray, qb: np.ndarray, duration_s: float, meta: dict) -> Trajectory:
    t, q, dq, ddq = cubic(qa, qb, duration_s)
    L, dL, T = (np.array(a) for a in zip(*(sample(robot, *x) for x in zip(q, dq, ddq, strict=True)),
                                         strict=True))
    k = robot.tension.stiffness_n_per_m
    return Trajectory(t, q, dq, L, dL, T, L - T / k, dict(meta))


def metadata(scene_path: Path | None, base: CarrierPose | None, **limits: float) -> dict:
    return {"robot": PAPER_RECORD, "scene": None if scene_path is None else str(scene_path),
            "base": None if base is None else asdict(base), "clearance": asdict(ClearanceParams()),
            "limits": LIMITS | limits, "tip_force_n": None, "cable_stiffness_n_per_m": 1000.0}


def copy(traj: Trajectory, **changes: object) -> Trajectory:
    arrays = {k: np.array(getattr(traj, k)) for k in ("t_s", "q", "dq", "cable_lengths_m",
                                                      "cable_speeds_m_s", "tensions_n", "motor_lengths_m")}
    return Trajectory(**(arrays | changes), metadata=dict(traj.metadata))  # type: ignore[arg-type]


def set_tensions(traj: Trajectory, k: int, T: np.ndarray) -> Trajectory:
    """Sample k with other tensions and the motor command that goes with them (only T is wrong)."""
    out = copy(traj)
    out.tensions_n[k] = T
    out.motor_lengths_m[k] = out.cable_lengths_m[k] - T / 1000.0
    return out


def check(robot: Robot, scene, traj: Trajectory, base: CarrierPose | None = POSE,
          params: CheckParams | None = None):
    limits = TrajectoryLimits.from_metadata(traj.metadata, "test")
    return check_trajectory(robot, scene, base, traj, limits, ClearanceParams(), params)


# --- fixtures -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rect(paper, tmp_path_factory: pytest.TempPathFactory):
    path = build_scene("rect").write(tmp_path_factory.mktemp("rect"))
    scene = load_scene(path)
    mounted, world = CollisionWorld.on_carrier(paper, scene, POSE)
    return path, scene, mounted, world


@pytest.fixture(scope="module")
def safe(rect) -> Trajectory:
    path, _, mounted, _ = rect
    return timed(mounted, START, START + MOVE, 2.0, metadata(path, POSE))


# --- a safe trajectory passes -------------------------------------------------------------------


def test_the_planner_accepts_the_test_segment(rect) -> None:
    _, _, mounted, world = rect
    terms = [LimitsTerm(mounted), SigmaTerm(mounted, LIMITS["sigma_min"]),
             TensionTerm(mounted, LIMITS["tension_margin_n"]), CollisionTerm(world)]
    assert ValidityChecker(mounted, terms, 0.005).segment_valid(START, START + MOVE)


def test_a_safe_trajectory_passes(paper, rect, safe: Trajectory) -> None:
    report = check(paper, rect[1], safe)
    assert report.violations == []
    assert report.ok and report.to_json()["violations"] == []
    assert report.samples == len(safe.t_s) == 201
    assert report.states_checked >= report.samples
    assert report.critical_states == 0  # no minor of the balance changes sign along it


def test_the_dense_grid_follows_workspace_travel(paper, rect, safe: Trajectory) -> None:
    coarse = check(paper, rect[1], safe).states_checked
    fine = check(paper, rect[1], safe, params=CheckParams(step_m=0.0005)).states_checked
    # The whole move sweeps link points by tens of centimetres: a 0.5 mm step needs many more states.
    assert fine > 3 * coarse


# --- the four planted faults --------------------------------------------------------------------


def test_one_sample_pushed_into_a_collision(paper, rect, safe: Trajectory) -> None:
    _, scene, mounted, world = rect
    k = 100
    pushed = safe.q[k] + np.array([0.0, 0.0, -0.2, 0.0, 0.0, 0.0, 0.0])  # θb1 tilts the wrist down
    expected = world.check(pushed).clearances["wrist_moving"]  # the planner's world as oracle
    assert expected.nearest == "structure" and expected.distance_m < 0.05
    _, _, ddq = cubic(START, START + MOVE, 2.0)[1:]
    L, dL, T = sample(mounted, pushed, safe.dq[k], ddq[k])
    traj = copy(safe)
    traj.q[k], traj.cable_lengths_m[k], traj.cable_speeds_m_s[k], traj.tensions_n[k] = pushed, L, dL, T
    traj.motor_lengths_m[k] = L - T / 1000.0
    report = check(paper, scene, traj)
    clearance = [v for v in report.violations if v.term == "clearance"]
    assert len(clearance) == 1
    v = clearance[0]
    assert v.t_s == safe.t_s[k] and v.limit == 0.05 and v.unit == "m"
    assert v.detail.startswith("wrist_moving to structure")
    assert v.value == pytest.approx(expected.distance_m, abs=1e-6)
    # The jump in q also breaks q = ∫q̇ on the two intervals beside it (one run); nothing else.
    assert report.terms() == {"clearance", "motion"}
    [motion] = [v for v in report.violations if v.term == "motion"]
    assert motion.detail.startswith("theta_b1") and "2 states from t = 0.995 to 1.005 s" in motion.detail


def test_a_cable_over_speed(paper, rect) -> None:
    path, scene, mounted, _ = rect
    fast = timed(mounted, START, START + MOVE, 1.0, metadata(path, POSE))  # the same move, twice as fast
    oracle = np.abs(fast.cable_speeds_m_s)  # J_L q̇ of the planner's CableSet
    k, i = np.unravel_index(int(np.argmax(oracle)), oracle.shape)
    report = check(paper, scene, fast)
    assert report.terms() == {"cable_speed"}
    worst = max((v for v in report.violations), key=lambda v: v.value)
    assert worst.detail.startswith(f"L{i + 1};")
    assert worst.t_s == fast.t_s[k]
    assert worst.value == pytest.approx(oracle[k, i], rel=1e-7)
    assert worst.limit == 0.015 and worst.unit == "m/s"
    over = {v.detail.split(";")[0] for v in report.violations}
    assert over == {f"L{j + 1}" for j in np.flatnonzero(oracle.max(axis=0) > 0.015)}


def test_time_compressed_without_scaling_the_speeds(paper, rect, safe: Trajectory) -> None:
    # A careless edit: the clock runs twice as fast, q̇ and L̇ stay as they were.
    report = check(paper, rect[1], copy(safe, t_s=safe.t_s / 2))
    assert "motion" in report.terms()


def test_a_slack_cable(paper, rect, safe: Trajectory) -> None:
    k, cable = 60, 2
    T = safe.tensions_n[k].copy()
    T[cable] = 4.0  # below T_min = 5 N
    report = check(paper, rect[1], set_tensions(safe, k, T))
    tension = [v for v in report.violations if v.term == "tension"]
    assert len(tension) == 1
    v = tension[0]
    assert (v.t_s, v.value, v.limit, v.unit) == (safe.t_s[k], 4.0, 5.0, "N")
    assert v.detail == "L3"
    # One cable changed alone no longer balances the arm either; some tensions still would.
    assert report.terms() == {"tension", "equilibrium"}


def _torque_residual(robot: Robot, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, T: np.ndarray
                     ) -> float:
    """The largest balance residual about the ball centres, from the planner's virtual-work form:
    r_q = Gᵀ r_ball for a ball's coordinates (G: its moving body's angular velocity per q̇)."""
    state = robot.state(q)
    J_L = robot.cables.jacobian(state)
    tau = pin.rnea(robot.model, robot.model.createData(), robot.E @ q, robot.E @ dq, robot.E @ ddq)
    r_q = J_L.T @ T + robot.E.T @ tau
    rows = [abs(r_q[3])]  # the elbow's row is the same in both forms
    for frame, cols in (("shoulder_moving", [0, 1, 2]), ("wrist_moving", [4, 5, 6])):
        G = state.frame_jacobian(robot.frame_id(frame))[3:, cols]
        rows += list(np.abs(np.linalg.solve(G.T, r_q[cols])))
    return float(max(rows))


def test_tensions_that_do_not_hold_the_arm(paper, rect, safe: Trajectory) -> None:
    _, scene, mounted, _ = rect
    k = 120
    mid = np.full(10, (LIMITS["tension_min_n"] + LIMITS["tension_max_n"]) / 2)  # in the box, looks fine
    report = check(paper, scene, set_tensions(safe, k, mid))
    assert report.terms() == {"equilibrium"}  # not "tension_infeasible": other tensions would hold it
    [v] = report.violations
    _, _, _, ddq = cubic(START, START + MOVE, 2.0)
    expected = _torque_residual(mounted, safe.q[k], safe.dq[k], ddq[k], mid)
    assert v.t_s == safe.t_s[k] and v.unit == "N·m" and v.limit == 1e-3
    assert v.value == pytest.approx(expected, rel=1e-3)  # q̈ from differences: within its interval
    assert v.detail.startswith("the exported tensions do not hold the arm")


def test_no_tensions_hold_the_arm(paper, rect, safe: Trajectory) -> None:
    # 200 N pressing down on the probe: beyond what 600 N on 5 cm moment arms can hold.
    loaded = copy(safe)
    loaded.metadata["tip_force_n"] = [0.0, 0.0, -200.0]
    report = check(paper, rect[1], loaded)
    assert report.terms() == {"equilibrium", "tension_infeasible"}
    infeasible = [v for v in report.violations if v.term == "tension_infeasible"]
    assert infeasible[0].detail.startswith("no tensions hold the arm")
    assert infeasible[0].value < 0.0 and infeasible[0].limit == 0.0  # the best margin, negative


def test_the_balance_is_not_blind_at_zero_bend(paper) -> None:
    """At θb1 = 0 the paper-coordinate statics lose the θm1 row: tensions solved in that form
    leave a torque about the shoulder centre unbalanced, and the checker's torque rows see it."""
    from tendonplan.robot.statics import balance_system, solve_tensions

    q = np.array([0.287, -0.482, 0.0, -1.856, 0.656, 0.864, 0.223])
    zero = np.zeros(7)
    L, _, T_paper = sample(paper, q, zero, zero)  # the virtual-work form, blind here
    J_torque, rhs = balance_system(paper, paper.state(q))  # the planner's torques about the centres
    unbalanced = float(np.abs(J_torque.T @ T_paper - rhs).max())
    assert unbalanced > 1.0

    def at_rest(T: np.ndarray) -> Trajectory:
        rows = (np.tile(v, (3, 1)) for v in (q, zero, L, np.zeros(10), T, L - T / 1000.0))
        return Trajectory(np.arange(3) / RATE_HZ, *rows, metadata=metadata(None, None))

    [v] = check(paper, None, at_rest(T_paper), base=None).violations
    assert v.term == "equilibrium" and v.value == pytest.approx(unbalanced, rel=1e-9)
    assert "shoulder" in v.detail
    assert check(paper, None, at_rest(solve_tensions(paper, q).tensions), base=None).ok


def _constant_speed(robot: Robot, base: CarrierPose, qa: np.ndarray, qb: np.ndarray, h: float
                    ) -> Trajectory:
    """Two samples h apart at one q̇ (q̈ = 0): the move qa -> qb, tensions at the samples."""
    mounted = robot.with_mount(base.se3())
    dq = (qb - qa) / h
    L, dL, T = (np.array(a) for a in zip(*(sample(mounted, q, dq, np.zeros(7)) for q in (qa, qb)),
                                         strict=True))
    return Trajectory(np.array([0.0, h]), np.array([qa, qb]), np.array([dq, dq]), L, dL, T,
                      L - T / 1000.0, metadata(None, base))


def _elbow_at(alpha_deg: float) -> np.ndarray:
    """The state of ACROSS_ELBOW's straight segment where the elbow is at alpha_deg."""
    a, b = ACROSS_ELBOW
    return a + (math.radians(alpha_deg) - a[3]) / (b[3] - a[3]) * (b - a)


def test_a_step_over_the_elbow_band_fails_between_its_samples(paper) -> None:
    """At the tilted stop no tension holds the arm from α = -89.55° to -90.15° (the planner's
    solver says so at -89.6° and -89.8°), narrower than a step of 0.9° at 0.79 rad/s between
    two samples 20 ms apart. Both samples hold (their tensions are the planner's), so only the
    test between samples can see it: the root of the elbow's minor, α = -90° (t = 2/3 h), where
    the balance has no solution. A step as long on one side of the band has no critical state."""
    from tendonplan.robot.statics import solve_tensions

    mounted = paper.with_mount(TILTED.se3())
    assert not solve_tensions(mounted, _elbow_at(-89.6)).feasible
    assert not solve_tensions(mounted, _elbow_at(-89.8)).feasible
    h = 0.02
    traj = _constant_speed(paper, TILTED, _elbow_at(-89.4), _elbow_at(-90.3), h)
    assert np.abs(traj.dq).max() < LIMITS["joint_speed_rad_s"]
    report = check(paper, None, traj, base=TILTED)
    [v] = report.violations
    assert report.critical_states == 1 and v.term == "tension_infeasible"
    assert v.t_s == pytest.approx(2 * h / 3, abs=1e-9)  # α = -90°: 0.6° of the 0.9° step
    assert "between samples 0 and 1" in v.detail and "the balance has no solution" in v.detail
    assert v.value > 0.0 and v.unit == "N·m"  # the least-squares residual of the balance there
    beside = _constant_speed(paper, TILTED, _elbow_at(-90.3), _elbow_at(-91.2), h)
    report = check(paper, None, beside, base=TILTED)
    assert report.ok and report.critical_states == 0


def test_the_minors_of_the_balance() -> None:
    """The scaled minors are the determinants of the chosen columns over the rows' Hadamard bound
    (rounding set to 0); a crossing's root is found to 1e-9 on a known bilinear A(s)."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 2, 4))
    minors = BalanceMinors(2, 4, "test")
    values = minors(A)
    assert values.shape == (4, 6)
    cols = minors.subsets[4]
    bound = np.prod(np.linalg.norm(A[2], axis=1))
    assert values[2, 4] == pytest.approx(np.linalg.det(A[2][:, cols]) / bound, rel=1e-12)
    assert np.all(np.abs(values) <= 1.0)  # Hadamard's inequality
    tiny = A.copy()
    tiny[:, 1, 2:] = 1e-17  # a cable wholly inside a subtree: its moment is rounding
    assert np.all(minors(tiny)[:, -1] == 0.0)  # columns 2, 3: row 1 is 1e-17 there

    def A_at(s: float) -> np.ndarray:  # det of columns (0, 1) = (s - 0.3)(s + 1)
        return np.array([[s - 0.3, 0.0, 1.0, 0.0], [0.0, s + 1.0, 0.0, 1.0]])

    ends = minors(np.array([A_at(0.0), A_at(1.0)]))
    # Columns (0, 1) and (0, 3) share the factor s - 0.3: one root for both.
    [(k, s, cables)] = minors.crossings(ends, lambda k, s: minors(A_at(s)[None])[0])
    assert k == 0 and s == pytest.approx(0.3, abs=1e-9) and cables == (0, 1)
    with pytest.raises(UserInputError, match=r"C\(30, 15\)"):
        BalanceMinors(15, 30, "many")


def test_the_checkers_cross_product_is_numpys() -> None:
    rng = np.random.default_rng(5)
    for shape in ((3,), (7, 3)):
        a, b = rng.normal(size=shape), rng.normal(size=shape)
        assert np.array_equal(cross(a, b), np.cross(a, b))


def test_a_robot_without_cables(panda) -> None:
    """Any robot: the Panda has no cables, so limits, speeds, σmin and motion are what is checked."""
    qa = np.array([0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8])
    t, q, dq, _ = cubic(qa, qa + 0.3, 2.0)
    empty = np.zeros((len(t), 0))
    traj = Trajectory(t, q, dq, empty, empty, empty, empty, metadata(None, None, sigma_min=0.01))
    assert check(panda, None, traj, base=None).ok
    fast = Trajectory(t / 4, q, dq * 4, empty, empty, empty, empty, traj.metadata)
    report = check(panda, None, fast, base=None)
    assert "joint_speed" not in report.terms() and "joint_accel" in report.terms()


def test_a_cable_end_is_flat_for_the_checker_as_for_the_world(slider: Robot) -> None:
    """A ball (r 5 cm, the probe) slides along the axis of a cable that ends at x = 0.5 m: its
    gap to the jacket's flat end is 0.45 − q. The checker refuses it only within the probe's
    margin (standoff − tolerance, 24 mm), at the gap itself, as the planner's world does; with
    a capsule per segment it reached the jacket's radius (6 cm) further out."""
    end = Cable("c", ((0.5, 0.0, 0.5), (3.0, 0.0, 0.5)), 0.06)
    far = trimesh.creation.box((0.1, 0.1, 0.1))
    far.apply_translation((0.0, 5.0, 0.5))
    scene = Scene("end", Path("none"), "mesh", (end,), Corridor(((-1.0, 0.0), (1.0, 0.0))), mesh=far)
    base = CarrierPose(0.0, 0.0, 0.0, 0.5)
    margin = ClearanceParams().probe_standoff_m - ClearanceParams().probe_tolerance_m
    _, world = CollisionWorld.on_carrier(slider, scene, base)
    for q_end, refused in ((0.42, False), (0.44, True)):  # closest gaps 3 cm and 1 cm
        t, q, dq, _ = cubic(np.array([0.30]), np.array([q_end]), 2.0)
        empty = np.zeros((len(t), 0))
        traj = Trajectory(t, q, dq, empty, empty, empty, empty, metadata(None, base, sigma_min=0.0))
        report = check(slider, scene, traj, base=base)
        clearance = [v for v in report.violations if v.term == "clearance"]
        assert bool(clearance) == refused == bool(world.collides(q[-1]))
        if refused:
            assert clearance[0].detail.startswith("ball to cable c")
            assert clearance[0].value == pytest.approx(0.45 - q_end, abs=1e-6)
            first = float(clearance[0].detail.split("from t = ")[1].split(" ")[0])
            assert 0.45 - float(np.interp(first, t, q[:, 0])) == pytest.approx(margin, abs=2e-3)


def test_the_outside_of_a_bend_is_round_for_the_checker(slider: Robot) -> None:
    """A cable bends by 90° at (0.6, 0, 0.5), its outside facing the ball (r 5 cm, the probe)
    that slides along x towards it: the round tube there is the ball about the bend's vertex,
    so the gap is 0.6 − q − 0.06 − 0.05 (0.02 m at q = 0.47). The checker reports exactly that;
    cylinders alone, without the ball at the vertex, would leave 47 mm and refuse nothing."""
    bend = Cable("v", ((1.6, 1.0, 0.5), (0.6, 0.0, 0.5), (1.6, -1.0, 0.5)), 0.06)
    far = trimesh.creation.box((0.1, 0.1, 0.1))
    far.apply_translation((0.0, 5.0, 0.5))
    scene = Scene("bend", Path("none"), "mesh", (bend,), Corridor(((-1.0, 0.0), (1.0, 0.0))), mesh=far)
    base = CarrierPose(0.0, 0.0, 0.0, 0.5)
    t, q, dq, _ = cubic(np.array([0.30]), np.array([0.47]), 2.0)
    empty = np.zeros((len(t), 0))
    traj = Trajectory(t, q, dq, empty, empty, empty, empty, metadata(None, base, sigma_min=0.0))
    clearance = [v for v in check(slider, scene, traj, base=base).violations if v.term == "clearance"]
    assert len(clearance) == 1 and clearance[0].detail.startswith("ball to cable v")
    assert clearance[0].value == pytest.approx(0.6 - 0.47 - 0.06 - 0.05, abs=1e-6)


# --- files and the command line ------------------------------------------------------------------


def test_csv_round_trip(safe: Trajectory, tmp_path: Path) -> None:
    csv_path, json_path = write_trajectory(safe, tmp_path / "move.csv")
    back = read_trajectory(csv_path)
    for name in ("t_s", "q", "dq", "cable_lengths_m", "cable_speeds_m_s", "tensions_n", "motor_lengths_m"):
        np.testing.assert_array_equal(getattr(back, name), getattr(safe, name))
    assert back.metadata == {**safe.metadata, "versions": back.metadata["versions"]}
    assert json.loads(json_path.read_text())["samples"] == 201


def test_check_file_reads_what_was_written(safe: Trajectory, tmp_path: Path) -> None:
    csv_path, _ = write_trajectory(safe, tmp_path / "move.csv")
    assert check_file(csv_path).ok


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_cli_exit_codes(safe: Trajectory, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good, _ = write_trajectory(safe, tmp_path / "good.csv")
    code, out, _ = _run(["check", str(good), "--json"], capsys)
    assert code == 0
    assert json.loads(out) == {"ok": True, "violations": [], "samples": 201, "critical_states": 0,
                               "states_checked": json.loads(out)["states_checked"]}
    T = safe.tensions_n[60].copy()
    T[2] = 4.0
    bad, _ = write_trajectory(set_tensions(safe, 60, T), tmp_path / "bad.csv")
    code, out, _ = _run(["check", str(bad), "--json"], capsys)
    result = json.loads(out)
    assert code == 1 and result["ok"] is False
    assert {"t_s": 0.6, "term": "tension", "value": 4.0, "limit": 5.0, "unit": "N",
            "detail": "L3"} in result["violations"]
    code, out, _ = _run(["check", str(bad)], capsys)
    assert code == 1 and "tension: 4 N (limit 5)" in out and out.splitlines()[-1].startswith("2 violation")


def _edited(src: Path, dst: Path, edit) -> Path:
    rows = [line.split(",") for line in src.read_text().splitlines()]
    dst.write_text("\n".join(",".join(r) for r in edit(rows)) + "\n")
    dst.with_suffix(".json").write_text(src.with_suffix(".json").read_text())
    return dst


def _drop_column(rows: list[list[str]], name: str) -> list[list[str]]:
    j = rows[0].index(name)
    return [r[:j] + r[j + 1 :] for r in rows]


def _spoil_cell(rows: list[list[str]]) -> list[list[str]]:
    rows[5][3] = "abc"
    return rows


@pytest.mark.parametrize(("edit", "message"), [
    (lambda rows: _drop_column(rows, "T3"), "missing T3"),
    (_spoil_cell, "line 6, column 4: 'abc' is not a number"),
])
def test_cli_malformed_csv(safe: Trajectory, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                           edit, message: str) -> None:
    good, _ = write_trajectory(safe, tmp_path / "good.csv")
    broken = _edited(good, tmp_path / "broken.csv", edit)
    code, out, err = _run(["check", str(broken), "--json"], capsys)
    assert code == 2 and out == ""
    assert len(err.splitlines()) == 1 and message in err and err.startswith("tendonplan: error:")


def test_cli_bad_setup(safe: Trajectory, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good, json_path = write_trajectory(safe, tmp_path / "good.csv")
    code, out, err = _run(["check", str(good), "--base", "5,2,0"], capsys)  # 1.75 m off the corridor
    assert code == 2 and out == "" and "outside the corridor" in err and len(err.splitlines()) == 1
    json_path.unlink()
    code, _, err = _run(["check", str(good)], capsys)
    assert code == 2 and "no metadata JSON" in err and len(err.splitlines()) == 1


def test_cli_base_override_moves_the_arm(safe: Trajectory, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    # The same motion from a stop 0.2 m to the left: the probe comes too close to cable L3-C.
    good, _ = write_trajectory(safe, tmp_path / "good.csv")
    code, out, _ = _run(["check", str(good), "--base", "5,0.2,0", "--json"], capsys)
    terms = {v["term"] for v in json.loads(out)["violations"]}
    assert code == 1 and "clearance" in terms


# --- the clearance term's culls are proofs ------------------------------------------------------


def _every_pair(world, tubes: list | None = None) -> dict[str, tuple[float, float]]:
    """The clearance failures by coal on every pair (no cull), as `Clearance.failures` words them;
    `tubes` (primitive, owner) instead of the world's."""
    import coal

    from tendonplan.plan.check_clearance import coal_transform

    geoms = world.gmodel.geometryObjects
    placed = [(g.geometry, coal_transform(M)) for g, M in zip(geoms, world.gdata.oMg, strict=True)]
    worst: dict[str, tuple[float, float]] = {}

    def note(subject: str, o1, o2, required: float) -> None:
        request = coal.CollisionRequest()
        request.security_margin = required
        if coal.collide(*o1, *o2, request, coal.CollisionResult()):
            d = coal.distance(*o1, *o2, coal.DistanceRequest(), coal.DistanceResult())
            if subject not in worst or d - required < worst[subject][0] - worst[subject][1]:
                worst[subject] = (float(d), required)

    for i, obj in enumerate(placed):
        link = world.links[i]
        if world.structure is not None:
            note(f"{link} to structure", obj, (world.structure, world.scene_tf), world.params.clearance_m)
        for tube, owner in tubes if tubes is not None else zip(world.tubes, world.tube_owner, strict=True):
            note(f"{link} to cable {owner}", obj, tube, world.cable_margin[i])
    for i, k in world.self_pairs:
        note(f"{world.links[i]} to {world.links[k]}", placed[i], placed[k], world.params.self_clearance_m)
    return worst


@pytest.mark.parametrize("which", ["paper", "panda"])
def test_the_clearance_culls_keep_every_pair_within_its_gap(which: str, paper: Robot, panda: Robot, rect,
                                                            rng: np.random.Generator) -> None:
    """The checker keeps only the cable primitives within the arm's reach of the base and sends
    coal only the pairs whose bounding spheres come within the pair's gap. On random
    configurations at a stop beside the left rack (the paper arm) and in the middle of the tunnel
    (the Panda, which folds onto itself), its failures are coal's on every pair, every primitive
    of every cable included."""
    from tendonplan.plan.check_arm import Arm
    from tendonplan.plan.check_clearance import Clearance

    robot = paper if which == "paper" else panda
    _, scene, _, _ = rect
    mount = CarrierPose(5.0, 0.15, 0.0).se3() if which == "paper" else POSE.se3()
    arm = Arm(robot, mount, None)
    params = ClearanceParams(self_clearance_m=0.005)
    world = Clearance(arm, robot, scene, mount, params)
    everything = Clearance(arm, robot, scene, mount, params)
    everything._tubes(scene, mount.inverse(), math.inf)
    assert len(everything.tubes) > len(world.tubes)  # the reach bound leaves some out
    kinds = set()
    for q in robot.random_q(120, rng):
        arm.kinematics(q)
        got = {s: (d, r) for s, d, r in world.failures()}
        expected = _every_pair(world, list(zip(everything.tubes, everything.tube_owner, strict=True)))
        assert got.keys() == expected.keys()
        for subject, (d, r) in expected.items():
            assert got[subject] == pytest.approx((d, r), abs=1e-12)
            kinds.add("self" if " to cable " not in subject and "structure" not in subject
                      else subject.split(" to ")[1].split()[0])
    assert {"cable", "structure"} <= kinds and (which == "paper" or "self" in kinds)


@pytest.mark.parametrize("structure", ["mesh", "scan"])
def test_the_kept_distances_stay_proofs_along_slow_sweeps(structure: str, paper: Robot, rect,
                                                          rng: np.random.Generator) -> None:
    """Along sweeps of 10 mrad steps (as the dense grid moves) beside the left rack, through a
    state where a link meets a cable and one where it meets the structure, the checker asks the
    structure and the tubes again only where a kept distance, less the travel since, does not
    clear the gap; its failures stay coal's on every pair, with the structure's mesh (a BVH) and
    as a scan's voxels (an OcTree), and most geometry states are spared."""
    from dataclasses import replace

    from tendonplan.plan.check_arm import Arm
    from tendonplan.plan.check_clearance import Clearance, KeptDistances

    _, scene, _, _ = rect
    if structure == "scan":
        points = trimesh.sample.sample_surface(scene.mesh, 200_000, seed=9)[0]
        points = points[np.abs(points[:, 0] - 5.0) < 1.8]
        voxels = (np.unique(np.floor(points / 0.02), axis=0) + 0.5) * 0.02
        scene = replace(scene, kind="cloud", mesh=None, voxels=voxels, voxel_m=0.02)
    mount = CarrierPose(5.0, 0.15, 0.0).se3()
    arm = Arm(paper, mount, None)
    world = Clearance(arm, paper, scene, mount, ClearanceParams(self_clearance_m=0.005))
    asked, states = [], 0
    stale = KeptDistances.stale

    def counting(self, centres, clear):
        out = stale(self, centres, clear)
        asked.append(len(out))
        return out

    KeptDistances.stale = counting
    try:
        kinds = set()
        for q in _meeting(world, arm, paper, rng, ("cable", "structure")):
            step = rng.normal(0.0, 1.0, q.shape)
            qa, qb = q - 0.6 * step / np.abs(step).max(), q + 0.6 * step / np.abs(step).max()
            for s in np.linspace(0.0, 1.0, 121):
                arm.kinematics((1 - s) * qa + s * qb)
                got = {name: (d, r) for name, d, r in world.failures()}
                expected = _every_pair(world)
                assert got.keys() == expected.keys()
                for subject, (d, r) in expected.items():
                    assert got[subject] == pytest.approx((d, r), abs=1e-12)
                    kinds.add(subject.split(" to ")[1].split()[0])
                states += 1
    finally:
        KeptDistances.stale = stale
    assert {"cable", "structure"} <= kinds
    geometry_states = 2 * states * len(world.links)  # the structure's and the tubes' bounds
    assert sum(asked) < 0.5 * geometry_states


def _meeting(world, arm, robot: Robot, rng: np.random.Generator, kinds: tuple[str, ...]) -> list[np.ndarray]:
    """A random configuration per kind ("cable", "structure") where some link fails it."""
    found: dict[str, np.ndarray] = {}
    for q in robot.random_q(400, rng):
        arm.kinematics(q)
        pin.updateGeometryPlacements(arm.model, arm.data, world.gmodel, world.gdata)
        for subject in _every_pair(world):
            found.setdefault(subject.split(" to ")[1].split()[0], q)
        if all(k in found for k in kinds):
            return [found[k] for k in kinds]
    raise AssertionError(f"no random configuration fails {kinds} (found {sorted(found)})")


def test_the_checks_over_a_whole_grid_are_the_checks_state_by_state(rng: np.random.Generator) -> None:
    """`above_each`, `below_each` and `within_each` record the runs that `above` and `below`
    record state by state, a run crossing from one bound to the other included."""
    from tendonplan.plan.check_report import Collector, Term

    t = np.cumsum(rng.uniform(0.01, 0.02, 200))
    values = rng.normal(0.0, 1.0, 200)
    values[50:53] = [-2.0, 2.0, -2.0]  # one run past both bounds in turn
    limit = rng.uniform(0.5, 1.5, 200)
    each, one = Collector(), Collector()
    each.within_each(t, Term.TENSION, "c1", values, -limit, limit, "N", 0.1)
    each.above_each(t, Term.CABLE_SPEED, "c1", values, 1.2, "m/s", 0.0)
    each.below_each(t, Term.SIGMA, "tip", values, -0.8, "m/rad", 0.05)
    for k in range(len(t)):
        one.below(k, t[k], Term.TENSION, "c1", values[k], -limit[k], "N", 0.1)
        one.above(k, t[k], Term.TENSION, "c1", values[k], limit[k], "N", 0.1)
        one.above(k, t[k], Term.CABLE_SPEED, "c1", values[k], 1.2, "m/s", 0.0)
        one.below(k, t[k], Term.SIGMA, "tip", values[k], -0.8, "m/rad", 0.05)
    assert len(one.violations()) > 10
    assert each.violations() == one.violations()
    assert any("3 states" in v.detail and v.term == "tension" for v in each.violations())


def test_the_balance_of_many_states_is_the_balance_of_each(paper: Robot, rng: np.random.Generator) -> None:
    """The balance taken for a whole trajectory at once equals it taken state by state (to
    rounding), and the least residual over λ is no larger than on a fine grid of λ and within
    its spacing's reach of it."""
    from tendonplan.plan.check_arm import Arm, min_residuals

    arm = Arm(paper, TILTED.se3(), np.array([0.0, 0.0, -5.0]))
    Q = paper.random_q(12, rng)
    dQ, lo, hi = (rng.normal(0.0, 0.5, Q.shape) for _ in range(3))
    A, tip, (r_lo, r_hi) = arm.balance.at_many(Q, dQ, [lo, hi])
    for n in range(len(Q)):
        A1, tip1, (r_lo1, r_hi1) = arm.balance.at(Q[n], dQ[n], [lo[n], hi[n]])
        np.testing.assert_allclose(A[n], A1, rtol=0, atol=1e-13)
        np.testing.assert_allclose(tip[n], tip1, rtol=0, atol=1e-13)
        np.testing.assert_allclose(r_lo[n], r_lo1, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r_hi[n], r_hi1, rtol=0, atol=1e-12)
    assert np.abs(tip).max() > 0.1 and np.abs(A).max() > 0.01
    L = arm.lengths_many(Q)
    for n in range(len(Q)):
        np.testing.assert_allclose(L[n], arm.lengths(Q[n]), rtol=0, atol=1e-15)
    e = np.einsum("nrm,nm->nr", A, rng.uniform(20.0, 200.0, (len(Q), A.shape[2]))) + tip - r_lo
    d = r_hi - r_lo
    best, lam = min_residuals(e, d)
    grid = np.linspace(0.0, 1.0, 20001)
    on_grid = np.abs(e[:, None, :] - grid[None, :, None] * d[:, None, :]).max(axis=2).min(axis=1)
    assert np.all(best <= on_grid + 1e-12)
    assert np.all(on_grid - best <= np.abs(d).max(axis=1) * 0.5 / 20000 + 1e-12)
    np.testing.assert_allclose(np.abs(e - lam[:, None] * d).max(axis=1), best, rtol=0, atol=1e-12)
