"""Two design parameters beyond the paper: a probe bent from the wrist axis, an offset elbow axis.

Every back end reads the generated URDF and routing, so each is checked against an independent
hand-written chain (robot/arm.py's docstring): the exported file parsed by yourdfpy, Pinocchio, the
CasADi expressions, the cables and their Jacobian, the statics, the closed-form seeds and the IK.
"""

from __future__ import annotations

import difflib
import json
import math

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
import tomli_w
import yourdfpy
from test_robot_derivatives import _central

from tendonplan.cli import main
from tendonplan.config import ParamError
from tendonplan.plan.ik import IKParams, IKSolver
from tendonplan.robot import PaperArmParams, Robot, export_paper_arm, paper_arm_robot
from tendonplan.robot.arm import TIP_FRAME, URDF_NAME, paper_arm_urdf
from tendonplan.robot.paper_ik import approach_seeds, hierarchical_ik
from tendonplan.robot.selfcollision import self_pair_rule
from tendonplan.robot.statics import balance_system
from tendonplan.robot.symbolic import SymbolicModel, robot_expressions

BENDS_DEG = (30.0, -45.0, 90.0)


# --- the chain by hand (robot/arm.py docstring) -------------------------------------------------


def _rot(axis: int, angle: float) -> np.ndarray:
    T = np.eye(4)
    c, s = math.cos(angle), math.sin(angle)
    i, k = [(1, 2), (2, 0), (0, 1)][axis]
    T[i, i], T[i, k], T[k, i], T[k, k] = c, -s, s, c
    return T


def _move(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _cable_joint(h: float, theta_m: float, theta_r: float, theta_b: float) -> np.ndarray:
    return _rot(2, theta_m) @ _rot(1, theta_b) @ _rot(2, theta_r - theta_m) @ _move(z=h)


def _hand_fk(p: PaperArmParams, q: np.ndarray) -> dict[str, np.ndarray]:
    """Frames of the chain in the base frame, 4x4, from the parameters alone."""
    h, e = p.joint_height_m, p.elbow_offset_m
    o1 = _cable_joint(h, q[0], q[1], q[2])
    C = o1 @ _move(z=p.upper_arm_m)
    O2 = C @ _move(y=e) @ _rot(0, q[3]) @ _move(z=p.intermediate_link_m)
    o2 = O2 @ _cable_joint(h, q[4], q[5], q[6])
    tip = o2 @ _rot(0, math.radians(p.probe_bend_deg)) @ _move(z=p.probe_length_m)
    return {"upper_arm": C, "wrist_fixed": O2, "wrist_moving": o2, TIP_FRAME: tip}


def _pin_frame(robot: Robot, q: np.ndarray, frame: str) -> np.ndarray:
    return robot.state(q, jacobians=False).placement(robot.frame_id(frame)).homogeneous


def _casadi_frame(robot: Robot, q: np.ndarray, frame: str) -> np.ndarray:
    sym = SymbolicModel(robot.model, robot.E)
    R, p = sym.frame_pose(frame)
    R_q, p_q = ca.Function("frame", [sym.q], [R, p])(q)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.asarray(R_q), np.asarray(p_q).ravel()
    return T


def _random_q(robot: Robot, n: int, seed: int) -> np.ndarray:
    return robot.random_q(n, np.random.default_rng(seed))


# --- the bent probe -----------------------------------------------------------------------------


@pytest.mark.parametrize("bend_deg", BENDS_DEG)
def test_bent_probe_tip_agrees_in_yourdfpy_pinocchio_casadi_and_by_hand(bend_deg: float,
                                                                        tmp_path) -> None:
    p = PaperArmParams(probe_bend_deg=bend_deg)
    robot = paper_arm_robot(p)
    urdf_path, _ = export_paper_arm(p, tmp_path)
    urdf = yourdfpy.URDF.load(str(urdf_path), load_meshes=False)
    assert urdf.validate()
    tip_fn = robot_expressions(robot).functions()
    beta = math.radians(bend_deg)
    for q in _random_q(robot, 10, seed=1):
        hand = _hand_fk(p, q)[TIP_FRAME]
        urdf.update_cfg(dict(zip(urdf.actuated_joint_names, robot.to_urdf(q), strict=True)))
        np.testing.assert_allclose(urdf.get_transform(TIP_FRAME, "shoulder_fixed"), hand, atol=1e-12)
        np.testing.assert_allclose(_pin_frame(robot, q, TIP_FRAME), hand, atol=1e-12)
        out = tip_fn(q=q)
        np.testing.assert_allclose(np.asarray(out["tip_position"]).ravel(), hand[:3, 3], atol=1e-12)
        np.testing.assert_allclose(np.asarray(out["tip_rotation"]), hand[:3, :3], atol=1e-12)
        # The sensor axis (tip +Z) at the bend from the wrist axis, turned about o2's X.
        wrist = _pin_frame(robot, q, "wrist_moving")
        z_tip, z_wrist, x_wrist = hand[:3, 2], wrist[:3, 2], wrist[:3, 0]
        assert math.acos(np.clip(z_tip @ z_wrist, -1, 1)) == pytest.approx(abs(beta), abs=1e-12)
        assert z_tip @ x_wrist == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(np.cross(z_wrist, z_tip), math.sin(beta) * x_wrist, atol=1e-12)
        np.testing.assert_allclose(robot.state(q).probe_axis, z_tip, atol=1e-12)


def _diff(a: PaperArmParams, b: PaperArmParams) -> tuple[list[str], list[str]]:
    """Lines only in a's URDF, lines only in b's."""
    lines = list(difflib.ndiff(paper_arm_urdf(a).splitlines(), paper_arm_urdf(b).splitlines()))
    return ([x[2:] for x in lines if x.startswith("- ")], [x[2:] for x in lines if x.startswith("+ ")])


def test_bent_probe_changes_only_the_probe_mount_origin() -> None:
    gone, added = _diff(PaperArmParams(), PaperArmParams(probe_bend_deg=90.0))
    assert gone == ['    <origin xyz="0.0 0.0 0.05" rpy="0.0 0.0 0.0"/>']
    z, half_pi = 0.05 * math.cos(math.pi / 2), math.pi / 2  # 3.06e-18: cos of the rounded π/2
    assert added == [f'    <origin xyz="0.0 -0.05 {z!r}" rpy="{half_pi!r} 0.0 0.0"/>']
    # The probe's collision cylinder is in the tip frame, so it follows the rod unchanged.
    robot = paper_arm_robot(PaperArmParams(probe_bend_deg=90.0))
    probe = next(g for g in robot.collision_model.geometryObjects if g.name.startswith(TIP_FRAME))
    tip = robot.model.frames[robot.frame_id(TIP_FRAME)].placement
    in_tip = tip.inverse() * probe.placement
    np.testing.assert_allclose(in_tip.translation, [0.0, 0.0, -0.025], atol=1e-15)
    np.testing.assert_allclose(in_tip.rotation, np.eye(3), atol=1e-15)
    assert probe.geometry.halfLength == 0.025


def _valid_targets(ik: IKSolver, n: int, seed: int, tries: int = 500) -> list[np.ndarray]:
    """Configurations the IK's own check accepts for their tip pose (bounded search)."""
    rng, out = np.random.default_rng(seed), []
    for q in ik.robot.random_q(tries, rng):
        st = ik.robot.state(q)
        if ik.check(q, st.tip_position, st.probe_axis)[0]:
            out.append(q)
            if len(out) == n:
                return out
    raise AssertionError(f"only {len(out)} of {n} valid configurations in {tries} samples")


@pytest.mark.parametrize("bend_deg", BENDS_DEG)
def test_ik_reaches_position_and_axis_with_a_bent_probe(bend_deg: float) -> None:
    p = PaperArmParams(probe_bend_deg=bend_deg, elbow_offset_m=0.07)
    # Free space and no C compilation: a solver in well under a second.
    ik = IKSolver(paper_arm_robot(p), IKParams(library_size=2000, compile=False))
    prm = ik.params
    for q0 in _valid_targets(ik, 4, seed=7):
        target = _hand_fk(p, q0)[TIP_FRAME]
        res = ik.solve(target[:3, 3], target[:3, 2])
        assert res.status == "solved", res.reason
        tip = _hand_fk(p, res.q)[TIP_FRAME]
        assert np.linalg.norm(tip[:3, 3] - target[:3, 3]) <= prm.position_tol_m
        assert math.degrees(math.acos(min(1.0, tip[:3, 2] @ target[:3, 2]))) <= prm.angle_tol_deg
        assert ik.robot.within_limits(res.q)


# --- the closed form --------------------------------------------------------------------------

DESIGNS = [PaperArmParams(probe_bend_deg=30.0, elbow_offset_m=0.1),
           PaperArmParams(probe_bend_deg=-90.0, elbow_offset_m=-0.2),
           PaperArmParams(probe_bend_deg=120.0),
           PaperArmParams(elbow_offset_m=0.3)]


@pytest.mark.parametrize("p", DESIGNS, ids=lambda p: f"bend{p.probe_bend_deg:g}-e{p.elbow_offset_m:g}")
def test_closed_form_seeds_are_exact_for_bend_and_offset(p: PaperArmParams) -> None:
    """The Robot's seeds hook is the generalised closed form: every seed reaches the tip pose."""
    robot = paper_arm_robot(p)
    assert robot.analytic_seeds is not None and robot.analytic_seeds.params == p
    lo, hi = robot.lower, robot.upper
    phis, psis = np.linspace(lo[1], hi[1], 5), np.linspace(lo[5], hi[5], 3)
    seeded = 0
    for q0 in _random_q(robot, 40, seed=3):
        goal = _hand_fk(p, q0)[TIP_FRAME]
        Q = robot.analytic_seeds(goal[:3, 3], goal[:3, 2], lo, hi, phis, psis)
        for q in Q:
            tip = _hand_fk(p, q)[TIP_FRAME]
            np.testing.assert_allclose(tip[:3, 3], goal[:3, 3], atol=1e-12)
            np.testing.assert_allclose(tip[:3, 2], goal[:3, 2], atol=1e-12)
            assert robot.within_limits(q)
        seeded += len(Q) > 0
    assert seeded >= 36  # a target of a random valid q nearly always has seeds


def test_closed_form_seeds_contain_the_configuration_that_made_the_target() -> None:
    """With the tip roll sampled densely (a bent probe's free quantity), one seed is q0."""
    p = PaperArmParams(probe_bend_deg=40.0, elbow_offset_m=0.1)
    robot = paper_arm_robot(p)
    q0 = np.array([0.3, -0.2, 0.5, 0.8, -0.4, 0.1, 0.6])
    goal = _hand_fk(p, q0)[TIP_FRAME]
    Q = approach_seeds(p, goal[:3, 3], goal[:3, 2], robot.lower, robot.upper,
                       np.array([q0[1]]), np.zeros(900))
    assert np.abs(Q - q0).max(axis=1).min() < 5e-3


@pytest.mark.parametrize("p", DESIGNS, ids=lambda p: f"bend{p.probe_bend_deg:g}-e{p.elbow_offset_m:g}")
def test_hierarchical_ik_reaches_targets_for_bend_and_offset(p: PaperArmParams) -> None:
    robot = paper_arm_robot(p)
    solved = 0
    for q0 in _random_q(robot, 50, seed=5):
        target = _hand_fk(p, q0)[TIP_FRAME][:3, 3]
        res = hierarchical_ik(p, target, alpha=q0[3], phi=q0[1], psi=q0[5],
                              gammas=np.linspace(-np.pi, np.pi, 8, endpoint=False))
        for q in res.solutions:
            np.testing.assert_allclose(_hand_fk(p, q)[TIP_FRAME][:3, 3], target, atol=1e-12)
            assert robot.within_limits(q) and (q[1], q[3], q[5]) == (q0[1], q0[3], q0[5])
        solved += res.reachable
    assert solved >= 45


# --- the probe length ---------------------------------------------------------------------------


def test_longer_probe_moves_the_tip_along_its_axis_and_the_reach_bound() -> None:
    delta = 0.1
    for bend in (0.0, 30.0):
        short = paper_arm_robot(PaperArmParams(probe_length_m=0.2, probe_bend_deg=bend))
        long = paper_arm_robot(PaperArmParams(probe_length_m=0.2 + delta, probe_bend_deg=bend))
        for q in _random_q(short, 10, seed=9):
            a, b = short.tip_pose(q), long.tip_pose(q)
            np.testing.assert_allclose(b.translation - a.translation, delta * a.rotation[:, 2],
                                       atol=1e-12)
            np.testing.assert_allclose(b.rotation, a.rotation, atol=1e-15)
    # Straight probe: the bound is the chain h + l + k2 plus the probe cylinder's farthest rim,
    # h + l_probe/2 + hypot(r_probe, l_probe/2) from O2; it grows by Δ less the rim's share.
    p = PaperArmParams()
    r = p.geometry.probe_radius_m

    def reach(lp: float) -> float:
        base = 2 * p.joint_height_m + p.upper_arm_m + p.intermediate_link_m
        return base + lp / 2 + math.hypot(r, lp / 2)

    for lp in (0.2, 0.2 + delta):
        assert paper_arm_robot(PaperArmParams(probe_length_m=lp)).reach_m == pytest.approx(
            reach(lp), abs=1e-12)
    growth = reach(0.2 + delta) - reach(0.2)
    assert delta - 1.1e-4 < growth < delta  # 0.099894 m for Δ = 0.1 m


# --- the elbow offset ---------------------------------------------------------------------------

OFFSETS_M = (0.12, -0.25)


@pytest.mark.parametrize("offset_m", OFFSETS_M)
def test_elbow_offset_fk_matches_the_hand_chain(offset_m: float) -> None:
    p = PaperArmParams(elbow_offset_m=offset_m, probe_bend_deg=-30.0)
    robot = paper_arm_robot(p)
    for q in _random_q(robot, 10, seed=2):
        hand = _hand_fk(p, q)
        for frame, T in hand.items():
            np.testing.assert_allclose(_pin_frame(robot, q, frame), T, atol=1e-12)
            np.testing.assert_allclose(_casadi_frame(robot, q, frame), T, atol=1e-12)
        # The elbow axis (the intermediate link's origin) sits at (0, e, 0) in C.
        pivot = _pin_frame(robot, q, "intermediate")[:3, 3]
        np.testing.assert_allclose(pivot, (hand["upper_arm"] @ [0.0, offset_m, 0.0, 1.0])[:3],
                                   atol=1e-12)


@pytest.mark.parametrize("offset_m", OFFSETS_M)
def test_elbow_offset_cables_and_their_jacobian(offset_m: float) -> None:
    p = PaperArmParams(elbow_offset_m=offset_m)
    robot = paper_arm_robot(p)
    k1, k2 = p.elbow_bracket_m, p.intermediate_link_m
    for q in _random_q(robot, 10, seed=4):
        hand = _hand_fk(p, q)
        O2 = hand["wrist_fixed"][:3, 3]
        L = robot.cables.lengths(robot.state(q))
        for i, sign in ((4, 1.0), (5, -1.0)):  # L5, L6: A± = (0, e ± k1, 0) in C
            A = (hand["upper_arm"] @ [0.0, offset_m + sign * k1, 0.0, 1.0])[:3]
            assert L[i] == pytest.approx(np.linalg.norm(A - O2), abs=1e-12)
            # The bracket carries both anchors and the axis: the paper's lengths, whatever e.
            assert L[i] == pytest.approx(math.sqrt(k1**2 + k2**2 + 2 * sign * k1 * k2 * math.sin(q[3])),
                                         abs=1e-12)
        J_num = _central(lambda x: robot.cables.lengths(robot.state(x, jacobians=False)), q)
        np.testing.assert_allclose(robot.cables.jacobian(robot.state(q)), J_num, atol=1e-8)


def test_elbow_offset_bracket_is_a_collision_body() -> None:
    e = -0.2
    p = PaperArmParams(elbow_offset_m=e)
    robot = paper_arm_robot(p)
    geoms = robot.collision_model.geometryObjects
    assert len(geoms) == len(paper_arm_robot().collision_model.geometryObjects) + 1
    upper_arm = robot.model.frames[robot.frame_id("upper_arm")].placement
    on_upper_arm = [g for g in geoms if g.name.startswith("upper_arm")]
    bracket = next(g for g in on_upper_arm if abs(g.geometry.halfLength - abs(e) / 2) < 1e-15)
    in_c = upper_arm.inverse() * bracket.placement
    # From the arm's axis to the elbow axis along C's Y, as thick as the upper arm.
    np.testing.assert_allclose(in_c.translation, [0.0, e / 2, 0.0], atol=1e-15)
    np.testing.assert_allclose(np.abs(in_c.rotation[:, 2]), [0.0, 1.0, 0.0], atol=1e-15)
    assert bracket.geometry.radius == p.geometry.upper_arm_radius_m
    # It is tested against the bodies beyond the elbow that a folded arm brings near.
    pairs, _ = self_pair_rule(robot.model, robot.collision_model, np.zeros(robot.model.nq))
    partners = {pair.names[1 - pair.names.index(bracket.name)] for pair in pairs
                if bracket.name in pair.names}
    assert {"wrist_fixed_0", "wrist_moving_0", TIP_FRAME + "_0"} <= partners
    # No bracket, and the paper's file, without an offset.
    gone, added = _diff(PaperArmParams(), p)
    assert gone == ['    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>']
    assert added[-1] == '    <origin xyz="0.0 -0.2 0.0" rpy="0.0 0.0 0.0"/>'
    assert sum('name="elbow_bracket"' in line for line in added) == 2  # collision and visual


def test_design_statics_follow_the_urdf() -> None:
    """∇V is the derivative of the potential, and the NLP's symbolic statics rows equal
    statics.balance_system, for a bent, offset arm."""
    robot = paper_arm_robot(PaperArmParams(probe_bend_deg=60.0, elbow_offset_m=0.15))
    balance = robot_expressions(robot).balance_function()
    data = robot.model.createData()
    force = np.array([1.0, -2.0, 3.0])
    for q in _random_q(robot, 8, seed=6):
        grad = _central(lambda x: np.array([pin.computePotentialEnergy(robot.model, data,
                                                                      robot.to_urdf(x))]), q)[0]
        np.testing.assert_allclose(robot.gravity(q), grad, atol=1e-7)
        J_L, rhs = balance_system(robot, robot.state(q), force)
        out = balance(q=q, F=force)
        np.testing.assert_allclose(np.asarray(out["J_L"]), J_L, atol=1e-12)
        np.testing.assert_allclose(np.asarray(out["rhs"]).ravel(), rhs, atol=1e-10)


# --- parameters ---------------------------------------------------------------------------------


def test_scaled_scales_the_offset_not_the_bend() -> None:
    p = PaperArmParams(probe_bend_deg=45.0, elbow_offset_m=0.1).scaled(0.5)
    assert p.elbow_offset_m == 0.05 and p.probe_bend_deg == 45.0 and p.upper_arm_m == 0.325


@pytest.mark.parametrize(("key", "value", "rule"), [
    ("probe_bend_deg", 120.5, "must be <= 120"),
    ("probe_bend_deg", -121.0, "must be >= -120"),
    ("elbow_offset_m", 0.31, "must be <= 0.3"),
    ("elbow_offset_m", -0.5, "must be >= -0.3"),
])
def test_out_of_range_design_is_refused_in_one_line(key: str, value: float, rule: str, tmp_path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ParamError, match=rf"^{key} {rule}, got {value}$"):
        PaperArmParams(**{key: value})
    path = tmp_path / "arm.toml"
    path.write_text(tomli_w.dumps({"paper_arm": {key: value}}))
    out = tmp_path / "out"
    assert main(["urdf", "-o", str(out), "--params", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err] and f"{path} [paper_arm]: {key} {rule}, got {value}" in err
    assert not out.exists()


def test_range_ends_are_allowed() -> None:
    for kw in ({"probe_bend_deg": 120.0}, {"probe_bend_deg": -120.0}, {"elbow_offset_m": 0.3},
               {"elbow_offset_m": -0.3}):
        robot = paper_arm_robot(PaperArmParams(**kw))
        q = np.zeros(7)
        np.testing.assert_allclose(robot.tip_pose(q).homogeneous,
                                   _hand_fk(PaperArmParams(**kw), q)[TIP_FRAME], atol=1e-12)


def test_cli_exports_and_prints_the_design(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    p = PaperArmParams(probe_bend_deg=-45.0, elbow_offset_m=0.05)
    path = p.save(tmp_path / "arm.toml")
    assert main(["urdf", "-o", str(tmp_path / "urdf"), "--params", str(path)]) == 0
    assert (tmp_path / "urdf" / URDF_NAME).read_text() == paper_arm_urdf(p)
    routing = Robot.from_urdf(tmp_path / "urdf" / URDF_NAME,
                              routing=tmp_path / "urdf" / "paper_arm.routing.toml").routing
    assert [list(a.xyz) for a in routing.cables[4].anchors[:1] + routing.cables[5].anchors[:1]] == [
        [0.0, 0.1, 0.0], [0.0, 0.0, 0.0]]
    capsys.readouterr()
    assert main(["arm", "--json", "--params", str(path)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["paper_arm"]["probe_bend_deg"] == -45.0
    assert summary["paper_arm"]["elbow_offset_m"] == 0.05
    np.testing.assert_allclose(summary["rest_tip"], _hand_fk(p, np.zeros(7))[TIP_FRAME][:3, 3],
                               atol=1e-12)
    assert main(["arm", "--params", str(path)]) == 0
    text = capsys.readouterr().out
    assert "elbow_offset=0.05" in text and "probe bend (deg): -45" in text
