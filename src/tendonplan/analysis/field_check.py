"""The insulation check of an inspection run: each stop's closest approach to a cable (issue 15).

For a done stop, `closest_approach` finds the trajectory sample where the probe tip comes
closest to any cable's jacket (its centre line and radius, joint sleeves included), and
`field_check` runs the field analysis (`analysis.field`) there: that q, that cable contacted
at its own voltage (scene `voltage_kv`), the other cables as `params.other_cables` says
(default grounded), the tunnel walls grounded. The probe is held at the cable's voltage even
when the closest sample stands off the jacket (the worst case: as if touching; field.py notes
the gap). A pose the analysis refuses (an arm body in a cable, the probe tip too deep) comes
back as a record with `status: "refused"` and the reason (`"mesh-failed"` when gmsh cannot mesh
it), so one bad stop does not end a job that has spent its time routing.

`check_stops` is what `inspect --field-check` calls after the routes. The imports of the field
modules (gmsh, scikit-fem: about 1.5 s) wait until a check runs, so the CLI's option parsing
stays light.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

# What `inspect` passes for progress: (stage, done, total), like every other stage.
StopProgress = Callable[[str, int, int], None]
PLANE_KEYS = ("name", "potential_kv_min", "potential_kv_max", "field_kv_per_m_max")
MAXIMA_KEYS = ("max_field_profile_kv_per_m", "max_field_air_kv_per_m",
               "max_field_air_anywhere_kv_per_m", "max_field_solid_kv_per_m")
MARGIN_KEYS = ("air_breakdown_kv_per_m", "air_factor", "air_factor_anywhere",
               "epoxy_strength_kv_per_m", "epoxy_factor", "air_ok", "epoxy_ok")


def tip_positions(robot, pose, traj) -> np.ndarray:
    """The probe tip (scene frame, m) at every sample of `traj` with the arm at carrier `pose`."""
    arm = robot.with_mount(pose.se3())
    return np.array([arm.state(q).tip_position for q in np.asarray(traj.q, float)])


def jacket_distances(points: np.ndarray, cables) -> np.ndarray:
    """(N, len(cables)): each point's distance to each cable's jacket surface (m; < 0 inside),
    the nearest of its body and joint sleeves, each a tube of radius r about its centre line."""
    from tendonplan.scene.cables import segment_distance

    out = np.full((len(points), len(cables)), np.inf)
    for j, cable in enumerate(cables):
        for xyz, radius in cable.tubes():
            for a, b in itertools.pairwise(xyz):
                out[:, j] = np.minimum(out[:, j], segment_distance(points, a, b) - radius)
    return out


def closest_approach(robot, scene, pose, traj) -> tuple[int, str, float]:
    """(sample index, cable id, distance to its jacket in m) where the probe tip of `traj` at
    carrier `pose` comes closest to any cable of `scene`; the first such sample on a tie."""
    if not scene.cables:
        raise ValueError(f"scene {scene.name!r} has no cables")
    d = jacket_distances(tip_positions(robot, pose, traj), scene.cables)
    k, j = np.unravel_index(int(np.argmin(d)), d.shape)
    return int(k), scene.cables[j].id, float(d[k, j])


def field_check(robot, scene, pose, traj, params=None, stop_id: str = "",
                progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The insulation check at the closest approach of one stop's trajectory, as JSON-able data:
    stop, sample, t_s, cable, distance_m, q, voltage_kv, the five planes, the maxima (kV/m), the
    margins; `status` "checked", or "refused" (the pose: a body in a cable) or "mesh-failed"
    (gmsh) with the analysis's reason in `reason`."""
    from tendonplan.analysis.field import FieldParams, analyse_field
    from tendonplan.analysis.field_mesh import FieldMeshError
    from tendonplan.errors import UserInputError

    t0 = time.perf_counter()
    k, cable_id, dist = closest_approach(robot, scene, pose, traj)
    cable = next(c for c in scene.cables if c.id == cable_id)
    params = params or FieldParams()
    if 0.0 < cable.voltage_kv <= 1200.0:  # the scene's rating of that cable (FieldParams' range)
        params = dataclasses.replace(params, voltage_kv=float(cable.voltage_kv))
    q = np.asarray(traj.q[k], float)
    record: dict[str, Any] = {"stop": stop_id, "status": "checked", "reason": "", "sample": k,
                              "t_s": float(traj.t_s[k]), "cable": cable_id, "distance_m": dist,
                              "q": q.tolist(), "voltage_kv": params.voltage_kv}
    try:
        result = analyse_field(robot.with_mount(pose.se3()), q, params, scene, cable_id, progress)
    except UserInputError as exc:  # say why and keep the job going
        # gmsh failing on the geometry is the mesh's problem, not the pose's: told apart
        status = "mesh-failed" if isinstance(exc, FieldMeshError) else "refused"
        return record | {"status": status, "reason": str(exc), "seconds": time.perf_counter() - t0}
    s = result.summary()
    record["planes"] = [{key: p[key] for key in PLANE_KEYS} for p in s["planes"]]
    record |= {key: s[key] for key in MAXIMA_KEYS}
    record["margins"] = {key: s["margins"][key] for key in MARGIN_KEYS}
    record |= {"probe_gap_m": s["probe_gap_m"], "notes": s["notes"],
               "mesh": {key: s["mesh"][key] for key in ("nodes", "tetrahedra", "size_min_m")},
               "seconds": time.perf_counter() - t0}
    return record


def field_check_params(mesh_m: float | None = None):
    """FieldParams of `inspect --field-check`: the defaults, with the element size at the bodies
    set to `mesh_m` when given (coarser: faster, less exact at the edges)."""
    from tendonplan.analysis.field import FieldParams
    from tendonplan.analysis.field_mesh import MeshSizing

    return FieldParams() if mesh_m is None else FieldParams(mesh=MeshSizing(size_min_m=mesh_m))


def mesh_size_arg(text: str) -> float:
    """argparse type of --field-mesh-m: MeshSizing's rule for size_min_m (0 < m ≤ 10)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and 0.0 < value <= 10.0):
        raise argparse.ArgumentTypeError(f"{text!r}: the element size must be > 0 and ≤ 10 m")
    return value


def check_stops(job, plan_stops: list[dict[str, Any]], routes: dict[str, Any],
                mesh_m: float | None = None, progress: StopProgress | None = None,
                params=None) -> list[dict[str, Any]]:
    """`field_check` of every done stop of an inspection job (in this process, one after the
    other: each is a few hundred thousand unknowns), in the order of `plan_stops`; `params`
    (FieldParams) in place of the defaults coarsened to `mesh_m`."""
    from tendonplan.pipeline import _context
    from tendonplan.scene import CarrierPose

    robot, scene, _ = _context(job)
    params = params or field_check_params(mesh_m)
    todo = [s for s in plan_stops
            if s["status"] == "done" and routes.get(s["id"], (None, None))[1] is not None]
    out = []
    for i, stop in enumerate(todo):
        def say(message: str, i: int = i, sid: str = stop["id"]) -> None:
            if progress is not None:
                progress(f"field check {sid}: {message}", i, len(todo))

        say("closest approach")
        out.append(field_check(robot, scene, CarrierPose(*stop["pose"]), routes[stop["id"]][1],
                               params, stop["id"], say))
    if progress is not None and todo:
        progress("field checks done", len(todo), len(todo))
    return out
