"""Tension-feasible IK: round trips, slack-cable targets, a Panda without cables, bad input, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import PANDA_URDF, SHARE

from tendonplan.cli import main
from tendonplan.errors import ConfigError, UserInputError
from tendonplan.plan.ik import IKParams, IKSolver
from tendonplan.robot import PaperArmParams, Robot, paper_arm_robot
from tendonplan.robot.batch import BatchKinematics
from tendonplan.robot.paper_ik import approach_seeds
from tendonplan.robot.statics import solve_tensions


@pytest.fixture(scope="module")
def arm() -> Robot:
    return paper_arm_robot()


@pytest.fixture(scope="module")
def ik(arm: Robot) -> IKSolver:
    return IKSolver(arm)


def _valid_targets(ik: IKSolver, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        q = ik.robot.random_q(1, rng)[0]
        st = ik.robot.state(q)
        if ik.check(q, st.tip_position, st.probe_axis)[0]:
            out.append((st.tip_position, st.probe_axis))
    return out


def test_round_trips(ik: IKSolver, arm: Robot) -> None:
    prm = ik.params
    for target, approach in _valid_targets(ik, 25, seed=11):
        res = ik.solve(target, approach)
        assert res.status == "solved", res.reason
        st = arm.state(res.q)
        assert np.linalg.norm(st.tip_position - target) <= prm.position_tol_m
        assert np.degrees(np.arccos(min(1.0, st.probe_axis @ approach))) <= prm.angle_tol_deg
        assert arm.within_limits(res.q)
        assert st.sigma_min >= prm.sigma_threshold + prm.sigma_margin - 1e-6
        tension = solve_tensions(arm, res.q)
        assert tension.feasible and tension.margin_n >= prm.tension_margin_n - 1e-6
        assert np.all(res.tensions >= arm.tension.min_n - 1e-6)
        assert np.all(res.tensions <= arm.tension.max_n + 1e-6)
        assert res.position_error <= prm.position_tol_m and res.solve_ms > 0


def _slack_only_target(arm: Robot, ik: IKSolver) -> tuple[np.ndarray, np.ndarray]:
    """A target whose every closed-form solution (dense roll grids) has a slack cable."""
    batch = BatchKinematics(arm)
    rng = np.random.default_rng(3)
    lo, hi = arm.lower, arm.upper
    for _ in range(2000):
        q = arm.random_q(1, rng)[0]
        st = arm.state(q)
        if st.sigma_min < 0.1:
            continue
        Q = approach_seeds(
            PaperArmParams(),
            st.tip_position,
            st.probe_axis,
            lo,
            hi,
            np.linspace(lo[1], hi[1], 25),
            np.linspace(lo[5], hi[5], 13),
        )
        if len(Q) < 20:
            continue
        s = batch.placements(Q)
        _, margin, _ = arm.tension_solver.solve_batch(*batch.balance_system(s))
        if margin.max() < -20.0:  # far from feasible everywhere on the family
            return st.tip_position, st.probe_axis
    raise AssertionError("no slack-only target found")


def test_slack_cable_target_is_tension_infeasible(ik: IKSolver, arm: Robot) -> None:
    target, approach = _slack_only_target(arm, ik)
    res = ik.solve(target, approach)
    assert res.status == "tension-infeasible", (res.status, res.reason)
    assert "slack" in res.reason or "above T_max" in res.reason
    assert res.position_error <= 1e-3 and res.tension_margin_n < 0.0


def test_bad_input(ik: IKSolver) -> None:
    with pytest.raises(UserInputError, match="non-zero"):
        ik.solve([0.3, 0.0, 0.8], [0.0, 0.0, 0.0])
    with pytest.raises(UserInputError):
        ik.solve([0.3, np.nan, 0.8], [0.0, 0.0, 1.0])
    far = ik.solve([30.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    assert far.status == "unreachable" and "30.02 m from the arm base" in far.reason and far.starts == 0
    target, approach = _valid_targets(ik, 1, seed=5)[0]
    heavy = ik.solve(target, approach, force=[0.0, 0.0, -1e6])
    assert heavy.status == "tension-infeasible", heavy.reason


def test_panda_without_cables() -> None:
    panda = Robot.from_urdf(
        PANDA_URDF,
        package_dirs=[str(SHARE)],
        tip_frame="panda_hand_tcp",
        locked_joints={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0},
    )
    solver = IKSolver(panda, IKParams(library_size=5000))
    for target, approach in _valid_targets(solver, 8, seed=2):
        res = solver.solve(target, approach)
        assert res.status == "solved", res.reason
        assert res.tensions is None and res.sigma_min >= 0.07 - 1e-6


def test_params_toml(tmp_path: Path) -> None:
    good = tmp_path / "ik.toml"
    good.write_text("[ik]\nsigma_margin = 0.02\nmax_starts = 3\n")
    assert IKParams.load(good).sigma_required == pytest.approx(0.08)
    bad = tmp_path / "bad.toml"
    bad.write_text("[ik]\nsigma_margn = 0.02\n")
    with pytest.raises(ConfigError, match="sigma_margn"):
        IKParams.load(bad)


def test_cli(capsys: pytest.CaptureFixture[str], ik: IKSolver) -> None:
    target, approach = _valid_targets(ik, 1, seed=8)[0]
    argv = ["ik", "--json", "--target", *map(str, target), "--approach", *map(str, approach)]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "solved" and len(out["q"]) == 7 and len(out["tensions"]) == 10
    for key in ("reason", "sigma_min", "position_error", "angle_error_deg", "solve_ms"):
        assert key in out
    assert main(["ik", "--json", "--target", "-9", "0", "0.5", "--approach", "-1", "0", "0"]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "unreachable"
    assert main(["ik", "--target", "0", "0", "1", "--approach", "0", "0", "0"]) == 2
    with pytest.raises(SystemExit) as exc:
        main(["ik", "--target", "0", "0", "--approach", "0", "0", "1"])
    assert exc.value.code == 2


def test_round_trips_at_theta_b_zero(ik: IKSolver, arm: Robot) -> None:
    """Where a ball joint's coordinate rows go blind the NLP balances torques as the re-check
    does, so targets of poses with θb1 = 0 or θb2 = 0 are solved."""
    rng = np.random.default_rng(21)
    found = 0
    while found < 6:
        q = arm.random_q(1, rng)[0]
        q[2 if found % 2 else 6] = 0.0
        st = arm.state(q)
        if not ik.check(q, st.tip_position, st.probe_axis)[0]:
            continue
        found += 1
        res = ik.solve(st.tip_position, st.probe_axis)
        assert res.status == "solved", res.reason
        assert solve_tensions(arm, res.q).margin_n >= ik.params.tension_margin_n - 1e-6
