"""pyroboplan's RRTConnect on a list of queries: the peer half of benchmarks/planning.py.

Runs in the peers' venv (benchmarks/.venv-peers, see benchmarks/ik.py), so it imports only
numpy, pinocchio, coal and pyroboplan, never tendonplan:

    .venv-peers/bin/python benchmarks/_peers_planning.py JOB.npz OUT.npz
    .venv-peers/bin/python benchmarks/_peers_planning.py --panda-obstacles   (JSON to stdout)

JOB.npz holds `meta` (a JSON string, below), `starts` and `goals` (K, nq) in the model's joint
values, and for each obstacle of kind "mesh" the arrays `<name>.vertices` (V, 3) and
`<name>.faces` (F, 3). `meta`:

    robot:     {"urdf": PATH, "package_dirs": [...]}  or  {"pyroboplan_panda": true}
               (pyroboplan's own Panda with its SRDF self pairs and its example obstacles,
               add_object_collisions, as pyroboplan's examples build it), and optionally
               "locked": {joint name: value} (held there by limits [value, value]; `starts`,
               `goals` and the returned waypoints then have the other joints only)
    obstacles: [{"name", "kind": "mesh"|"box"|"sphere", "placement": 4x4, "size": [3] | "radius"}]
               (fixed to the universe; every robot geometry is checked against each)
    self_pairs: [[geometry name, geometry name], ...]  robot self pairs to check
    options:   RRTPlannerOptions keywords (max_step_size, max_connection_dist, ...)

OUT.npz: `status` (K,) 0 solved, 1 no path within the time, 2 start or goal in collision;
`ms` (K,) wall time of RRTPlanner.plan; `counts` (K,) waypoints per path and `waypoints`
(sum counts, nq) the paths one after the other.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import time
from pathlib import Path

import numpy as np

SOLVED, NO_PATH, END_IN_COLLISION = 0, 1, 2


def _obstacle(spec: dict, arrays: dict):
    import coal
    import pinocchio as pin

    kind = spec["kind"]
    if kind == "mesh":
        bvh = coal.BVHModelOBBRSS()
        vertices = np.ascontiguousarray(arrays[f"{spec['name']}.vertices"], dtype=float)
        faces = np.ascontiguousarray(arrays[f"{spec['name']}.faces"], dtype=np.int64)
        bvh.beginModel(len(faces), len(vertices))
        bvh.addVertices(vertices)
        bvh.addTriangles(faces)
        bvh.endModel()
        shape = bvh
    elif kind == "box":
        shape = coal.Box(*map(float, spec["size"]))
    elif kind == "sphere":
        shape = coal.Sphere(float(spec["radius"]))
    else:
        raise ValueError(f"unknown obstacle kind {kind!r}")
    return pin.GeometryObject(spec["name"], 0, pin.SE3(np.asarray(spec["placement"], float)), shape)


def build_models(meta: dict, arrays: dict):
    """The model and its collision model with every pair the query checks."""
    import pinocchio as pin

    robot = meta["robot"]
    if robot.get("pyroboplan_panda"):
        from pyroboplan.models.panda import add_object_collisions, add_self_collisions, load_models

        model, collision, visual = load_models()
        add_self_collisions(model, collision)
        add_object_collisions(model, collision, visual)
    else:
        model, collision, _ = pin.buildModelsFromUrdf(robot["urdf"], package_dirs=robot["package_dirs"])
        names = [g.name for g in collision.geometryObjects]
        for a, b in meta.get("self_pairs", []):
            collision.addCollisionPair(pin.CollisionPair(names.index(a), names.index(b)))
        robot_ids = range(len(names))
        for spec in meta.get("obstacles", []):
            k = collision.addGeometryObject(_obstacle(spec, arrays))
            for i in robot_ids:
                collision.addCollisionPair(pin.CollisionPair(i, k))
    # Locked joints keep their value through limits [value, value]: pyroboplan samples within the
    # limits and interpolates linearly. (pinocchio 4.0's buildReducedModel with a geometry model
    # crashed here now and then.)
    index = []
    for name, value in (robot.get("locked") or {}).items():
        i = model.joints[model.getJointId(name)].idx_q
        model.lowerPositionLimit[i] = model.upperPositionLimit[i] = value
        index.append(i)
    free = [i for i in range(model.nq) if i not in index]
    return model, collision, free


def run(job: Path, out: Path) -> None:
    import pinocchio as pin
    from pyroboplan.planning.rrt import RRTPlanner, RRTPlannerOptions

    arrays = dict(np.load(job, allow_pickle=False))
    meta = json.loads(str(arrays.pop("meta")))
    model, collision, free = build_models(meta, arrays)
    q0 = pin.neutral(model)
    for i in range(model.nq):
        if i not in free:
            q0[i] = model.lowerPositionLimit[i]
    planner = RRTPlanner(model, collision, options=RRTPlannerOptions(**meta["options"]))
    status, ms, counts, waypoints = [], [], [], []
    for start, goal in zip(arrays["starts"], arrays["goals"], strict=True):
        a, b = q0.copy(), q0.copy()
        a[free], b[free] = start, goal
        with contextlib.redirect_stdout(io.StringIO()):  # it prints its progress
            t0 = time.perf_counter()
            path = planner.plan(a, b)
            elapsed = time.perf_counter() - t0
        ms.append(1e3 * elapsed)
        if path is None:
            status.append(END_IN_COLLISION)
            counts.append(0)
        elif len(path) == 0:
            status.append(NO_PATH)
            counts.append(0)
        else:
            status.append(SOLVED)
            counts.append(len(path))
            waypoints.extend(np.asarray(q, float)[free] for q in path)
    np.savez(out, status=np.array(status), ms=np.array(ms), counts=np.array(counts),
             waypoints=np.array(waypoints).reshape(-1, len(free)))


def panda_obstacles() -> list[dict]:
    """The obstacles pyroboplan's Panda example adds (add_object_collisions), as specs."""
    import coal
    from pyroboplan.models.panda import add_object_collisions, load_models

    model, collision, visual = load_models()
    before = len(collision.geometryObjects)
    add_object_collisions(model, collision, visual)
    out = []
    for g in list(collision.geometryObjects)[before:]:
        spec = {"name": g.name, "placement": g.placement.homogeneous.tolist()}
        if isinstance(g.geometry, coal.Box):
            spec |= {"kind": "box", "size": (2.0 * np.asarray(g.geometry.halfSide)).tolist()}
        elif isinstance(g.geometry, coal.Sphere):
            spec |= {"kind": "sphere", "radius": float(g.geometry.radius)}
        else:
            raise TypeError(f"obstacle {g.name}: unexpected shape {type(g.geometry).__name__}")
        out.append(spec)
    return out


if __name__ == "__main__":
    if sys.argv[1:] == ["--panda-obstacles"]:
        print(json.dumps(panda_obstacles()))
    else:
        run(Path(sys.argv[1]), Path(sys.argv[2]))
