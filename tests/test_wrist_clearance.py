"""The wrist-clearance prefilter: the bound it rests on, its distances, that it never rejects a
viewpoint a valid configuration reaches, that it does reject, and what it buys the stops stage."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest
import trimesh
from test_stops import SMALL_PRESET

from tendonplan.plan.carrier import candidate_stops
from tendonplan.plan.ik import IKSolver
from tendonplan.plan.stop_plan import capability_maps, plan_stops
from tendonplan.plan.stops import StopSelector, ViewpointStatus, score_pairs, solve_viewpoint
from tendonplan.plan.stops_reasons import WRIST_BLOCKED
from tendonplan.plan.targets import scene_viewpoints
from tendonplan.plan.wrist_clearance import (
    TipBody,
    WristStatus,
    _Cells,
    _cylinder_segment_distance,
    _frames,
    _rotations,
    check_viewpoints,
    wrist_clearance,
)
from tendonplan.presets import load_preset
from tendonplan.robot import PaperArmParams, paper_arm_robot
from tendonplan.scene import CarrierPose, CollisionWorld, build_scene, load_scene

BENT = PaperArmParams(probe_bend_deg=60.0)
WALL_CABLE = "L1-A"  # bottom tier, the phase nearest the wall (0.2 m off it), a post and bracket
# at every metre: the jacket's wall side and the sides facing the next phase are the hard ones
RACK_CABLES = ("L3-C", "L2-C")  # the small preset's cables: top and middle tier, corridor side


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory):
    return load_scene(build_scene("rect", length_m=4.0).write(tmp_path_factory.mktemp("rect4")))


@pytest.fixture(scope="module")
def preset(tmp_path_factory: pytest.TempPathFactory):
    path = tmp_path_factory.mktemp("preset") / "small.toml"
    path.write_text(SMALL_PRESET)
    return load_preset(path)


@pytest.fixture(scope="module")
def maps_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("maps")


# --- the model and the bound ----------------------------------------------------------------


def test_the_tip_body_is_read_from_the_model(panda) -> None:
    """Rod length, bend and the platform disc come from the URDF's fixed placements: the paper
    arm's probe rod (50 mm, r 8 mm) ends at the platform (r 60 mm, 10 mm thick) 50 mm behind the
    tip, turned by the bend; a Panda's hand is meshes and boxes, so nothing is read."""
    p = PaperArmParams()
    for params, symmetric in ((p, True), (BENT, False)):
        body = TipBody.of_robot(paper_arm_robot(params))
        by_link = {s.link: s for s in body.shapes if s.name.endswith("_0")}
        rod, disc = by_link["probe_tip"], by_link["wrist_moving"]
        assert rod.probe and not disc.probe
        assert 2 * rod.half_length_m == pytest.approx(p.probe_length_m)
        assert rod.radius_m == pytest.approx(p.geometry.probe_radius_m)
        np.testing.assert_allclose(rod.axis, [0, 0, 1], atol=1e-12)
        assert disc.radius_m == pytest.approx(p.geometry.platform_radius_m)
        assert 2 * disc.half_length_m == pytest.approx(p.geometry.platform_thickness_m)
        np.testing.assert_allclose(disc.centre, [0, 0, -p.probe_length_m], atol=1e-12)
        tilt = math.degrees(math.acos(abs(disc.axis[2])))
        assert tilt == pytest.approx(params.probe_bend_deg, abs=1e-9)
        assert body.symmetric is symmetric
    none = TipBody.of_robot(panda)
    assert none.shapes == ()
    assert "nothing to test" in none.describe()


def test_the_cells_hold_every_rotation_within_their_bound(rng: np.random.Generator) -> None:
    """The proof's inequality, checked: every rotation of a cell is within D = Δα + ω + Δψ of the
    cell centre's, and every point of the bent probe's shapes moves by at most its slack."""
    cells = _Cells(np.zeros(400, dtype=int), np.column_stack([rng.uniform(0, 0.2, 400),
                                                              rng.uniform(0, 2 * math.pi, 400),
                                                              rng.uniform(0, 2 * math.pi, 400)]),
                   rng.uniform(0.0, 1.0, (400, 3)) * [0.1, 1.0, 1.0])
    parts = cells.contributions()
    F = _frames(rng.normal(size=(1, 3)))[np.zeros(400, dtype=int)]
    centre = _rotations(F, cells.centres())
    body = TipBody.of_robot(paper_arm_robot(BENT))
    worst = 0.0
    for _ in range(20):
        inside = cells.lo + rng.uniform(0, 1, (400, 3)) * cells.width
        R = _rotations(F, inside)
        rel = np.einsum("nji,njk->nik", centre, R)
        angle = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))
        assert (angle <= parts.sum(axis=1) + 1e-9).all()
        worst = max(worst, float((angle / parts.sum(axis=1)).max()))
        for s in body.shapes:  # the shape's farthest points: its rims
            u = np.cross(s.axis, [1.0, 0, 0])
            u /= np.linalg.norm(u)
            rim = np.array([s.centre + z * s.half_length_m * s.axis + s.radius_m * (
                math.cos(t) * u + math.sin(t) * np.cross(s.axis, u)) for z in (-1, 1)
                for t in np.linspace(0, 2 * math.pi, 16)])
            moved = np.linalg.norm(np.einsum("nij,kj->nki", R - centre, rim), axis=2).max(axis=1)
            slack = (2 * s.reach_m * np.sin(0.5 * (parts[:, 0] + parts[:, 1]))
                     + 2 * s.axis_reach_m * np.sin(0.5 * parts[:, 2]))
            assert (moved <= slack + 1e-12).all()
    assert worst > 0.5  # the bound is not loose by orders of magnitude


def test_the_segment_distance_is_coal_s_from_above(rng: np.random.Generator) -> None:
    """Cylinder to capsule by golden section along the capsule's axis: never below coal's
    distance, and within 0.1 mm of it."""
    body = TipBody.of_robot(paper_arm_robot(BENT))
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    req.gjk_tolerance = 1e-12  # coal's default (1e-6) lets GJK stop a micrometre long
    for s in body.shapes:
        centre = rng.normal(scale=0.1, size=(200, 3))
        axis = rng.normal(size=(200, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        a = centre + rng.normal(scale=0.2, size=(200, 3))
        b = a + rng.normal(scale=0.3, size=(200, 3))
        ours = _cylinder_segment_distance(s, centre, axis, a, b, 40) - 0.06
        for i in range(200):
            frame = _frames(axis[i][None])[0]
            seg = _frames((b[i] - a[i])[None])[0]
            res.clear()
            theirs = coal.distance(s.geometry, coal.Transform3s(frame, centre[i]),
                                   coal.Capsule(0.06, float(np.linalg.norm(b[i] - a[i]))),
                                   coal.Transform3s(seg, 0.5 * (a[i] + b[i])), req, res)
            if theirs > 0:
                assert theirs - 1e-6 <= ours[i] <= theirs + 1e-4


# --- conservative: what a valid configuration reaches passes ---------------------------------

STOPS = (CarrierPose(2.0, 0.25, 0.0, 1.0, 0.0), CarrierPose(1.5, -0.25, math.pi, 0.7, math.pi / 2),
         CarrierPose(2.5, 0.0, 0.0, 0.7, -math.pi / 2), CarrierPose(3.0, 0.25, 0.0, 1.0, math.pi / 4))


def _tilted(z: np.ndarray, angle: float, rng: np.random.Generator) -> np.ndarray:
    """z turned by `angle` about a random axis across it."""
    w = np.cross(z, rng.normal(size=3))
    return pin.exp3(angle * w / np.linalg.norm(w)) @ z


@pytest.mark.parametrize("cone", [15.0, 3.0], ids=["15deg", "3deg"])
@pytest.mark.parametrize("params", [PaperArmParams(), BENT], ids=["straight", "bent60"])
def test_a_valid_configuration_s_own_viewpoint_always_passes(scene, preset, params, cone,
                                                             rng: np.random.Generator) -> None:
    """Random configurations at four stops that the collision world calls free: the viewpoint of
    their own tip pose passes, and so does one whose approach is turned from the probe axis by up
    to the whole cone and whose position is off the tip by up to the IK's tolerance (the pose is
    then inside the cone, not at a sample). Many of them are close to a cable or the racks."""
    _own_viewpoints_pass(paper_arm_robot(params), scene, preset, cone, rng)


def test_a_scan_s_octree_is_read_as_the_world_reads_it(scene, preset, rng: np.random.Generator) -> None:
    """The same with the structure as 2 cm voxels (an OcTree, as a point-cloud scene gives it):
    free configurations' viewpoints pass, and the wall cable is rejected about as often."""
    points = trimesh.sample.sample_surface(scene.mesh, 300_000, seed=9)[0]
    voxels = (np.unique(np.floor(points / 0.02), axis=0) + 0.5) * 0.02
    scan = dataclasses.replace(scene, kind="cloud", mesh=None, voxels=voxels, voxel_m=0.02)
    robot = paper_arm_robot()
    _own_viewpoints_pass(robot, scan, preset, 15.0, rng, per_stop=1000)
    vps = scene_viewpoints([c for c in scene.cables if c.id == WALL_CABLE])
    mesh, cloud = (np.mean(~check_viewpoints(robot, sc, vps, preset).passed) for sc in (scene, scan))
    measured = f"{WALL_CABLE} rejected: mesh {mesh:.1%}, voxels {cloud:.1%}"
    print(measured)
    assert abs(cloud - mesh) < 0.1, measured


def _own_viewpoints_pass(robot, scene, preset, cone: float, rng: np.random.Generator,
                         per_stop: int = 3000) -> None:
    tol = preset.ik.position_tol_m
    c = preset.clearance
    closer = dataclasses.replace(c, clearance_m=c.clearance_m + 0.02,
                                 probe_standoff_m=c.probe_standoff_m + 0.02)
    own, turned, near = [], [], 0
    for pose in STOPS:
        arm, world = CollisionWorld.on_carrier(robot, scene, pose, params=c)
        _, inflated = CollisionWorld.on_carrier(robot, scene, pose, params=closer)
        Q = robot.random_q(per_stop, rng)
        free = Q[~world.collides_many(Q)]
        near += int(inflated.collides_many(free).sum())  # within 2 cm of a limit somewhere
        for q in free:
            st = arm.state(q, jacobians=False)
            p, z = st.tip_position, st.probe_axis
            own.append((p, z))
            offset = rng.normal(size=3)
            turned.append((p + 0.999 * tol * offset / np.linalg.norm(offset),
                           _tilted(z, rng.uniform(0.5, 0.9999) * math.radians(cone), rng)))
    print(f"{near} of {len(own)} free configurations within 2 cm of a limit")
    assert near >= per_stop / 10, f"only {near} of {len(own)} free configurations come within 2 cm of a limit"
    for cases in (own, turned):
        P, D = np.array([c[0] for c in cases]), np.array([c[1] for c in cases])
        res = wrist_clearance(robot, scene, P, D, cone_deg=cone, clearance=preset.clearance,
                              position_tol_m=tol)
        blocked = [i for i, v in enumerate(res.verdicts) if not v.passed]
        assert not blocked, res.verdicts[blocked[0]].reason(cone)
    first = 1 if TipBody.of_robot(robot).symmetric else 8
    assert sum(v.samples > first for v in res.verdicts) > 0  # some passed only by the search


def _capsule(a: np.ndarray, b: np.ndarray, r: float) -> tuple[coal.Capsule, coal.Transform3s, np.ndarray]:
    """A cable segment as a coal capsule, its placement and its middle."""
    mid = 0.5 * (a + b)
    place = coal.Transform3s(_frames((b - a)[None])[0], mid)  # a capsule runs along its own z
    return coal.Capsule(r, float(np.linalg.norm(b - a))), place, mid


@pytest.mark.parametrize(("params", "cable"), [(PaperArmParams(), WALL_CABLE), (BENT, "L3-C")],
                         ids=["straight", "bent60"])
def test_no_random_tip_pose_clears_a_rejected_viewpoint(scene, preset, params, cable,
                                                        rng: np.random.Generator) -> None:
    """An oracle of coal's own: at rejected viewpoints, random tip poses in the cone (any roll,
    the tip anywhere within the IK's tolerance) against the cables as coal capsules and the
    scene's mesh: in none of them do all the shapes fixed to the tip keep their gaps."""
    robot = paper_arm_robot(params)
    vps = scene_viewpoints([c for c in scene.cables if c.id == cable])
    res = check_viewpoints(robot, scene, vps, preset)
    rejected = [vp for vp, v in zip(vps, res.verdicts, strict=True) if not v.passed]
    rejected = [rejected[i] for i in np.linspace(0, len(rejected) - 1, 12).astype(int)]
    body = TipBody.of_robot(robot)
    c = preset.clearance
    capsules = [_capsule(a, b, r) for cab in scene.cables for xyz, r in cab.tubes()
                for a, b in itertools.pairwise(xyz)]
    mesh = coal.BVHModelOBBRSS()
    mesh.beginModel(len(scene.mesh.faces), len(scene.mesh.vertices))
    mesh.addVertices(np.asarray(scene.mesh.vertices, dtype=float))
    mesh.addTriangles(np.asarray(scene.mesh.faces, dtype=np.int64))
    mesh.endModel()
    req, out = coal.DistanceRequest(), coal.DistanceResult()
    cone = math.radians(res.cone_deg)
    for vp in rejected:
        near = [(cap, tf) for cap, tf, mid in capsules if np.linalg.norm(mid - vp.position) < 2.5]
        F = _frames(vp.approach[None])[0]
        for _ in range(150):
            alpha = math.acos(1 - rng.uniform() * (1 - math.cos(cone)))
            R = _rotations(F[None], np.array([[alpha, rng.uniform(0, 2 * math.pi),
                                               rng.uniform(0, 2 * math.pi)]]))[0]
            offset = rng.normal(size=3)
            p = vp.position + rng.uniform() * preset.ik.position_tol_m * offset / np.linalg.norm(offset)
            margins = []
            for sh in body.shapes:
                place = coal.Transform3s(R @ sh.tip_T_shape.rotation, p + R @ sh.tip_T_shape.translation)
                need = max(c.probe_standoff_m - c.probe_tolerance_m, 0.0) if sh.probe else c.clearance_m
                for geom, tf in near:
                    out.clear()
                    margins.append(coal.distance(sh.geometry, place, geom, tf, req, out) - need)
                out.clear()
                margins.append(coal.distance(sh.geometry, place, mesh, coal.Transform3s(), req, out)
                               - c.clearance_m)
            assert min(margins) < 0.0, f"{vp.id}: a pose keeps every gap"


def _likely(robot, scene, preset, cables, maps_dir):
    """The stops stage's likely pairs for these cables: viewpoints, candidates and pairs."""
    vps = scene_viewpoints(cables)
    candidates = candidate_stops(scene, preset.carrier)
    maps = capability_maps(robot, preset, cache_dir=maps_dir)
    pairs = score_pairs(vps, candidates, maps, robot.reach_m, preset.probe.acceptance_deg,
                        preset.stops.min_score, max_gap_m=preset.stops.max_sample_gap_m)
    return vps, candidates, pairs


def test_the_ik_never_solves_a_rejected_viewpoint(scene, preset, maps_dir) -> None:
    """Thirty viewpoints of two rack cables that the filter rejects and some stop's map calls
    likely: the scene IK at their two best-scoring candidate stops solves none of them."""
    robot = paper_arm_robot()
    cables = [c for c in scene.cables if c.id in RACK_CABLES]
    vps, candidates, pairs = _likely(robot, scene, preset, cables, maps_dir)
    likely = sorted({int(v) for vs in pairs.vps for v in vs})
    test = check_viewpoints(robot, scene, [vps[v] for v in likely], preset)
    rejected = [v for v, verdict in zip(likely, test.verdicts, strict=True) if not verdict.passed]
    assert len(rejected) >= 30, f"{len(rejected)} of {len(likely)} likely viewpoints rejected"
    sample = [rejected[i] for i in np.linspace(0, len(rejected) - 1, 30).astype(int)]
    best: dict[int, list[tuple[float, int]]] = {}
    for c, (vs, ss) in enumerate(zip(pairs.vps, pairs.scores, strict=True)):
        for v, s in zip(vs, ss, strict=True):
            best.setdefault(int(v), []).append((-float(s), c))
    arm, world = CollisionWorld.on_carrier(robot, scene, candidates[0], params=preset.clearance)
    ik = IKSolver(arm, preset.ik, collision=world)
    statuses = []
    for v in sample:
        for _, c in sorted(best[v])[:2]:
            ik.set_base(candidates[c])
            res = solve_viewpoint(ik, vps[v], preset.probe.contact_force_n, preset.probe.acceptance_deg)
            why = test.verdicts[likely.index(v)]
            assert not res.solved, f"{vps[v].id} solved from {candidates[c]}: {why}"
            statuses.append(res.status)
    assert len(statuses) >= 30


# --- it does reject ---------------------------------------------------------------------------


@pytest.mark.parametrize(("params", "at_least"), [(PaperArmParams(), 0.6), (BENT, 0.9)],
                         ids=["straight", "bent60"])
def test_it_rejects_a_share_of_a_wall_cable_s_viewpoints(scene, preset, params, at_least) -> None:
    """Beside the wall and the neighbouring phase most of the jacket is out of the wrist's reach:
    measured 78 % of L1-A with the straight probe (its wall side, and the sides facing L1-B), and
    all of it with the 50 mm probe bent by 60° (its platform, turned towards the jacket, comes
    within 36 mm of it whatever the axis and roll)."""
    robot = paper_arm_robot(params)
    vps = scene_viewpoints([c for c in scene.cables if c.id == WALL_CABLE])
    res = check_viewpoints(robot, scene, vps, preset)
    share = float(np.mean(~res.passed))
    ms = 1e3 * res.seconds / len(vps)
    measured = f"{WALL_CABLE}: {share:.1%} of {len(vps)} viewpoints rejected ({ms:.2f} ms each)"
    assert share >= at_least, measured
    blocked = [v for v in res.verdicts if v.status is WristStatus.BLOCKED]
    assert all(v.best_distance_m < v.required_m for v in blocked)
    assert all(v.obstacle == "structure" or v.obstacle.startswith("cable ") for v in blocked)
    wall_side = [v for vp, v in zip(vps, res.verdicts, strict=True) if vp.sector == 4]  # faces +y
    assert not any(v.passed for v in wall_side), "the wall side of the wall phase"
    print(f"{params.probe_bend_deg:g}° bend: {measured}")


def test_a_robot_it_cannot_read_passes_everything(panda, scene, preset) -> None:
    vps = scene_viewpoints([c for c in scene.cables if c.id == WALL_CABLE])
    res = check_viewpoints(panda, scene, vps, preset)
    assert res.passed.all() and {v.status for v in res.verdicts} == {WristStatus.UNCHECKED}


# --- what it buys the stops stage -------------------------------------------------------------


def test_the_switch_spends_the_ik_budget_on_reachable_viewpoints(scene, preset, maps_dir,
                                                                 monkeypatch) -> None:
    """The small case of tests/test_stops.py (L3-C, 80 IK calls): with the prefilter the same
    budget reaches at least the coverage without it, and no IK call goes to a viewpoint the
    filter rejects (without it, measured 37 of 86); those viewpoints carry its reason."""
    robot = paper_arm_robot()
    cables = [c for c in scene.cables if c.id == "L3-C"]
    vps = scene_viewpoints(cables)
    hopeless = {v for v, verdict in enumerate(check_viewpoints(robot, scene, vps, preset).verdicts)
                if not verdict.passed}
    calls: list[int] = []
    store = StopSelector.store

    def counted(self, c, v, res, axis=None):
        calls.append(v)
        return store(self, c, v, res, axis)

    monkeypatch.setattr(StopSelector, "store", counted)
    runs = {}
    for on in (False, True):
        calls.clear()
        params = dataclasses.replace(preset.stops, wrist_prefilter=on)
        plan = plan_stops(robot, scene, preset, cables=cables, params=params, capability=preset.capability,
                          cache_dir=maps_dir)
        runs[on] = (plan, len(calls), sum(v in hopeless for v in calls))
    (off, off_calls, off_hopeless), (on, on_calls, on_hopeless) = runs[False], runs[True]
    numbers = (f"coverage {off.coverage.total:.2%} -> {on.coverage.total:.2%}, IK calls on rejected "
               f"viewpoints {off_hopeless}/{off_calls} -> {on_hopeless}/{on_calls}")
    assert on.counts["ik_calls_selection"] == off.counts["ik_calls_selection"] == preset.stops.max_ik_calls
    assert on.coverage.total >= off.coverage.total, numbers
    assert on_hopeless == 0 < off_hopeless, numbers
    assert on.counts["wrist_rejected"] > 0 and "wrist_rejected" not in off.counts
    index = {vp.id: v for v, vp in enumerate(vps)}
    for plan in (off, on):  # and without the filter the IK reached none of them either
        assert not any(index[o.viewpoint.id] in hopeless for o in plan.outcomes
                       if o.status is ViewpointStatus.REACHED)
    rejected = [o for o in on.outcomes if o.category == WRIST_BLOCKED]
    assert 0 < len(rejected) <= on.counts["wrist_rejected"]
    for o in rejected:
        assert o.status is ViewpointStatus.COLLISION and index[o.viewpoint.id] in hopeless
        assert "mm needed" in o.reason and ("from cable " in o.reason or "from structure" in o.reason)
    print(numbers)
