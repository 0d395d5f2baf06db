"""The main job: visiting order, dwells, one checked trajectory per stop, resume, Dask, the CLI."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import numpy as np
import pytest
from test_stops import CABLE, SMALL_PRESET

from tendonplan.cli import main
from tendonplan.pipeline import JobSpec, run_routes
from tendonplan.plan.route import nearest_neighbour, path_length, two_opt, visiting_order
from tendonplan.plan.timing import PathTimer, TimingParams
from tendonplan.report.figures import TRAJECTORY_FIGURES, trajectory_figure_bytes
from tendonplan.report.trajectory import read_trajectory
from tendonplan.robot import paper_arm_robot
from tendonplan.scene import build_scene


def test_two_opt_finds_the_shortest_open_path_on_small_sets() -> None:
    """Against brute force over every permutation: 2-opt from every nearest-neighbour start is
    never longer than nearest neighbour alone, and on these sets it is the optimum."""
    rng = np.random.default_rng(4)
    for _ in range(12):
        Q = rng.uniform(-1.0, 1.0, size=(6, 7))
        best = min(path_length(Q, list(p)) for p in itertools.permutations(range(6)))
        order = visiting_order(Q)
        assert sorted(order) == list(range(6))
        assert path_length(Q, order) <= min(path_length(Q, nearest_neighbour(Q, s)) for s in range(6)) + 1e-12
        assert path_length(Q, order) == pytest.approx(best, rel=0.05)
    line = np.linspace(0.0, 1.0, 5)[:, None] * np.ones(7)
    assert two_opt(line, [0, 3, 1, 2, 4]) in ([0, 1, 2, 3, 4], [4, 3, 2, 1, 0])


def test_the_arm_dwells_at_rest_at_each_held_waypoint() -> None:
    robot = paper_arm_robot()
    a, b = np.zeros(7), np.array([0.2, -0.1, 0.1, 0.6, 0.1, 0.0, 0.1])
    params = TimingParams(dwell_s=0.5)
    moving = PathTimer(robot, params).time(np.vstack([a, b])).trajectory
    held = PathTimer(robot, params).time(np.vstack([a, b]), holds=[0, 1]).trajectory
    assert held.duration_s == pytest.approx(moving.duration_s + 1.0, abs=1e-9)
    at_rest = held.t_s <= 0.5 + 1e-12
    assert np.all(held.q[at_rest] == a) and np.all(held.dq[at_rest] == 0.0)
    assert np.all(held.q[held.t_s >= held.duration_s - 0.5 - 1e-12] == b)
    assert np.allclose(np.diff(held.t_s[at_rest]), 1.0 / params.control_rate_hz)


def test_a_route_that_cannot_be_timed_ends_before_the_segment() -> None:
    """Three viewpoints; the segment from the second to the third passes α = 90°, where the elbow
    has no moment arm and TOPPRA finds no timing. The route keeps the first two, timed as before,
    and drops the third with TOPPRA's reason (it lost all three before)."""
    from tendonplan.plan.route import _time_route

    robot = paper_arm_robot()
    q = [np.array([0.3, 0.4, -0.5, alpha, 0.2, 0.1, 0.3]) for alpha in (1.0, 1.2, 1.8)]
    timer = PathTimer(robot, TimingParams(dwell_s=0.5))
    failed = timer.time(np.array(q), holds=[0, 1, 2])
    assert failed.failed_segment == 1 and failed.timed_prefix is not None
    chain = (q, [0, 1, 2], ["v0", "v1", "v2"], {}, {"direct": 2, "planned": 0})
    calls = []
    time_path = timer.time
    timer.time = lambda *a, **k: calls.append(1) or time_path(*a, **k)  # a counting spy
    (points, holds, visited, dropped, _), timed = _time_route(timer, chain)
    assert len(calls) == 1  # the prefix is the failed run's, not timed again
    del timer.time
    assert timed.timed and visited == ["v0", "v1"] and holds == [0, 1] and len(points) == 2
    assert list(dropped) == ["v2"] and "after v1" in dropped["v2"] and "segment 1:" in dropped["v2"]
    alone = timer.time(np.array(q[:2]), holds=[0, 1]).trajectory
    np.testing.assert_array_equal(timed.trajectory.q, alone.q)
    np.testing.assert_array_equal(failed.timed_prefix.q, alone.q)
    np.testing.assert_array_equal(timed.trajectory.t_s, alone.t_s)
    assert np.array_equal(timed.trajectory.q[-1], q[1])


def test_a_route_whose_timing_fails_drops_that_viewpoint_and_joins_the_rest_again() -> None:
    """Four viewpoints; the segment from the second to the third passes α = 90° (no timing there).
    With a way to join the rest again (the route's own `_chain`, here in free space), the third
    is dropped with TOPPRA's reason and the fourth, beside the second, is joined from it: three
    viewpoints on a timed route where the cut kept two."""
    from tendonplan.plan.motion import MotionPlanner
    from tendonplan.plan.route import Retreats, _chain, _time_route

    robot = paper_arm_robot()
    q = [np.array([0.3, 0.4, -0.5, alpha, 0.2, 0.1, 0.3]) for alpha in (1.0, 1.2, 1.8, 1.3)]
    planner = MotionPlanner(robot)
    timer = PathTimer(robot, TimingParams(dwell_s=0.5))
    chain = (q, [0, 1, 2, 3], ["v0", "v1", "v2", "v3"], {}, {"direct": 3, "planned": 0})
    cut, _ = _time_route(timer, chain)
    assert cut[2] == ["v0", "v1"]
    (points, holds, visited, dropped, counts), timed = _time_route(
        timer, chain, lambda c, rest: _chain(planner, rest, 1, Retreats(planner), c))
    assert timed.timed and visited == ["v0", "v1", "v3"] and counts["direct"] == 4
    assert list(dropped) == ["v2"] and "on the way to it from v1" in dropped["v2"]
    assert [np.array_equal(points[h], q[i]) for h, i in zip(holds, (0, 1, 3), strict=True)] == [True] * 3
    again = timer.time(np.array(points), holds=holds)
    assert again.timed and timed.trajectory.duration_s == again.trajectory.duration_s


def test_the_export_copies_the_files_the_checkpoint_keeps(tmp_path: Path) -> None:
    """A stop's kept trajectory and figures are copied, not written again (the figures took a
    second a stop in the main process); a stop kept without figures gets them drawn."""
    from tendonplan.pipeline import Checkpoint
    from tendonplan.report.trajectory import Trajectory

    checkpoint = Checkpoint(tmp_path / "kept", JobSpec({}, "scene.toml", "default", 1))
    zeros = np.zeros((2, 10))
    traj = Trajectory(np.array([0.0, 0.01]), np.zeros((2, 7)), np.zeros((2, 7)), zeros + 1.0, zeros,
                      zeros + 50.0, zeros + 0.95, {"limits": {"cable_speed_m_s": 0.1, "tension_min_n": 5.0,
                                                              "tension_max_n": 600.0}})
    marked = {name: b"\x89PNG\r\n\x1a\n" + name.encode() for name in TRAJECTORY_FIGURES}
    checkpoint.save_route("stop001", {"status": "done"}, traj, marked)
    checkpoint.save_route("stop002", {"status": "done"}, traj)
    checkpoint.export_stop("stop001", traj, tmp_path / "out" / "stop001")
    checkpoint.export_stop("stop002", traj, tmp_path / "out" / "stop002")
    out, kept = tmp_path / "out" / "stop001", tmp_path / "kept" / "stop001"
    for name in ("trajectory.csv", "trajectory.json"):
        assert (out / name).read_bytes() == (kept / name).read_bytes()
    assert all((out / n).read_bytes() == png for n, png in marked.items())
    drawn = trajectory_figure_bytes(traj, traj.metadata["limits"])
    assert all((tmp_path / "out" / "stop002" / n).read_bytes() == png for n, png in drawn.items())


@pytest.fixture(scope="module")
def job(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    root = tmp_path_factory.mktemp("inspect")
    scene = build_scene("rect", length_m=4.0).write(root / "scene")
    preset = root / "small.toml"
    # The stops keep answers on both sides of the elbow barrier here, so that the routes' second aim
    # (route step 2b, which such answers call for) has work in this job; test_stops.py holds the
    # default, one side per stop.
    preset.write_text(SMALL_PRESET.replace("[stops]\n", "[stops]\none_barrier_side = false\n"))
    return root, scene, preset


def _inspect(job: tuple[Path, Path, Path], out: Path, *extra: str) -> int:
    _, scene, preset = job
    return main(["inspect", str(scene), "-o", str(out), "--preset", str(preset), "--cables", CABLE,
                 "--max-ik-calls", "60", "--json", *extra])


# What the first run saved in its checkpoint, in order: ("stops", data) and ("route", args).
_FIRST_SAVED: list[tuple[str, tuple]] = []


@pytest.fixture(scope="module")
def first_run(job, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted run; spies on its checkpoint keep what it saved, for the resume test."""
    from tendonplan.pipeline import Checkpoint

    out = tmp_path_factory.mktemp("run") / "out"
    save_stops, save_route = Checkpoint.save_stops, Checkpoint.save_route

    def keep_stops(self: Checkpoint, data: dict) -> None:  # the real save runs too
        _FIRST_SAVED.append(("stops", (json.loads(json.dumps(data)),)))
        save_stops(self, data)

    def keep_route(self: Checkpoint, stop_id: str, data: dict, *rest) -> None:
        _FIRST_SAVED.append(("route", (stop_id, json.loads(json.dumps(data)), *rest)))
        save_route(self, stop_id, data, *rest)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(Checkpoint, "save_stops", keep_stops)
        patch.setattr(Checkpoint, "save_route", keep_route)
        assert _inspect(job, out) == 0
    return out


def test_each_done_stop_exports_a_trajectory_the_checker_accepts(first_run: Path, capsys) -> None:
    plan = json.loads((first_run / "plan.json").read_text())
    done = [s for s in plan["stops"] if s["status"] == "done"]
    assert done and plan["coverage"]["total"] > 0.0
    for stop in done:
        csv = first_run / stop["trajectory"]
        traj = read_trajectory(csv)
        assert traj.duration_s == pytest.approx(stop["duration_s"])
        assert traj.metadata["viewpoints"] == stop["viewpoints"]
        # the figures the route's task drew are those of the exported trajectory
        drawn = trajectory_figure_bytes(traj, traj.metadata["limits"])
        assert sorted(drawn) == sorted(TRAJECTORY_FIGURES)
        assert all((csv.parent / name).read_bytes() == png for name, png in drawn.items())
        # the exported file, re-read and re-checked from scratch by `tendonplan check`
        capsys.readouterr()
        assert main(["check", str(csv), "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["ok"] is True
    reached = {v["id"] for v in plan["viewpoints"] if v["status"] == "reached"}
    assert reached == {vid for s in done for vid in s["viewpoints"]}
    for v in plan["viewpoints"]:
        assert v["status"] == "reached" or v["reason"]


def _without_timings(plan: dict) -> dict:
    """The plan less what the clock decides: wall times, and how long a planner ran out of time."""
    keep = {k: plan[k] for k in ("stops", "viewpoints", "coverage", "status")}
    keep["stops"] = [{k: v for k, v in s.items() if k != "timing"} for s in keep["stops"]]
    for stop in keep["stops"]:
        stop["dropped"] = {vid: _clockless(why) for vid, why in stop["dropped"].items()}
    keep["viewpoints"] = [v | {"reason": _clockless(v["reason"])} for v in keep["viewpoints"]]
    return keep


def _clockless(reason: str) -> str:
    return re.sub(r"timeout: .*", "timeout", reason)


def test_an_interrupted_run_resumes_from_its_finished_stops(job, first_run: Path, tmp_path: Path,
                                                             capsys) -> None:
    """The staging folder of a run stopped before its last stop, holding what the uninterrupted
    run saved before it (its stops stage and every other stop, the first without its figures):
    the next run with the same arguments reuses them (it says it resumed), routes the last stop
    and gives the uninterrupted run's plan and files, and a finished run leaves no checkpoint
    behind. (The same seed giving the same stops and routes when computed again is held by the
    Dask tests, which compute both twice.)"""
    from tendonplan.cli.common import paper_arm_record
    from tendonplan.pipeline import CHECKPOINT, Checkpoint, inputs_digest
    from tendonplan.presets import load_preset
    from tendonplan.scene import load_scene

    _, scene, preset = job
    out = tmp_path / "out"
    where = str(scene.resolve())
    digest = inputs_digest(load_scene(scene), load_preset(preset))
    spec = JobSpec(paper_arm_record(), where, str(preset), 1, (CABLE,), 60, where, digest)
    staging = out.parent / f".{out.name}.partial"
    checkpoint = Checkpoint(staging / CHECKPOINT, spec)
    saved = dict(_FIRST_SAVED[:1])
    routes = [args for kind, args in _FIRST_SAVED if kind == "route"]
    assert list(saved) == ["stops"] and len(routes) == len(saved["stops"][0]["stops"]) > 1
    checkpoint.save_stops(*saved["stops"])
    for k, (stop_id, data, traj, *_) in enumerate(routes[:-1]):
        checkpoint.save_route(stop_id, data, traj, *(routes[k][3:] if k else ()))
    capsys.readouterr()
    assert _inspect(job, out) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["resumed"] is True
    assert not staging.exists()
    assert _without_timings(json.loads((out / "plan.json").read_text())) == _without_timings(
        json.loads((first_run / "plan.json").read_text()))  # the same seed, the same plan
    # The first stop was kept without figures (drawn at the export), the others with them.
    exported = sorted(p.relative_to(out) for p in out.glob("stop*/*"))
    assert exported == sorted(p.relative_to(first_run) for p in first_run.glob("stop*/*"))
    assert all((out / p).read_bytes() == (first_run / p).read_bytes()
               for p in exported if p.suffix in (".png", ".csv"))


def test_a_trajectory_the_checker_rejects_is_not_exported(job, first_run: Path) -> None:
    """The export gate on its own: a done stop of the first run routed again against limits its
    trajectory breaks (a tension floor above what holds the arm) is check-failed, has no
    trajectory to export, and its viewpoints leave the coverage with the checker's reason."""
    from tendonplan.cli.common import paper_arm_record
    from tendonplan.pipeline import final_coverage
    from tendonplan.plan.route import RouteStatus, plan_route, trajectory_metadata
    from tendonplan.presets import load_preset
    from tendonplan.scene import CarrierPose, load_scene

    _, scene_path, preset_path = job
    plan = json.loads((first_run / "plan.json").read_text())
    stop = next(s for s in plan["stops"] if s["status"] == "done")
    q = {v["id"]: v["q"] for v in plan["viewpoints"]}
    robot, scene, preset = paper_arm_robot(), load_scene(scene_path), load_preset(preset_path)
    meta = trajectory_metadata(paper_arm_record(), str(scene_path), None, "test", "small", preset, robot)
    meta["limits"]["tension_min_n"] = 590.0  # below the 600 N ceiling, above any holding tension
    route = plan_route(robot, scene, CarrierPose(*stop["pose"]), preset,
                       [(vid, np.array(q[vid])) for vid in stop["viewpoints"]], meta)
    assert route.status is RouteStatus.CHECK_FAILED and "tension" in route.reason
    assert route.check is not None and not route.check.ok
    where = str(scene_path.resolve())
    spec = JobSpec(paper_arm_record(), where, str(preset_path), 1, (CABLE,), 60, where)
    stops = {"viewpoints": plan["viewpoints"]}
    cov, records = final_coverage(spec, stops, {stop["id"]: (route.to_json(), None)})
    for vid in stop["viewpoints"]:
        assert records[vid]["status"] == "route-failed" and "check-failed" in records[vid]["reason"]
    assert cov.total < plan["coverage"]["total"]


def test_a_dropped_viewpoint_aimed_again_is_reached_on_the_routes_side(job, first_run: Path) -> None:
    """Route step 2b on the first run: some stops reach a viewpoint they first dropped across the
    elbow barrier by a configuration of their own. Each such configuration, measured by FK at
    the stop, puts the tip on the viewpoint (1 mm) with the axis in the acceptance cone, lies on
    the same side of every barrier as the stop's other viewpoints, is held by the exported
    trajectory (the checked one), and is what the plan records for the viewpoint, with its axis."""
    from tendonplan.plan.motion import MotionPlanner
    from tendonplan.plan.targets import scene_viewpoints
    from tendonplan.presets import load_preset
    from tendonplan.scene import CarrierPose, CollisionWorld, load_scene

    _, scene_path, preset_path = job
    plan = json.loads((first_run / "plan.json").read_text())
    scene, preset = load_scene(scene_path), load_preset(preset_path)
    geometry = {vp.id: vp for vp in scene_viewpoints([c for c in scene.cables if c.id == CABLE])}
    records = {v["id"]: v for v in plan["viewpoints"]}
    stops = [s for s in plan["stops"] if s["reaimed"]]
    assert stops
    for stop in stops:
        pose = CarrierPose(*stop["pose"])
        arm, world = CollisionWorld.on_carrier(paper_arm_robot(), scene, pose, params=preset.clearance)
        barriers = MotionPlanner(arm, world, preset.plan).barriers
        traj = read_trajectory(first_run / stop["trajectory"])
        sides = {tuple(np.sign(records[vid]["q"][b.index] - b.middle) for b in barriers)
                 for vid in stop["viewpoints"]}
        assert len(sides) == 1
        for vid in stop["reaimed"]:
            assert vid in stop["viewpoints"] and records[vid]["status"] == "reached"
            q = np.array(records[vid]["q"])
            state = arm.state(q)
            assert np.linalg.norm(state.tip_position - geometry[vid].position) < 1e-3
            angle = np.degrees(np.arccos(np.clip(state.probe_axis @ geometry[vid].approach, -1, 1)))
            assert angle <= preset.probe.acceptance_deg + 1e-6
            np.testing.assert_allclose(records[vid]["probe_axis"], state.probe_axis, atol=1e-12)
            assert np.min(np.abs(traj.q - q).max(axis=1)) < 1e-9


def test_a_retreat_backs_the_probe_out_along_its_axis(job, first_run: Path) -> None:
    """From each reached viewpoint of the first run, and from valid random states at its first
    stop: every retreat waypoint is a tip moved straight back along the probe axis (within
    0.1 mm of the line, at most retreat_m back), and every segment from the start through them
    passes coal's own check at 1 cm; retreat_m = 0 retreats nowhere. Some get out 1 cm or more
    (a viewpoint whose coordinates sit on limits that block the line may not)."""

    from tendonplan.plan.motion import MotionPlanner
    from tendonplan.plan.route import _join, retreat
    from tendonplan.plan.validity import CollisionTerm, ValidityChecker
    from tendonplan.presets import load_preset
    from tendonplan.scene import CarrierPose, CollisionWorld, load_scene

    _, scene_path, preset_path = job
    plan = json.loads((first_run / "plan.json").read_text())
    scene, preset = load_scene(scene_path), load_preset(preset_path)
    reached = [v for v in plan["viewpoints"] if v["status"] == "reached"]
    assert reached
    poses = {s["id"]: CarrierPose(*s["pose"]) for s in plan["stops"]}
    starts = [(poses[vp["stop"]], np.array(vp["q"])) for vp in reached]
    first = poses[reached[0]["stop"]]
    planners = {}  # per stop: a planner and coal's own segment check (one world each)
    for pose in {first, *(p for p, _ in starts)}:
        arm, world = CollisionWorld.on_carrier(paper_arm_robot(), scene, pose, params=preset.clearance)
        planners[pose] = (MotionPlanner(arm, world, preset.plan),
                          ValidityChecker(arm, [CollisionTerm(world)], 0.01, compiled=False))
    arm = planners[first][0].robot
    Q = arm.random_q(200, np.random.default_rng(5))
    free = Q[planners[first][0].checker.valid_mask(Q)][:10]
    starts += [(first, q) for q in free]
    longest = 0.0
    for pose, q in starts:
        planner, coal_only = planners[pose]
        arm = planner.robot
        tip, axis = arm.tip_position(q), arm.tip_pose(q).rotation[:, 2]
        out = retreat(planner, q, preset.plan.retreat_m)
        for a, b in itertools.pairwise([q, *out]):
            assert coal_only.check_segment(a, b).valid
        for w in out:
            back = tip - arm.tip_position(w)
            along = float(back @ axis)
            assert 0.0 < along <= preset.plan.retreat_m + 1e-4
            assert np.linalg.norm(back - along * axis) < 1e-4
            longest = max(longest, along)
        assert retreat(planner, q, 0.0) == []
    assert longest >= 0.01
    # A transition whose straight segment is refused (no barrier between) leaves and reaches
    # along the retreats.
    planner, coal_only = planners[first]
    a, b = next((a, b) for a, b in itertools.combinations(free, 2)
                if not planner.checker.segment_valid(a, b)
                and not any(barrier.separates(a, b) for barrier in planner.barriers)
                and retreat(planner, a, 0.05) and retreat(planner, b, 0.05))
    path, how, why = _join(planner, a, b, seed=1)
    assert how == "planned" and path is not None, why
    np.testing.assert_array_equal(path[0], retreat(planner, a, 0.05)[-1])
    np.testing.assert_array_equal(path[-2], retreat(planner, b, 0.05)[-1])
    np.testing.assert_array_equal(path[-1], b)
    for u, v in itertools.pairwise([a, *path]):
        assert coal_only.check_segment(u, v).valid


def test_a_checkpoint_of_other_inputs_is_not_resumed(job, tmp_path: Path, capsys) -> None:
    """The same arguments after the preset file changed: the checkpoint is another job's."""
    from tendonplan.cli.common import paper_arm_record
    from tendonplan.pipeline import CHECKPOINT, Checkpoint, inputs_digest
    from tendonplan.presets import load_preset
    from tendonplan.scene import load_scene

    _, scene, preset = job
    where = str(scene.resolve())
    old = JobSpec(paper_arm_record(), where, str(preset), 1, (CABLE,), 60, where,
                  inputs_digest(load_scene(scene), load_preset(preset)))
    edited = tmp_path / "small.toml"
    edited.write_text(preset.read_text().replace("max_diagnoses = 6", "max_diagnoses = 5"))
    new = JobSpec(paper_arm_record(), where, str(preset), 1, (CABLE,), 60, where,
                  inputs_digest(load_scene(scene), load_preset(edited)))
    assert old.key() != new.key()
    folder = tmp_path / CHECKPOINT
    Checkpoint(folder, old).save_stops({"stops": []})
    assert Checkpoint(folder, old).stops() == {"stops": []}
    assert Checkpoint(folder, new).stops() is None  # discarded, not resumed


def test_a_run_refused_before_any_work_leaves_no_folder(job, tmp_path: Path, capsys) -> None:
    _, scene, _ = job
    out = tmp_path / "out"
    assert main(["inspect", str(scene), "-o", str(out), "--preset", "nosuch"]) == 2
    assert main(["inspect", str(scene), "-o", str(out), "--cables", "NOPE"]) == 2
    assert "unknown preset 'nosuch'" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / ".out.partial").exists()


def test_dask_workers_route_the_stops_as_this_process_does(job, first_run: Path) -> None:
    """A stop of the first run routed again by a 2-process LocalCluster: the same viewpoints in
    the same order, the same trajectory as the file the in-process run exported."""
    from distributed import Client, LocalCluster

    from tendonplan.cli.common import paper_arm_record
    from tendonplan.pipeline import Checkpoint

    root, scene, preset = job
    where = str(scene.resolve())
    spec = JobSpec(paper_arm_record(), where, str(preset), 1, (CABLE,), 60, where)
    plan = json.loads((first_run / "plan.json").read_text())
    # A stop whose route aimed no viewpoint a second time: plan.json keeps a re-aimed viewpoint's
    # new configuration, not the stops stage's, so a route from it would start from other targets.
    routed = [s["id"] for s in plan["stops"] if s["status"] == "done" and not s["reaimed"]
              and not any("aimed again" in why for why in s["dropped"].values())][-1:]
    chosen = [s for s in plan["stops"] if s["id"] in routed]
    assert chosen and len(chosen[0]["viewpoints"]) >= 2  # a route with an order to keep
    # The stops stage's assignment: the stop's visited viewpoints and those its route dropped.
    owner = {vid: s["id"] for s in chosen for vid in [*s["viewpoints"], *s["dropped"]]}
    stops = {"stops": chosen, "viewpoints": [v | {"status": "reached", "stop": owner[v["id"]]}
                                             for v in plan["viewpoints"] if v["id"] in owner]}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        remote = run_routes(spec, stops, Checkpoint(root / "ck_dask", spec), client, None)
    assert remote.keys() == set(routed)
    for sid, (route, traj) in remote.items():
        stop = next(s for s in plan["stops"] if s["id"] == sid)
        assert route["visited"] == stop["viewpoints"]
        assert {vid: _clockless(w) for vid, w in route["dropped"].items()} == {
            vid: _clockless(w) for vid, w in stop["dropped"].items()}
        exported = read_trajectory(first_run / stop["trajectory"])
        np.testing.assert_allclose(traj.q, exported.q, rtol=0, atol=1e-12)
        for name in TRAJECTORY_FIGURES:  # drawn by the worker that planned the route, and kept
            kept = root / "ck_dask" / sid / name
            assert kept.read_bytes() == (first_run / stop["trajectory"]).parent.joinpath(name).read_bytes()


def test_bad_input_is_exit_2(job, tmp_path: Path, capsys) -> None:
    _, scene, _ = job
    assert main(["inspect", str(scene), "-o", str(tmp_path / "o"), "--workers", "2",
                 "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "give one" in capsys.readouterr().err
    assert main(["inspect", str(scene), "-o", str(tmp_path / "o"), "--cables", "NOPE"]) == 2
    assert "--cables: no cable 'NOPE'" in capsys.readouterr().err


@pytest.mark.parametrize("confirm_batch", [1, 2])
def test_the_stops_stage_on_dask_is_the_stage_in_this_process(job, tmp_path: Path,
                                                               confirm_batch: int) -> None:
    """The stops stage with its confirmations and diagnoses as Dask tasks (2 worker processes)
    gives the stops, the viewpoints' statuses and reasons, and the coverage of the in-process
    stage, one candidate or two confirmed per round."""
    from distributed import Client, LocalCluster

    from tendonplan.cli.common import paper_arm_record
    from tendonplan.pipeline import run_stops_stage

    _, scene, _ = job
    preset = tmp_path / "batch.toml"
    preset.write_text(SMALL_PRESET.replace("[stops]\n", f"[stops]\nconfirm_batch = {confirm_batch}\n"))
    where = str(scene.resolve())
    spec = JobSpec(paper_arm_record(), where, str(preset), 1, (CABLE,), 30, where)
    here = run_stops_stage(spec, None)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        there = run_stops_stage(spec, None, client)
    assert here["stops"] == there["stops"] and here["coverage"] == there["coverage"]
    assert [(v["id"], v["status"], v["category"]) for v in here["viewpoints"]] == [
        (v["id"], v["status"], v["category"]) for v in there["viewpoints"]]
    diagnosed = [v for v in here["viewpoints"] if v["reason"].startswith("from the ")]
    assert diagnosed  # the comparison covered the IK's diagnoses
    assert [v["reason"] for v in here["viewpoints"]] == [v["reason"] for v in there["viewpoints"]]
