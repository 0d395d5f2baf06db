"""The capability map: conservative against the IK, gravity follows the tilt, cache, Panda, bad input.

Oracles: the IK (`IKSolver`, no scene) on a robot mounted at the tilt, `pose_verdict` on a cell's
witness configuration, and the single-configuration statics for the contact-force loads.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest

from tendonplan.config import ParamError
from tendonplan.errors import UserInputError
from tendonplan.plan.capability import (
    CapabilityMap,
    CapabilityParams,
    ValiditySettings,
    _Sampler,
    cache_key,
)
from tendonplan.plan.capability_build import rx
from tendonplan.plan.ik import IKParams, IKSolver, pose_verdict
from tendonplan.robot import PaperArmParams, Robot, paper_arm_robot
from tendonplan.robot.statics import balance_system

TILT_RAD = math.radians(45.0)
IK = IKParams()
SMALL = CapabilityParams(samples=100_000)  # builds in under a second
DENSE = CapabilityParams(samples=300_000)  # denser near the edge of the valid set (2.5 s)


def _mounted(robot: Robot, tilt_rad: float) -> Robot:
    return robot.with_mount(pin.SE3(rx(tilt_rad), np.zeros(3)))


def _build(robot: Robot, tilt_rad: float = TILT_RAD, params: CapabilityParams = SMALL,
           **kw: float) -> CapabilityMap:
    return CapabilityMap.build(robot, tilt_rad=tilt_rad, sigma_required=IK.sigma_required,
                               tension_margin_n=IK.tension_margin_n, params=params, **kw)


@pytest.fixture(scope="module")
def arm() -> Robot:
    return paper_arm_robot()


@pytest.fixture(scope="module")
def cmap(arm: Robot) -> CapabilityMap:
    return _build(arm, params=DENSE)


def test_every_ik_answer_scores_above_zero(arm: Robot, cmap: CapabilityMap) -> None:
    """Issue 10, item 8: a pose the map scores 0 holds no IK solution that the checks accept."""
    mounted = _mounted(arm, TILT_RAD)
    ik = IKSolver(mounted, IK)
    rng = np.random.default_rng(7)
    R = mounted.mount.rotation
    world_p, world_d, solved = [], [], []
    # Targets around sampled poses, pushed off them so that many lie at the edge of what is valid.
    for q in mounted.random_q(70, rng):
        st = mounted.state(q)
        d = st.probe_axis + 0.3 * rng.normal(size=3)
        p = st.tip_position + 0.05 * rng.normal(size=3)
        result = ik.solve(p, d / np.linalg.norm(d))
        world_p.append(p)
        world_d.append(d / np.linalg.norm(d))
        solved.append(result.solved)
    solved = np.array(solved)
    assert 15 <= solved.sum() < len(solved)  # both kinds, or the test says nothing
    # Row vectors: base = Rᵀ world is world @ R.
    scores = cmap.score(np.array(world_p) @ R, np.array(world_d) @ R, IK.angle_tol_deg)
    assert np.all(scores[solved] > 0.0), np.flatnonzero(solved & (scores == 0.0))


def test_the_sample_gap_keeps_every_pose_a_valid_sample_is_near(cmap: CapabilityMap) -> None:
    """CapabilityMap.score's sample-gap test against a brute-force search over the map's valid
    samples: every pose with a valid sample within the gap of its tip and the cone of its axis
    keeps its score, and the test does drop poses (its superset is not everything)."""
    gap, cone = 0.06, 15.0
    rng = np.random.default_rng(31)
    poses = cmap.valid_poses.astype(float)
    base = poses[rng.choice(len(poses), 800)]
    p = base[:, :3] + rng.normal(scale=0.04, size=(800, 3))
    d = base[:, 3:] + rng.normal(scale=0.3, size=(800, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    plain = cmap.score(p, d, cone)
    gapped = cmap.score(p, d, cone, max_gap_m=gap)
    assert np.all((gapped == plain) | (gapped == 0.0))
    near = np.array([np.any((np.linalg.norm(poses[:, :3] - pk, axis=1) <= gap)
                            & (poses[:, 3:] @ dk >= math.cos(math.radians(cone)) - 1e-6))
                     for pk, dk in zip(p, d, strict=True)])
    assert np.all(gapped[near & (plain > 0.0)] > 0.0)
    dropped = (plain > 0.0) & (gapped == 0.0)
    assert dropped.sum() > 0.05 * len(p) and not np.any(dropped & near)


def test_a_valid_cell_holds_a_valid_sample(arm: Robot, cmap: CapabilityMap) -> None:
    mounted = _mounted(arm, TILT_RAD)
    R = mounted.mount.rotation
    rng = np.random.default_rng(3)
    cells = rng.choice(np.flatnonzero(cmap.valid > 0), size=12, replace=False)
    Q = cmap.configurations(cmap.witness[cells])
    D = cmap.params.direction_bins
    for cell, q in zip(cmap.cells[cells], Q, strict=True):
        st = mounted.state(q)
        status, reason = pose_verdict(mounted, q, None, st.tip_position, st.probe_axis, params=IK)
        assert status == "solved", reason
        base_p, base_z = R.T @ st.tip_position, R.T @ st.probe_axis
        ijk, inside = cmap.grid.indices(base_p[None])
        assert inside[0] and cmap.grid.flat(ijk)[0] * D + cmap.bins.of(base_z[None])[0] == cell


def test_an_empty_or_invalid_cell_has_no_witness(cmap: CapabilityMap) -> None:
    assert np.all((cmap.witness >= 0) == (cmap.valid > 0))
    assert np.all(cmap.valid <= cmap.count) and cmap.count.sum() == cmap.params.samples


def test_gravity_follows_the_tilt(arm: Robot) -> None:
    """An arm held straight up carries its weight along its links; the same configurations held
    horizontal carry the largest gravity moment. The tip along base +z is up at tilt 0 and
    horizontal at 90°; along base +y it is horizontal at 0 and up at 90° (g_base = (0, -g, 0))."""
    shares = {}
    for tilt in (0.0, 90.0):
        m = CapabilityMap.build(arm, tilt_rad=math.radians(tilt), sigma_required=0.0,
                                tension_margin_n=IK.tension_margin_n, params=SMALL)
        centres, _ = m.cell_pose(m.cells)
        for axis in (1, 2):
            far = centres[:, axis] > 0.7 * arm.reach_m
            shares[tilt, axis] = m.valid[far].sum() / m.count[far].sum()
        assert m.totals["non_singular"] == m.totals["samples"]  # σ off: only tensions decide
    assert shares[0.0, 2] > shares[90.0, 2] + 0.05
    assert shares[90.0, 1] > shares[0.0, 1] + 0.2


def test_scores_zero_beyond_reach_and_for_a_direction_the_arm_cannot_point(
        arm: Robot, cmap: CapabilityMap) -> None:
    rng = np.random.default_rng(1)
    u = rng.normal(size=(500, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    assert np.all(cmap.score(1.02 * arm.reach_m * u, rng.normal(size=(500, 3)), 90.0) == 0.0)
    # At the far rim of the workspace the arm is stretched: its probe points outwards, never back.
    mounted = _mounted(arm, TILT_RAD)
    R = mounted.mount.rotation
    valid = np.flatnonzero(cmap.valid > 0)
    centres, _ = cmap.cell_pose(cmap.cells[valid])
    rim = valid[np.argsort(np.linalg.norm(centres, axis=1))[-40:]]
    states = [mounted.state(q) for q in cmap.configurations(cmap.witness[rim])]
    p = np.array([R.T @ st.tip_position for st in states])
    z = np.array([R.T @ st.probe_axis for st in states])
    assert np.all(np.linalg.norm(p, axis=1) > 0.9 * arm.reach_m)
    assert np.all(cmap.score(p, z, 0.0) > 0.0)
    assert np.all(cmap.score(p, -p, 30.0) == 0.0)


def test_one_pass_over_several_tilts_counts_each_tilt_as_its_mounted_arm_does(arm: Robot) -> None:
    """build_tilts shares the placements, the cells and J_L between tilts; each map must still
    be what the mounted arm's own batch verdict (world tips and axes rotated back, the statics
    with the mount's gravity and a world force) counts, sample for sample."""
    from tendonplan.plan.capability_build import SAMPLE_CHUNK, CellCounts, draw_configurations
    from tendonplan.plan.ik import _batch_verdict
    from tendonplan.robot.batch import BatchKinematics

    params = CapabilityParams(samples=SAMPLE_CHUNK + 1000, voxel_m=0.1, direction_bins=64)
    tilts = [0.0, math.radians(90.0), math.pi]
    maps = CapabilityMap.build_tilts(arm, tilts_rad=tilts, sigma_required=IK.sigma_required,
                                     tension_margin_n=IK.tension_margin_n, contact_force_n=20.0,
                                     params=params)
    Q = draw_configurations(np.random.default_rng(params.seed), arm.lower, arm.upper, params.samples)
    for tilt, cmap in zip(tilts, maps, strict=True):
        mounted = _mounted(arm, tilt)
        R = mounted.mount.rotation
        v = _batch_verdict(mounted, BatchKinematics(mounted), Q)
        base_p, base_z = v.tips @ R, v.axes @ R
        margin = np.array([mounted.tension_solver.solve(*balance_system(
            mounted, mounted.state(q), -20.0 * (R @ z))).margin_n for q, z in zip(Q, base_z, strict=True)])
        valid = (v.sigma_min >= IK.sigma_required) & (margin >= IK.tension_margin_n)
        ijk, _ = cmap.grid.indices(base_p)
        cells = cmap.grid.flat(ijk) * len(cmap.bins) + cmap.bins.of(base_z)
        expected = CellCounts.of_samples(cells, valid, 0)
        for name in ("cells", "count", "valid", "witness"):
            assert np.array_equal(getattr(cmap, name), getattr(expected, name)), (tilt, name)
        assert cmap.totals["valid"] == int(valid.sum()) > 0
    assert maps[0].totals["tension_feasible"] != maps[2].totals["tension_feasible"]  # gravity turned
    single = _build(arm, tilt_rad=tilts[1], params=params, contact_force_n=20.0)
    assert single.key == maps[1].key and np.array_equal(single.valid, maps[1].valid)


def test_contact_force_loads_match_the_single_pose_statics(arm: Robot) -> None:
    mounted = _mounted(arm, TILT_RAD)
    settings = ValiditySettings(TILT_RAD, 0.0, 1.0, 20.0)
    sampler = _Sampler(arm, [settings], SMALL)
    Q = mounted.random_q(40, np.random.default_rng(4))
    R = mounted.mount.rotation
    base_z = np.array([R.T @ mounted.state(q).probe_axis for q in Q])
    block = sampler._block(Q)
    assert np.allclose(block.tip_axis[:, 3:], base_z, atol=1e-12)
    batch = sampler._margins(sampler.batches[0], block)
    for q, z, margin in zip(Q, base_z, batch, strict=True):
        force_world = -20.0 * (R @ z)
        exact = mounted.tension_solver.solve(*balance_system(mounted, mounted.state(q), force_world))
        assert margin == pytest.approx(exact.margin_n, rel=1e-6, abs=1e-6)
    pushed = _build(arm, params=CapabilityParams(samples=20_000), contact_force_n=20.0)
    free = _build(arm, params=CapabilityParams(samples=20_000))
    assert pushed.totals["tension_feasible"] != free.totals["tension_feasible"]


def test_cache_round_trip_and_keys(arm: Robot, tmp_path) -> None:
    params = CapabilityParams(samples=20_000, voxel_m=0.1, direction_bins=64)
    kw = {"tilt_rad": 0.3, "sigma_required": IK.sigma_required, "tension_margin_n": 1.0,
          "params": params, "cache_dir": tmp_path}
    first = CapabilityMap.load_or_build(arm, **kw)
    assert len(list(tmp_path.glob("capability_*.npz"))) == 1
    again = CapabilityMap.load_or_build(arm, **kw)
    assert again.key == first.key and again.build_s == first.build_s  # loaded, not rebuilt
    for name in ("cells", "count", "valid", "witness"):
        assert np.array_equal(getattr(again, name), getattr(first, name))
    pose = (np.array([[0.2, 0.1, 0.6]]), np.array([[0.0, 0.0, 1.0]]))
    assert again.score(*pose, 15.0) == first.score(*pose, 15.0)
    settings = ValiditySettings(0.3, IK.sigma_required, 1.0, 0.0)
    weaker = paper_arm_robot(PaperArmParams(tension_max_n=500.0))
    assert cache_key(weaker, settings, params) != first.key
    assert cache_key(arm, dataclasses.replace(settings, tilt_rad=0.4), params) != first.key
    assert cache_key(arm, settings, dataclasses.replace(params, seed=1)) != first.key
    # The robot's own mount does not matter: the map is in the base frame.
    assert cache_key(_mounted(arm, 1.0), settings, params) == first.key
    path = next(tmp_path.glob("capability_*.npz"))
    path.write_bytes(b"not a zip")  # a broken file is rebuilt, not trusted
    rebuilt = CapabilityMap.load_or_build(arm, **kw)
    assert np.array_equal(rebuilt.valid, first.valid)


def test_panda_without_cables(panda: Robot) -> None:
    m = CapabilityMap.build(panda, tilt_rad=0.0, sigma_required=0.05, tension_margin_n=1.0,
                            params=CapabilityParams(samples=50_000))
    t = m.totals
    assert t["tension_feasible"] == t["samples"]  # no cables: no tension term
    assert 0 < t["valid"] == t["non_singular"] < t["samples"]
    q = m.configurations(m.witness[m.valid > 0][:5])
    st = [panda.state(x) for x in q]
    p = np.array([s.tip_position for s in st])
    d = np.array([s.probe_axis for s in st])
    assert np.all(m.score(p, d, 5.0) > 0.0)
    summary = m.to_json()
    assert summary["valid"] == t["valid"] and summary["cells"] == len(m.cells)


@pytest.mark.parametrize(("change", "key"), [
    ({"voxel_m": 0.0}, "voxel_m"),
    ({"voxel_m": 5.0}, "voxel_m"),
    ({"direction_bins": 2}, "direction_bins"),
    ({"samples": 0}, "samples"),
    ({"samples": 10**9}, "samples"),  # more memory than there is
    ({"seed": -1}, "seed"),
])
def test_bad_params_name_the_key(change: dict, key: str) -> None:
    with pytest.raises(ParamError, match=f"^{key} "):
        CapabilityParams(**change)


def test_bad_build_and_score_input(arm: Robot, cmap: CapabilityMap) -> None:
    with pytest.raises(UserInputError, match="tilt_rad"):
        _build(arm, tilt_rad=math.nan)
    with pytest.raises(UserInputError, match="contact_force_n"):
        _build(arm, contact_force_n=-1.0)
    with pytest.raises(UserInputError, match=r"\(N, 3\)"):
        cmap.score(np.zeros((2, 3)), np.ones((3, 3)), 15.0)
    with pytest.raises(UserInputError, match="zero vector"):
        cmap.score(np.zeros((2, 3)), np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]), 15.0)
    with pytest.raises(UserInputError, match="acceptance_deg"):
        cmap.score(np.zeros(3), np.ones(3), -1.0)


def test_a_valid_sample_drawn_again_is_valid_where_the_map_keeps_it(arm: Robot, cmap: CapabilityMap,
                                                                      tmp_path) -> None:
    """The map keeps each valid sample's index in the draw: its configuration, drawn again (also
    after a save and a load), puts the probe at the stored tip and axis (base frame), and the IK's
    independent re-check (FK, σmin, the exact statics under the tilt's gravity) calls it valid."""
    loaded = CapabilityMap.load(cmap.save(tmp_path / "map.npz"))
    assert loaded is not None and np.array_equal(loaded.samples.index, cmap.samples.index)
    rows = np.random.default_rng(3).choice(len(cmap.samples), 40, replace=False)
    mounted = _mounted(arm, TILT_RAD)
    R = mounted.mount.rotation
    for q, pose in zip(loaded.samples.configurations(rows), cmap.valid_poses[rows].astype(float),
                       strict=True):
        state = mounted.state(q)
        np.testing.assert_allclose(R.T @ state.tip_position, pose[:3], atol=2e-6)  # float32 storage
        np.testing.assert_allclose(R.T @ state.probe_axis, pose[3:], atol=2e-6)
        world_p, world_d = R @ pose[:3], R @ pose[3:]
        assert pose_verdict(mounted, q, None, world_p, world_d, params=IK)[0] == "solved"


def test_near_lists_the_samples_within_the_gap_and_the_cone_nearest_first(cmap: CapabilityMap) -> None:
    """ValidSamples.near against a brute-force search over every valid sample; near_many against
    near."""
    gap, cone = 0.06, 15.0
    rng = np.random.default_rng(5)
    poses = cmap.valid_poses.astype(float)
    found = 0
    queries = []
    for base in poses[rng.choice(len(poses), 25)]:
        p = base[:3] + rng.normal(scale=0.03, size=3)
        d = base[3:] + rng.normal(scale=0.2, size=3)
        d /= np.linalg.norm(d)
        rows = cmap.samples.near(p, d, cone, gap)
        dist = np.linalg.norm(poses[:, :3] - p, axis=1)
        brute = np.flatnonzero((dist <= gap) & (poses[:, 3:] @ d >= math.cos(math.radians(cone))))
        assert np.array_equal(np.sort(rows), brute)
        assert np.all(np.diff(dist[rows]) >= 0.0)
        found += len(rows)
        queries.append((p, d, rows))
    assert found > 25  # the search is not vacuous
    # near_many: one query for all of them gives each one's rows, in order, cut at `limit`
    P, D = np.array([q[0] for q in queries]), np.array([q[1] for q in queries])
    for limit in (None, 3):
        many = cmap.samples.near_many(P, D, cone, gap, limit)
        assert [r.tolist() for r in many] == [rows[:limit].tolist() for _, _, rows in queries]
    assert cmap.samples.near_many(np.zeros((0, 3)), np.zeros((0, 3)), cone, gap) == []
