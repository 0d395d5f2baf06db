"""The inspection job end to end: stops, then one checked trajectory per stop, then the report.

`run_inspection(job, staging, client, progress)` runs the stops stage (plan/stop_plan.py), then
each stop's route (plan/route.py: order, transitions, TOPPRA with dwells, the independent check)
as one Dask task per stop when a client is given, in this process otherwise; the results are the
same either way (every stage is deterministic for a seed). Finished work is kept in a checkpoint
folder (`CHECKPOINT`, in the output's staging folder) keyed by the job: the stops stage's result
and every finished stop's route, so an interrupted run started again with the same job resumes and
skips what is done.

Dask: specs in, plain data out. The stops stage's diagnoses (the IK's verdicts for the unreached
viewpoints, most of its time) run one task per candidate stop; the routes one task per stop. A
task gets the job (paths, names, the robot record) and its stop; the worker builds the robot,
scene and preset once per process (`_context`), never shares them across threads, and returns
plain results (IK results; the route's JSON, its trajectory and the trajectory's figures, which
cost a second a stop and so are drawn where the route was planned).
"""

from __future__ import annotations

import functools
import hashlib
import json
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, astuple, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tendonplan.config import write_bytes_atomic, write_text_atomic
from tendonplan.plan.coverage import Coverage, coverage
from tendonplan.plan.route import RouteStatus, plan_route, trajectory_metadata
from tendonplan.plan.stops import ViewpointStatus
from tendonplan.plan.targets import scene_viewpoints
from tendonplan.report.trajectory import Trajectory, read_trajectory, write_trajectory
from tendonplan.scene.collision import CarrierPose

CHECKPOINT = ".inspect_checkpoint"
ROUTE_DROPPED = "dropped from its stop's route"
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class JobSpec:
    """What an inspection run is: everything a worker needs to rebuild it, as plain data."""

    robot: dict[str, Any]  # cli.common.robot_record
    scene: str  # absolute path of scene.toml
    preset: str  # name or path
    seed: int
    cables: tuple[str, ...] | None = None
    max_ik_calls: int | None = None
    scene_record: str = ""  # where the outputs say the scene is (the built-in's final place)
    inputs: str = ""  # inputs_digest: a checkpoint of edited files is not resumed


    def key(self) -> str:
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:20]


def inputs_digest(scene: Any, preset: Any) -> str:
    """What the files behind a job hold, not only their names: the preset's values, the cables and
    the scene's geometry file's bytes (a built-in scene is written again by each run, the same)."""
    from tendonplan.scene.scene import cables_toml

    digest = hashlib.sha256(json.dumps([asdict(preset), cables_toml(scene.cables)], sort_keys=True,
                                       default=str).encode())
    with Path(scene.source).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:20]


_CONTEXTS: dict[str, tuple[Any, Any, Any]] = {}


def _context(job: JobSpec) -> tuple[Any, Any, Any]:
    """(robot, scene, preset) for a job, built once per process (keyed by the job's hash)."""
    key = job.key()
    if key not in _CONTEXTS:
        _CONTEXTS.clear()  # one job at a time per process
        _CONTEXTS[key] = _build_context(job)
    return _CONTEXTS[key]


def _build_context(job: JobSpec) -> tuple[Any, Any, Any]:
    from dataclasses import replace

    from tendonplan.cli.common import robot_from_record
    from tendonplan.presets import load_preset
    from tendonplan.scene.scene import load_scene

    preset = load_preset(job.preset)
    seed = job.seed
    preset = replace(preset, ik=replace(preset.ik, library_seed=seed),
                     capability=replace(preset.capability, seed=seed),
                     plan=replace(preset.plan, seed=max(1, seed)))
    if job.max_ik_calls is not None:
        preset = replace(preset, stops=replace(preset.stops, max_ik_calls=job.max_ik_calls))
    return robot_from_record(job.robot, "the job"), load_scene(job.scene), preset


def solve_stop(job: JobSpec, stop: dict[str, Any], targets: list[tuple[str, list[float]]]
               ) -> tuple[dict[str, Any], Trajectory | None]:
    """One stop's route as data: (route JSON, its trajectory or None). A Dask task."""
    robot, scene, preset = _context(job)
    pose = CarrierPose(*stop["pose"])
    meta = trajectory_metadata(job.robot, job.scene_record or job.scene, None, f"inspect {stop['id']}",
                               job.preset, preset, robot)
    route = plan_route(robot, scene, pose, preset, [(vid, np.array(q)) for vid, q in targets], meta,
                       seed=max(1, job.seed), reaim=functools.partial(_reaim, job, pose))
    traj = route.trajectory if route.status is RouteStatus.DONE else None
    return route.to_json(), traj


def route_stop(job: JobSpec, stop: dict[str, Any], targets: list[tuple[str, list[float]]]
               ) -> tuple[dict[str, Any], Trajectory | None, dict[str, bytes]]:
    """`solve_stop` and its trajectory's figures as PNG bytes by file name. A Dask task."""
    from tendonplan.report.figures import trajectory_figure_bytes

    route, traj = solve_stop(job, stop, targets)
    return route, traj, {} if traj is None else trajectory_figure_bytes(traj, traj.metadata["limits"])


def _reaim(job: JobSpec, pose: CarrierPose, vid: str, box: tuple[np.ndarray, np.ndarray],
           starts: Sequence[np.ndarray]) -> tuple[np.ndarray | None, str]:
    """plan/route.py's second aim at a dropped viewpoint: the stops stage's IK (the worker's
    solver at the stop) within the joint box, from the given starts first."""
    from tendonplan.plan.stops import solve_viewpoint

    _, _, preset = _context(job)
    found = solve_viewpoint(_worker_ik(job, pose), _job_viewpoints(job)[vid], preset.probe.contact_force_n,
                            preset.probe.acceptance_deg, more_seeds=starts, joint_box=box)
    return (found.q, "") if found.solved else (None, f"{found.status}: {found.reason}")


class Checkpoint:
    """Finished work of a job in progress: the stops stage's JSON and each stop's route."""

    def __init__(self, folder: Path, job: JobSpec) -> None:
        self.folder = folder
        self.key_file, self.key = folder / "job.key", job.key()
        if folder.is_dir() and (not self.key_file.is_file() or self.key_file.read_text() != self.key):
            shutil.rmtree(folder)  # another job's work, or edited inputs: start afresh

    def _open(self) -> None:
        """The folder and its key, on the first thing saved (a run that fails before leaves none)."""
        if not self.key_file.is_file():
            self.folder.mkdir(parents=True, exist_ok=True)
            write_text_atomic(self.key_file, self.key)

    def stops(self) -> dict[str, Any] | None:
        path = self.folder / "stops.json"
        return json.loads(path.read_text()) if path.is_file() else None

    def save_stops(self, data: dict[str, Any]) -> None:
        self._open()
        write_text_atomic(self.folder / "stops.json", json.dumps(data))

    def route(self, stop_id: str) -> tuple[dict[str, Any], Trajectory | None] | None:
        path = self.folder / stop_id / "route.json"
        if not path.is_file():
            return None
        data = json.loads(path.read_text())
        csv = self.folder / stop_id / "trajectory.csv"
        return data, read_trajectory(csv) if csv.is_file() else None

    def save_route(self, stop_id: str, data: dict[str, Any], traj: Trajectory | None,
                   figures: dict[str, bytes] | None = None) -> None:
        self._open()
        folder = self.folder / stop_id
        folder.mkdir(exist_ok=True)
        if traj is not None:
            write_trajectory(traj, folder / "trajectory.csv")
        for name, data_png in (figures or {}).items():
            write_bytes_atomic(folder / name, data_png)
        write_text_atomic(folder / "route.json", json.dumps(data))  # last: the stop is done

    def export_stop(self, stop_id: str, traj: Trajectory, folder: Path) -> None:
        """The stop's trajectory (CSV and JSON) and figures into `folder`: copies of the files
        kept here, written afresh where none are (a stop routed before figures were kept)."""
        from tendonplan.report.figures import TRAJECTORY_FIGURES, trajectory_figures

        kept = self.folder / stop_id
        folder.mkdir(parents=True, exist_ok=True)
        files = ("trajectory.csv", "trajectory.json")
        if all((kept / name).is_file() for name in files):
            for name in files:
                shutil.copyfile(kept / name, folder / name)
        else:
            write_trajectory(traj, folder / "trajectory.csv")
        if traj.n_cables and all((kept / name).is_file() for name in TRAJECTORY_FIGURES):
            for name in TRAJECTORY_FIGURES:
                shutil.copyfile(kept / name, folder / name)
        else:
            trajectory_figures(traj, traj.metadata["limits"], folder)


def run_stops_stage(job: JobSpec, progress: Progress | None, client: Any = None) -> dict[str, Any]:
    """The stops stage; with a Dask client each selection round's confirmations run as tasks,
    one per candidate, and so do its per-viewpoint diagnoses, one per candidate stop."""
    from tendonplan.plan.stop_plan import plan_stops

    robot, scene, preset = _context(job)
    plan = plan_stops(robot, scene, preset, cables=_job_cables(job, scene), params=preset.stops,
                      capability=preset.capability, progress=progress,
                      **stops_on_cluster(client, job, preset.stops.confirm_batch))
    return plan.to_json()


def stops_on_cluster(client: Any, job: JobSpec, confirm_batch: int) -> dict[str, Any]:
    """`plan_stops`'s hooks that run its IK work on a Dask cluster as the job's tasks: the
    diagnoses, one task per candidate stop, and with `confirm_batch` > 1 each selection round's
    confirmations, one per candidate; none without a client. The plan is the same as in process."""
    if client is None:
        return {}
    hooks: dict[str, Any] = {"solve_many": functools.partial(_solve_on_cluster, client, job)}
    # One confirmation a round gains nothing from a cluster and pays its round trip (measured: the
    # stops stage of a 1200-call demo job took 172 s with 2 workers against 101 s in process).
    if confirm_batch > 1:
        hooks["confirm_many"] = functools.partial(_confirm_on_cluster, client, job)
    return hooks


def _job_cables(job: JobSpec, scene: Any) -> list[Any] | None:
    return None if job.cables is None else [c for c in scene.cables if c.id in job.cables]


def _cable_list(job: JobSpec) -> list[Any]:
    """The cables the job inspects (all the scene's when it names none)."""
    _, scene, _ = _context(job)
    return [c for c in scene.cables if job.cables is None or c.id in job.cables]


def _confirm_on_cluster(client: Any, job: JobSpec, sel: Any, tasks: list[Any]) -> list[Any]:
    """A selection round's confirmations (plan/stops_confirm.py), one Dask task per candidate."""
    return client.gather([client.submit(confirm_at_stop, job, task, pure=False) for task in tasks])


def _solve_on_cluster(client: Any, job: JobSpec, sel: Any, pairs: list[tuple[int, int]]) -> list[Any]:
    """The diagnosed IK verdicts of (candidate, viewpoint) pairs, one Dask task per candidate."""
    by_stop: dict[int, list[int]] = {}
    for c, v in pairs:
        by_stop.setdefault(c, []).append(v)
    futures = [client.submit(diagnose_at_stop, job, astuple(sel.candidates[c]), [sel.vps[v] for v in vs],
                             [sel.confirmed.get(c, {}).get(v) for v in vs], pure=False)
               for c, vs in by_stop.items()]
    answers = {(c, v): res for (c, vs), results in zip(by_stop.items(), client.gather(futures), strict=True)
               for v, res in zip(vs, results, strict=True)}
    return [answers[p] for p in pairs]


_WORKER_IK: dict[str, Any] = {}


def _worker_ik(job: JobSpec, at: CarrierPose) -> Any:
    """The worker's scene IKSolver for the job (one per process), moved to `at`."""
    from tendonplan.plan.ik import IKSolver
    from tendonplan.scene.collision import CollisionWorld

    robot, scene, preset = _context(job)
    ik = _WORKER_IK.get(job.key())
    if ik is None:
        _WORKER_IK.clear()
        # the selection's world (plan/stop_plan.py): the same verdicts and reasons on a worker
        arm, world = CollisionWorld.on_carrier(robot, scene, at, params=preset.clearance, whole_scene=True)
        ik = _WORKER_IK[job.key()] = IKSolver(arm, preset.ik, collision=world)
    ik.set_base(at)
    return ik


def diagnose_at_stop(job: JobSpec, pose: tuple[float, ...], viewpoints: list[Any],
                     priors: list[Any]) -> list[Any]:
    """The stops stage's diagnosed IK for viewpoints from one carrier pose, each with the
    selection's undiagnosed failure there or None (`StopSelector.solve(c, v, diagnose=True)`).
    A Dask task: the worker keeps one scene IKSolver per job and moves it (`set_base`) from pose
    to pose."""
    from tendonplan.plan.stops import diagnose_viewpoint, solve_viewpoint

    _, _, preset = _context(job)
    ik = _worker_ik(job, CarrierPose(*pose))
    force_n, cone_deg = preset.probe.contact_force_n, preset.probe.acceptance_deg
    return [solve_viewpoint(ik, vp, force_n, cone_deg, None, True) if prior is None
            else diagnose_viewpoint(ik, vp, prior, force_n, cone_deg)
            for vp, prior in zip(viewpoints, priors, strict=True)]


_WORKER_VIEWPOINTS: dict[str, dict[str, Any]] = {}


def _job_viewpoints(job: JobSpec) -> dict[str, Any]:
    """The job's viewpoints by id (plan/targets.py), built once per process."""
    found = _WORKER_VIEWPOINTS.get(job.key())
    if found is None:
        _WORKER_VIEWPOINTS.clear()
        viewpoints = scene_viewpoints(_cable_list(job))
        found = _WORKER_VIEWPOINTS[job.key()] = {vp.id: vp for vp in viewpoints}
    return found


_WORKER_COVER: dict[str, Any] = {}


def confirm_at_stop(job: JobSpec, task: Any) -> list[Any]:
    """One candidate's confirmation (plan/stops_confirm.py). A Dask task: the worker builds the
    job's viewpoints and selection grid once, as plan_stops does, and keeps its IKSolver."""
    from tendonplan.plan.coverage import GridParams
    from tendonplan.plan.stops import CoverGrid
    from tendonplan.plan.stops_confirm import confirm_candidate

    _, _, preset = _context(job)
    found = _WORKER_COVER.get(job.key())
    if found is None:
        _WORKER_COVER.clear()
        viewpoints = list(_job_viewpoints(job).values())
        grid = GridParams(preset.stops.selection_axial_m, preset.stops.selection_angle_deg)
        found = _WORKER_COVER[job.key()] = (viewpoints, CoverGrid(_cable_list(job), viewpoints, grid))
    viewpoints, cover = found
    return confirm_candidate(_worker_ik(job, task.pose), viewpoints, cover, task,
                             preset.probe.contact_force_n, preset.probe.acceptance_deg)


def run_routes(job: JobSpec, stops: dict[str, Any], checkpoint: Checkpoint, client: Any,
               progress: Progress | None) -> dict[str, tuple[dict[str, Any], Trajectory | None]]:
    """Every stop's route, from the checkpoint where done, else computed (Dask if `client`)."""
    by_stop: dict[str, list[tuple[str, list[float]]]] = {}
    for vp in stops["viewpoints"]:
        if vp["status"] == str(ViewpointStatus.REACHED):
            by_stop.setdefault(vp["stop"], []).append((vp["id"], vp["q"]))
    done: dict[str, tuple[dict[str, Any], Trajectory | None]] = {}
    todo = []
    for stop in stops["stops"]:
        found = checkpoint.route(stop["id"])
        if found is not None:
            done[stop["id"]] = found
        else:
            todo.append(stop)
    total, t0, resumed = len(stops["stops"]), time.perf_counter(), len(done)

    def finished(stop_id: str, result: tuple[dict[str, Any], Trajectory | None, dict[str, bytes]]) -> None:
        checkpoint.save_route(stop_id, *result)
        done[stop_id] = result[:2]
        if progress is not None:
            routed_now = len(done) - resumed  # this run's, for the time per stop
            left = total - len(done)
            per_s = (time.perf_counter() - t0) / routed_now
            progress(f"stops routed (about {per_s * left:.0f} s left)", len(done), total)

    if client is None:
        for stop in todo:
            finished(stop["id"], route_stop(job, stop, by_stop.get(stop["id"], [])))
        return done
    from distributed import as_completed

    futures = {client.submit(route_stop, job, stop, by_stop.get(stop["id"], []), pure=False): stop["id"]
               for stop in todo}
    for future in as_completed(futures):
        finished(futures[future], future.result())
    return done


Routes = dict[str, tuple[dict[str, Any], "Trajectory | None"]]


def final_coverage(job: JobSpec, stops: dict[str, Any], routes: Routes) -> tuple[Coverage, dict[str, Any]]:
    """Coverage of the viewpoints that ended on an exported trajectory; the viewpoints' records
    with those dropped by a route (or whose stop's trajectory failed) marked with the reason."""
    cables, vps = _cable_list(job), list(_job_viewpoints(job).values())
    records = {v["id"]: dict(v) for v in stops["viewpoints"]}
    for stop_id, (route, _) in routes.items():
        for vid, aim in route.get("reaimed", {}).items():
            records[vid] |= aim
        for vid, why in route["dropped"].items():
            records[vid] |= {"status": "route-dropped", "reason": why, "category": ROUTE_DROPPED,
                             "stop": None}
        if route["status"] != str(RouteStatus.DONE):
            for vid in route["visited"]:
                records[vid] |= {"status": "route-failed", "category": ROUTE_DROPPED, "stop": None,
                                 "reason": f"{stop_id}'s trajectory: {route['status']}: {route['reason']}"}
    reached = {vid for vid, r in records.items() if r["status"] == str(ViewpointStatus.REACHED)}
    axes = {vid: np.array(records[vid]["probe_axis"]) for vid in reached}
    reasons = {vid: r["category"] or r["status"] for vid, r in records.items() if vid not in reached}
    return coverage(cables, vps, reached, probe_axes=axes, reasons=reasons), records
