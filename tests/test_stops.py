"""The stops stage: candidate stops, the cover's weights, a small plan re-checked independently,
the selection's pruning, the CLI and its bad input."""

from __future__ import annotations

import dataclasses
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from test_bad_input import _run

from tendonplan.cli import main
from tendonplan.config import ParamError
from tendonplan.errors import UserInputError
from tendonplan.plan.carrier import CarrierParams, candidate_stops, check_tilt, mast_heights
from tendonplan.plan.coverage import GridParams, coverage
from tendonplan.plan.ik import pose_verdict
from tendonplan.plan.motion import MotionPlanner
from tendonplan.plan.reasons_check import PROOFS
from tendonplan.plan.stop_plan import plan_stops
from tendonplan.plan.stops import CoverGrid, StopsParams, ViewpointStatus
from tendonplan.plan.targets import scene_viewpoints
from tendonplan.presets import load_preset
from tendonplan.robot import paper_arm_robot
from tendonplan.scene import CarrierPose, CollisionWorld, build_scene, load_scene
from tendonplan.scene.scene import write_scan_scene

CABLE = "L3-C"  # the right rack's top-tier inner cable: the demo's, reachable from upright stops
# A small, fast search: 2 m of corridor at 1 m steps, two mast heights, two tilts, 2 yaws; small
# maps (3e5 samples: see benchmarks/capability.py for what that costs in recall).
SMALL_PRESET = """
[carrier]
mast_min_m = 0.7
mast_max_m = 1.0
mast_steps = 2
tilts_deg = [0.0, 90.0]
yaw_step_deg = 180.0
stop_step_m = 1.0
lateral_steps = 1

[capability]
samples = 300000

[stops]
max_ik_calls = 80
max_diagnoses = 6
diagnose_stops = 1
"""


@pytest.fixture(scope="module")
def scene_toml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_scene("rect", length_m=4.0).write(tmp_path_factory.mktemp("rect4"))


@pytest.fixture(scope="module")
def small_preset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("preset") / "small.toml"
    path.write_text(SMALL_PRESET)
    return path


def test_candidates_sample_the_corridor_the_mast_yaws_and_tilts(scene_toml: Path) -> None:
    scene = load_scene(scene_toml)
    params = CarrierParams(mast_steps=3, yaw_step_deg=90.0, stop_step_m=0.5, lateral_steps=3)
    poses = candidate_stops(scene, params)
    stations = math.ceil(scene.corridor.length_m / 0.5) + 1
    assert len(poses) == stations * 3 * 3 * 4 * len(params.tilts_deg)
    for p in poses:
        assert scene.corridor.pose_violation(p.x, p.y, p.z) is None
    assert {round(p.z, 9) for p in poses} == {0.4, 0.7, 1.0}
    assert {round(math.degrees(p.tilt)) for p in poses} == {0, 45, -45, 90, -90, 180}
    assert {round(math.degrees(p.yaw)) % 360 for p in poses} == {0, 90, 180, 270}
    ys = sorted({round(p.y, 9) for p in poses})
    assert ys[0] == pytest.approx(-scene.corridor.half_width_m) and ys[-1] == pytest.approx(
        scene.corridor.half_width_m)


def test_a_carrier_that_does_not_fit_is_refused(scene_toml: Path) -> None:
    scene = load_scene(scene_toml)
    with pytest.raises(UserInputError, match=r"the carrier does not fit: its mast range 1\.5\.\.2 m"):
        mast_heights(scene, CarrierParams(mast_min_m=1.5, mast_max_m=2.0))
    with pytest.raises(UserInputError, match=r"corridor half width 0\.25 m is less than the margin 0\.3 m"):
        candidate_stops(scene, CarrierParams(corridor_margin_m=0.3))


def test_a_tilt_outside_the_allowed_set_is_refused() -> None:
    params = CarrierParams()
    check_tilt(CarrierPose(0, 0, 0, 0.5, math.radians(-45.0)), params)
    check_tilt(CarrierPose(0, 0, 0, 0.5, math.radians(-180.0)), params)  # the same as 180°
    allowed = r"allows \(0, 45, -45, 90, -90, 180\)"
    with pytest.raises(ParamError, match=r"--base tilt 30° is not one .* " + allowed):
        check_tilt(CarrierPose(0, 0, 0, 0.5, math.radians(30.0)), params)


def test_the_weights_share_out_the_area_the_footprints_cover(scene_toml: Path) -> None:
    """Σ w_v is the area of the union of the nominal footprints, cell for cell (each covered
    cell's area divided among the footprints holding it)."""
    scene = load_scene(scene_toml)
    cables = [c for c in scene.cables if c.id == CABLE]
    vps = scene_viewpoints(cables)
    cover = CoverGrid(cables, vps, GridParams(0.01, 5.0))
    union = np.zeros(cover.area.size, dtype=bool)
    for cells in cover.nominal:
        union[cells] = True
    assert cover.weight.sum() == pytest.approx(cover.area[union].sum(), rel=1e-12)
    # and the footprints cover what the coverage module says all of them cover
    full = coverage(cables, vps, {vp.id for vp in vps}, grid=GridParams(0.01, 5.0))
    offset = cover.offset[CABLE]
    grid = cover.grids[CABLE]
    assert np.array_equal(union[offset: offset + grid.s.size * grid.phi.size].reshape(grid.shape),
                          full.cables[CABLE].covered)


@pytest.fixture(scope="module")
def maps_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("maps")


@pytest.fixture(scope="module")
def small_plan(scene_toml: Path, small_preset: Path, maps_dir: Path):
    scene = load_scene(scene_toml)
    cables = [c for c in scene.cables if c.id == CABLE]
    preset = load_preset(small_preset)
    return scene, preset, plan_stops(paper_arm_robot(), scene, preset, cables=cables,
                                     params=preset.stops, capability=preset.capability, cache_dir=maps_dir)


def test_the_sample_gap_reaches_the_pairs_the_stage_tries(scene_toml: Path, small_preset: Path,
                                                          maps_dir: Path) -> None:
    """[stops] max_sample_gap_m is what the stage passes to the maps: with it the likely pairs
    are fewer than without (no IK is run either way: a budget of 0)."""
    scene = load_scene(scene_toml)
    cables = [c for c in scene.cables if c.id == CABLE]
    preset = load_preset(small_preset)
    likely = []
    for gap in (0.0, preset.stops.max_sample_gap_m):
        params = dataclasses.replace(preset.stops, max_ik_calls=0, max_diagnoses=0, max_sample_gap_m=gap)
        plan = plan_stops(paper_arm_robot(), scene, preset, cables=cables, params=params,
                          capability=preset.capability, cache_dir=maps_dir)
        likely.append(plan.counts["pairs_likely"])
    assert 0 < likely[1] < likely[0]


def test_every_reached_viewpoint_holds_under_an_independent_check(small_plan) -> None:
    """Each reached viewpoint's q, at its stop's pose: the IK's re-check (FK, σ, statics with the
    probe force, the acceptance cone) and a collision world built afresh at that pose agree."""
    scene, preset, plan = small_plan
    poses = {s.id: s.pose for s in plan.stops}
    reached = [o for o in plan.outcomes if o.status is ViewpointStatus.REACHED]
    assert reached and plan.coverage.total > 0.0
    base = paper_arm_robot()
    for o in reached:
        pose = poses[o.stop]
        arm, world = CollisionWorld.on_carrier(base, scene, pose, params=preset.clearance)
        vp = o.viewpoint
        force = -preset.probe.contact_force_n * vp.approach
        assert pose_verdict(arm, o.q, None, vp.position, vp.approach, force, preset.ik,
                            acceptance_deg=preset.probe.acceptance_deg) == ("solved", "")
        assert not world.collides(o.q)
        np.testing.assert_allclose(arm.state(o.q).probe_axis, o.probe_axis, atol=1e-12)


def _stops_across_barriers(scene, preset, plan) -> int:
    """How many of the plan's stops hold answers on both sides of a barrier of the motion planner
    their route gets (built afresh at each stop; its barriers do not depend on the scene)."""
    mixed = 0
    for stop in plan.stops:
        barriers = MotionPlanner(paper_arm_robot().with_mount(stop.pose.se3()), None, preset.plan).barriers
        assert [b.name for b in barriers] == ["alpha", "alpha"]  # the elbow at ±90° (arm-model.md)
        sides = {tuple(bool(o.q[b.index] > b.middle) for b in barriers)
                 for o in plan.outcomes if o.stop == stop.id}
        mixed += len(sides) > 1
    return mixed


def test_each_stop_keeps_its_answers_on_one_side_of_its_routes_barriers(small_plan, maps_dir: Path) -> None:
    """[stops] one_barrier_side: no stop's answers lie on both sides of the elbow barrier, which
    no route crosses; without it, 6 of 18 stops of the same job did (22.07 % claimed, against
    21.91 % from 21 stops with it)."""
    scene, preset, plan = small_plan
    assert plan.stops and _stops_across_barriers(scene, preset, plan) == 0
    params = dataclasses.replace(preset.stops, one_barrier_side=False)
    free = plan_stops(paper_arm_robot(), scene, preset, cables=[c for c in scene.cables if c.id == CABLE],
                      params=params, capability=preset.capability, cache_dir=maps_dir)
    assert _stops_across_barriers(scene, preset, free) > 0


def test_a_confirmation_answers_only_inside_its_stops_side(small_plan) -> None:
    """`confirm_candidate` with a task's box on the other side of the elbow barrier from a reached
    viewpoint's own answer: whatever it answers lies in the box (not the answer it had)."""
    from tendonplan.plan.barriers import side_box
    from tendonplan.plan.ik import IKSolver
    from tendonplan.plan.motion import scene_free_barriers
    from tendonplan.plan.stops_confirm import ConfirmTask, confirm_candidate, in_box

    scene, preset, plan = small_plan
    vps = [o.viewpoint for o in plan.outcomes]
    cover = CoverGrid([c for c in scene.cables if c.id == CABLE], vps, GridParams(0.01, 5.0))
    reached = next(o for o in plan.outcomes if o.status is ViewpointStatus.REACHED)
    pose = next(s.pose for s in plan.stops if s.id == reached.stop)
    arm, world = CollisionWorld.on_carrier(paper_arm_robot(), scene, pose, params=preset.clearance,
                                           whole_scene=True)
    barriers = scene_free_barriers(arm, preset.plan)
    across, i = reached.q.copy(), barriers[0].index  # the elbow: straight, or past +90°
    across[i] = 1.8 if across[i] < barriers[1].middle else 0.0
    box = side_box(barriers, across, arm.lower, arm.upper)
    assert not in_box(box, reached.q)
    v = vps.index(reached.viewpoint)
    task = ConfirmTask(0, pose, [v], None, np.packbits(np.zeros(cover.area.size, bool)), cover.area.size, 1,
                       (), tuple(barriers), box)
    (_, res, _), = confirm_candidate(IKSolver(arm, preset.ik, collision=world), vps, cover, task,
                                     preset.probe.contact_force_n, preset.probe.acceptance_deg)
    assert res.q is not None and in_box(box, res.q)


def test_a_viewpoint_reached_only_across_a_stops_barrier_says_so(scene_toml: Path,
                                                                 small_preset: Path) -> None:
    """The reasons (plan/stops_reasons.py): an unreached viewpoint that a candidate stop reaches
    only on the other side of the elbow barrier from that stop's first answer is labelled so, not
    "reachable, no chosen stop"; on the same side, or without the barriers, it is the latter."""
    from tendonplan.plan.barriers import side_box
    from tendonplan.plan.ik import IKResult, IKSolver
    from tendonplan.plan.motion import scene_free_barriers
    from tendonplan.plan.stops import StopSelector, ViewpointOutcome
    from tendonplan.plan.stops_pairs import LikelyPairs
    from tendonplan.plan.stops_reasons import ACROSS_BARRIER, UNASSIGNED, _from_ik

    scene, preset = load_scene(scene_toml), load_preset(small_preset)
    cables = [c for c in scene.cables if c.id == CABLE]
    vps = scene_viewpoints(cables)[:2]
    pose = CarrierPose(1.0, 0.0, 0.0, 0.8, 0.0)
    arm = paper_arm_robot().with_mount(pose.se3())
    barriers = scene_free_barriers(arm, preset.plan)
    assert [round(math.degrees(b.middle)) for b in barriers] == [-90, 90]
    pairs = LikelyPairs([np.array([0, 1])], [np.array([0.5, 0.5])], np.ones(2, int), np.full(2, 0.5), 2)
    cover = CoverGrid(cables, vps, GridParams(0.01, 5.0))
    ik = IKSolver(arm, preset.ik)
    first = np.zeros(7)  # the stop's first answer: the elbow straight, between the barriers
    # (the other answer's α, barriers, whether the selection gave the stop its side, the label);
    # answers the reasons' own diagnoses found give a candidate no side
    cases = ((1.8, {0.0: barriers}, True, ACROSS_BARRIER), (0.6, {0.0: barriers}, True, UNASSIGNED),
             (1.8, None, True, UNASSIGNED), (1.8, {0.0: barriers}, False, UNASSIGNED))
    for other_alpha, by_tilt, sided, label in cases:
        sel = StopSelector(vps, [pose], pairs, cover, ik, acceptance_deg=15.0, contact_force_n=2.0,
                           params=preset.stops, barriers=by_tilt)
        sel.store(0, 0, IKResult("solved", "", first))
        if sided and by_tilt:
            sel.sides[0] = side_box(barriers, first, arm.lower, arm.upper)
        sel.store(0, 1, IKResult("solved", "", np.array([0, 0, 0, other_alpha, 0, 0, 0], float)))
        o = ViewpointOutcome(vps[1], ViewpointStatus.NOT_TRIED, "")
        _from_ik(o, 1, [(0.5, 0)], sel, preset.stops)
        assert (o.category, o.status) == (label, ViewpointStatus.NOT_TRIED)
        assert ("only across a barrier" in o.reason) == (label == ACROSS_BARRIER)


def test_the_scan_of_the_scene_covers_what_its_mesh_covers(small_plan, maps_dir: Path,
                                                           tmp_path: Path) -> None:
    """Issue 10, item 6: the same job on a simulated scan of the tunnel (`scene scan`'s LiDAR, its
    structure an OcTree of 1 cm voxels) covers within 2 points of the mesh: 21.40 % against
    21.91 % measured (21.04 % at the default 2 cm voxels, which stand up to 2 cm proud of the
    surfaces; before the scene screen this job lost 1.6-3.5 points at 2 cm over four seeds). With
    the OcTree's witness points taken in coal's order (fcl issue #504) the IK's clearance planes
    faced the wrong way and it covered 1.6 %. benchmarks/stops.py --scan measures a larger job."""
    scene, preset, plan = small_plan
    scan = load_scene(write_scan_scene(scene, tmp_path / "scan", voxel_m=0.01))
    assert scan.kind == "cloud" and scan.voxel_m == 0.01
    # no diagnoses: they name the reasons, and leave the coverage as it is (21.91 % either way)
    params = dataclasses.replace(preset.stops, max_diagnoses=0)
    on_scan = plan_stops(paper_arm_robot(), scan, preset, cables=[c for c in scan.cables if c.id == CABLE],
                         params=params, capability=preset.capability, cache_dir=maps_dir)
    assert plan.coverage.total > 0.1
    assert abs(on_scan.coverage.total - plan.coverage.total) <= 0.02


def test_the_scene_screen_spends_the_ik_on_pairs_it_solves(small_plan, maps_dir: Path) -> None:
    """The small job (80 IK calls) with the scene screen and without: the pairs with a free
    sample are solved far more often than those left for the second pass (53 of 57 against 2 of
    23 measured), and the screen's plan covers more (21.91 % against 9.15 %)."""
    scene, preset, plan = small_plan
    params = dataclasses.replace(preset.stops, screen_samples=0)
    plain = plan_stops(paper_arm_robot(), scene, preset, cables=[c for c in scene.cables if c.id == CABLE],
                       params=params, capability=preset.capability, cache_dir=maps_dir)
    counts = plan.counts
    screened = counts["ik_screened_solved"] / counts["ik_screened_tried"]
    rest = counts["ik_rest_solved"] / max(1, counts["ik_rest_tried"])
    assert counts["ik_screened_tried"] >= 20 and screened > 0.75 and screened > 3 * rest
    assert "ik_screened_tried" not in plain.counts and plain.counts["ik_rest_tried"] == 80
    assert plan.coverage.total > plain.coverage.total + 0.05


def test_every_viewpoint_has_one_outcome_and_every_unreached_one_a_reason(small_plan) -> None:
    scene, _, plan = small_plan
    ids = [o.viewpoint.id for o in plan.outcomes]
    assert len(ids) == len(set(ids))
    assigned = [vid for s in plan.stops for vid in s.viewpoints]
    assert len(assigned) == len(set(assigned))  # each viewpoint to one stop
    assert set(assigned) == {o.viewpoint.id for o in plan.outcomes if o.status is ViewpointStatus.REACHED}
    for o in plan.outcomes:
        if o.status is not ViewpointStatus.REACHED:
            assert o.reason and o.category and o.q is None and o.stop is None
    # the coverage is the coverage module's verdict on the reached viewpoints and their axes
    reached = {o.viewpoint.id: o.probe_axis for o in plan.outcomes if o.status is ViewpointStatus.REACHED}
    cables = [c for c in scene.cables if c.id in plan.coverage.cables]
    again = coverage(cables, [o.viewpoint for o in plan.outcomes], set(reached), probe_axes=reached)
    assert again.total == pytest.approx(plan.coverage.total, abs=1e-12)


def test_stops_are_ordered_along_the_corridor_and_the_json_has_the_keys(small_plan) -> None:
    _, _, plan = small_plan
    xs = [s.pose.x for s in plan.stops]
    assert xs == sorted(xs)
    data = plan.to_json()
    assert {"stops", "viewpoints", "coverage", "timings"} <= data.keys()
    assert {"total", "per_cable"} <= data["coverage"].keys()
    vp = data["viewpoints"][0]
    assert {"id", "cable", "position", "approach", "stop", "status", "reason", "q"} <= vp.keys()
    assert all(len(s["pose"]) == 5 for s in data["stops"])


def test_nothing_reached_is_exit_3_with_the_reason(scene_toml: Path, tmp_path: Path, capsys) -> None:
    """An arm hung upside down at the lowest mast cannot reach the top tier: a report, exit 3."""
    preset = tmp_path / "hanging.toml"
    preset.write_text(SMALL_PRESET.replace("tilts_deg = [0.0, 90.0]", "tilts_deg = [180.0]")
                      .replace("mast_min_m = 0.7", "mast_min_m = 0.4").replace("mast_max_m = 1.0",
                                                                               "mast_max_m = 0.4")
                      .replace("mast_steps = 2", "mast_steps = 1"))
    code = main(["stops", str(scene_toml), "-o", str(tmp_path / "out"), "--preset", str(preset),
                 "--cables", CABLE, "--json"])
    assert code == 3
    summary = json.loads(capsys.readouterr().out)
    assert summary["status"] == "nothing-reached" and summary["coverage"]["total"] == 0.0
    data = json.loads((tmp_path / "out" / "stops.json").read_text())
    assert {v["status"] for v in data["viewpoints"]} == {"out-of-reach"}
    assert (tmp_path / "out" / "coverage.png").stat().st_size > 0


def test_reason_checks_go_into_stops_json_and_split_the_uncovered_area(scene_toml: Path, small_preset: Path,
                                                                      tmp_path: Path, capsys) -> None:
    """`--check-reasons 1`: every unreached reason that is not a proof has one viewpoint searched
    again; the uncovered area by what binds adds up to the area by reason."""
    out = tmp_path / "out"
    assert main(["stops", str(scene_toml), "-o", str(out), "--preset", str(small_preset), "--cables", CABLE,
                 "--check-reasons", "1", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    data = json.loads((out / "stops.json").read_text())
    unreached = Counter(v["category"] for v in data["viewpoints"]
                        if v["status"] != "reached" and v["category"])
    checks = data["reason_checks"]
    assert checks == summary["reason_checks"]
    assert {c["category"] for c in checks} == set(unreached) - set(PROOFS) != set()
    for c in checks:
        assert c["sampled"] == 1 and c["viewpoints"] == unreached[c["category"]]
        (check,) = c["checks"]
        assert (check["found_from"] is None) == bool(check["diagnosis"])
    areas = data["coverage"]["area_by_reason_m2"]
    split = data["coverage"]["area_by_constraint_m2"]
    assert sum(split.values()) == pytest.approx(sum(v for k, v in areas.items() if k != "covered"), rel=1e-12)


def _jobs_built_here() -> int:
    from tendonplan import pipeline

    return len(pipeline._WORKER_IK)


def test_a_dask_cluster_gives_the_plan_of_one_process(scene_toml: Path, small_preset: Path,
                                                      tmp_path: Path, capsys) -> None:
    """`tendonplan stops --scheduler ADDRESS` (a local cluster of two processes here): the
    diagnoses run on the workers, each with its own IK (they hold one afterwards), and
    stops.json's stops, statuses, reasons and configurations are the ones of one process; some
    unreached viewpoint was diagnosed by the IK (not only by the maps)."""
    from distributed import Client, LocalCluster

    runs = {}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        for name, extra in (("one", []), ("two", ["--scheduler", cluster.scheduler_address])):
            out = tmp_path / name
            assert main(["stops", str(scene_toml), "-o", str(out), "--preset", str(small_preset), "--cables",
                         CABLE, "--json", *extra]) == 0
            capsys.readouterr()
            runs[name] = json.loads((out / "stops.json").read_text())
        assert sum(client.run(_jobs_built_here).values()) >= 1
    one, two = runs["one"], runs["two"]
    assert one["stops"] == two["stops"]
    keys = ("id", "stop", "status", "reason", "category", "q")
    rows = {name: [[v[k] for k in keys] for v in run["viewpoints"]] for name, run in runs.items()}
    assert rows["one"] == rows["two"]
    assert one["coverage"] == two["coverage"]
    assert any(v["reason"].startswith("from the ") for v in two["viewpoints"])


def test_workers_and_a_scheduler_together_are_refused(scene_toml: Path, tmp_path: Path, capsys) -> None:
    assert _run(["stops", str(scene_toml), "-o", str(tmp_path / "out"), "--workers", "2",
                 "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "give one" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--cables", "X-9"], "--cables: no cable 'X-9'"),
    (["--check-reasons", "-1"], "--check-reasons: must be >= 0"),
    (["--preset", "nosuch"], "unknown preset 'nosuch'"),
    (["--seed", "-1"], "seed"),
    (["--max-ik-calls", "0"], "max-ik-calls"),
])
def test_bad_input_is_one_line_and_exit_2(scene_toml: Path, tmp_path: Path, capsys, args, message) -> None:
    assert _run(["stops", str(scene_toml), "-o", str(tmp_path / "out"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_a_scene_without_cables_and_an_inverted_carrier_are_refused(scene_toml: Path, tmp_path: Path,
                                                                      capsys) -> None:
    empty = tmp_path / "scene"
    build_scene("rect", length_m=4.0).write(empty)
    (empty / "cables.toml").write_text("")
    assert main(["stops", str(empty / "scene.toml"), "-o", str(tmp_path / "a")]) == 2
    assert "cable" in capsys.readouterr().err
    bad = tmp_path / "inverted.toml"
    bad.write_text("[carrier]\nmast_min_m = 1.0\nmast_max_m = 0.5\n")
    assert main(["stops", str(scene_toml), "-o", str(tmp_path / "b"), "--preset", str(bad)]) == 2
    assert "mast_max_m must be >= mast_min_m" in capsys.readouterr().err


def test_cables_outside_the_scan_are_refused(scene_toml: Path, tmp_path: Path, capsys) -> None:
    moved = tmp_path / "scene"
    build_scene("rect", length_m=4.0).write(moved)
    text = (moved / "cables.toml").read_text()
    assert "points = [\n" in text
    (moved / "cables.toml").write_text(text.replace("points = [\n", "points = [\n[-3.0, 0.0, 1.0],\n", 1))
    assert main(["stops", str(moved / "scene.toml"), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "leaves the scanned volume at point 0 [-3.0, 0.0, 1.0]" in err
    assert len(err.strip().splitlines()) == 1


def test_small_stops_params_validate() -> None:
    with pytest.raises(ParamError, match="min_score must be <= 1"):
        StopsParams(min_score=2.0)


def test_a_base_at_a_tilt_the_carrier_does_not_lock_at_is_refused(scene_toml: Path, capsys) -> None:
    """`--base X,Y,YAW,Z,TILT` in the commands that take one: a tilt outside the preset's
    [carrier] tilts_deg is exit 2 naming it; an allowed one passes that check."""
    args = ["ik", "--json", "--target", "1.8", "0.4", "1.0", "--approach", "0", "1", "0",
            "--scene", str(scene_toml)]
    assert _run([*args, "--base", f"2,0,0,0.7,{math.radians(30)}"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--base tilt 30° is not one the carrier's [carrier] tilts_deg allows" in err
    assert len(err.splitlines()) == 1
    assert _run([*args, "--base", f"2,0,0,0.7,{-math.pi / 2}"]) == 0
    capsys.readouterr()
    assert _run(["plan", "--json", "--deg", "--scene", str(scene_toml), "--base", "2,0,0,0.7,10",
                       "--start", *["0"] * 7, "--goal", *["5"] * 7]) == 2
    assert "tilt 10° is not one" in capsys.readouterr().err


def test_a_round_shares_the_ik_budget_left_over_its_confirmations() -> None:
    from tendonplan.plan.stops_confirm import budget_shares

    assert budget_shares(10, 3) == [4, 3, 3]
    assert budget_shares(2, 4) == [1, 1, 0, 0]
    assert budget_shares(-5, 2) == [0, 0]  # an overspent budget confirms nothing more
    assert all(sum(budget_shares(b, k)) == b for b in range(40) for k in range(1, 9))


def test_a_round_confirms_confirm_batch_candidates_from_the_cover_at_its_start(
        scene_toml: Path, small_preset: Path, maps_dir: Path) -> None:
    """With confirm_batch = 2 the rounds hand two candidates at once to `confirm_many`, all with
    the cover packed when the round began; computing them there (in this process, as the Dask
    tasks do) gives the plan of the selector's own loop."""
    from tendonplan.plan.stops_confirm import confirm_candidate

    scene = load_scene(scene_toml)
    cables = [c for c in scene.cables if c.id == CABLE]
    preset = load_preset(small_preset)
    params = dataclasses.replace(preset.stops, confirm_batch=2)
    rounds: list[int] = []

    def elsewhere(sel, tasks):
        rounds.append(len(tasks))
        assert all(np.array_equal(t.covered, tasks[0].covered) for t in tasks)
        return [confirm_candidate(sel.ik, sel.vps, sel.cover, t, sel.force_n, sel.acceptance_deg)
                for t in tasks]

    plans = [plan_stops(paper_arm_robot(), scene, preset, cables=cables, params=params,
                        capability=preset.capability, cache_dir=maps_dir, confirm_many=many)
             for many in (None, elsewhere)]
    assert max(rounds) == 2
    here, there = (dict(p.to_json(), timings=None) for p in plans)
    assert here == there


def test_the_kept_gains_are_the_gains_computed_afresh(scene_toml: Path, small_preset: Path, maps_dir: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """The greedy keeps its expected gains between rounds and updates a screened candidate's
    alone (StopSelector._expected_gains, _update_gain): at every round they equal, bit for bit,
    the gains computed from scratch; and the kept ones were used (not vacuous)."""
    from tendonplan.plan.stops import StopSelector

    kept = StopSelector._expected_gains
    reused = []

    def checked_gains(self, screened_only: bool = False) -> np.ndarray:
        reused.append(self._gains_of == (screened_only, self._state))
        gains = kept(self, screened_only)
        self._gains_of = None  # forget them: the same call from scratch
        np.testing.assert_array_equal(kept(self, screened_only), gains)
        return gains

    monkeypatch.setattr(StopSelector, "_expected_gains", checked_gains)
    scene = load_scene(scene_toml)
    preset = load_preset(small_preset)
    plan_stops(paper_arm_robot(), scene, preset, cables=[c for c in scene.cables if c.id == CABLE],
               params=preset.stops, capability=preset.capability, cache_dir=maps_dir)
    assert len(reused) > 3 and any(reused)
