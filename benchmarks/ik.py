"""IK benchmark: tendonplan's tension-feasible IK against the paper's closed form and pyroboplan.

    .venv/bin/python benchmarks/ik.py [--targets 1000] [--restarts 20] [--no-scene] [--interpreted]

Targets are probe poses (tip position and approach) of random configurations of the paper arm that
pass our checks: within limits, σmin >= 0.06 + margin, tension-feasible under gravity. Reported:

* ours: success rate, median and 95th-percentile solve time;
* the paper's hierarchical IK (α on a grid, φ = ψ = 0, 16 swivel values, position only): how many
  of its answers are tension-infeasible, singular, or miss the approach;
* pyroboplan's differential IK on the exported URDF, run in its own venv (benchmarks/.venv-peers,
  made from benchmarks/requirements-peers.txt on first use) with random restarts; its time to a
  *valid* answer is the time until its first answer that passes our checks. pyroboplan needs a full
  pose, so it gets the true roll of the sampled configuration (a help it gets and we do not).

Scene variant: the built-in `rect` tunnel, carrier at (5, 0, 0): viewpoint targets (tip 3 cm off a
jacket, probe along the inward normal, 16 sectors, 5 cm steps along each cable within 0.7 m of
the base) kept when a library pose comes within 0.1 m (tip, plus 0.3 m per radian of axis). Ours
with clearance rows against the same IK without them whose answer is then checked by coal (the
obvious alternative: solve, then reject). The exact coal check is the verdict for both.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from tendonplan.plan.ik import IKParams, IKSolver
    from tendonplan.robot import Robot
    from tendonplan.scene import CarrierPose, Scene

HERE = Path(__file__).resolve().parent
PEERS = HERE / ".venv-peers"
PEERS_PYTHON = PEERS / "bin" / "python"


# --- pyroboplan worker (runs in the peers venv: only pinocchio and pyroboplan imported) -----------


def pyroboplan_worker(urdf: Path, tip: str, job: Path, out: Path, restarts: int, seed: int) -> None:
    """Differential IK from `restarts` random starts per target; every success with its time."""
    import pinocchio as pin
    from pyroboplan.ik.differential_ik import DifferentialIk, DifferentialIkOptions

    model = pin.buildModelFromUrdf(str(urdf))
    data = np.load(job)
    options = DifferentialIkOptions(
        max_iters=200,
        max_retries=0,
        max_translation_error=1e-3,
        max_rotation_error=np.radians(2.0) / 2,
        damping=1e-3,
    )
    ik = DifferentialIk(model, options=options)
    rng = np.random.default_rng(seed)
    answers, times, owner = [], [], []
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    for k, (R, p) in enumerate(zip(data["rotations"], data["positions"], strict=True)):
        target = pin.SE3(R, p)
        elapsed = 0.0
        for _ in range(restarts):
            q0 = rng.uniform(lo, hi)
            t0 = time.perf_counter()
            q = ik.solve(tip, target, init_state=q0)
            elapsed += time.perf_counter() - t0
            if q is not None:
                answers.append(q)
                times.append(elapsed)
                owner.append(k)
        answers.append(np.full(model.nq, np.nan))  # sentinel: total time spent on target k
        times.append(elapsed)
        owner.append(-1 - k)
    np.savez(out, q=np.array(answers), t=np.array(times), owner=np.array(owner))


# --- main (runtime venv) --------------------------------------------------------------------------


def _peers_venv() -> Path:
    if not PEERS_PYTHON.exists():
        subprocess.run([sys.executable, "-m", "venv", str(PEERS)], check=True)
        subprocess.run(
            [str(PEERS_PYTHON), "-m", "pip", "install", "-q", "-r", str(HERE / "requirements-peers.txt")],
            check=True,
        )
    return PEERS_PYTHON


def _targets(ik: IKSolver, n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Tip positions, approaches and tip rotations of n random valid configurations."""
    P, D, R = [], [], []
    while len(P) < n:
        q = ik.robot.random_q(1, rng)[0]
        st = ik.robot.state(q)
        if ik.check(q, st.tip_position, st.probe_axis)[0]:
            P.append(st.tip_position)
            D.append(st.probe_axis)
            R.append(st.world_T_tip.rotation)
    return np.array(P), np.array(D), np.array(R)


def _pct(x: float) -> str:
    return f"{100.0 * x:.1f} %"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--targets", type=int, default=1000)
    parser.add_argument("--restarts", type=int, default=20, help="pyroboplan starts per target")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-pyroboplan", action="store_true")
    parser.add_argument("--no-scene", action="store_true", help="skip the rect-tunnel variant")
    parser.add_argument("--interpreted", action="store_true",
                        help="run the NLP interpreted (as on a machine without a C compiler)")
    parser.add_argument(
        "--pyroboplan-worker", nargs=4, metavar=("URDF", "TIP", "JOB", "OUT"), help=argparse.SUPPRESS
    )
    args = parser.parse_args()
    if args.pyroboplan_worker:
        urdf, tip, job, out = args.pyroboplan_worker
        pyroboplan_worker(Path(urdf), tip, Path(job), Path(out), args.restarts, args.seed)
        return 0

    from tendonplan.plan.ik import IKParams, IKSolver, _batch_verdict
    from tendonplan.robot import PaperArmParams, export_paper_arm, paper_arm_robot
    from tendonplan.robot.paper_ik import hierarchical_ik

    params = PaperArmParams()
    robot = paper_arm_robot(params)
    ik_params = IKParams(compile=not args.interpreted)
    t0 = time.perf_counter()
    ik = IKSolver(robot, ik_params)
    build_s = time.perf_counter() - t0
    prm = ik.params
    rng = np.random.default_rng(args.seed)
    P, D, R = _targets(ik, args.targets, rng)

    # Ours.
    results = [ik.solve(p, d) for p, d in zip(P, D, strict=True)]
    ours_ms = np.array([r.solve_ms for r in results])
    ours_ok = np.array([r.solved for r in results])
    statuses: dict[str, int] = {}
    for r in results:
        statuses[r.status] = statuses.get(r.status, 0) + 1

    # The paper's closed form: α grid, φ = ψ = 0, 16 swivel values; position only.
    alphas = np.radians([-90.0, -45.0, 45.0, 90.0])
    sols, paper_ms, first_valid = [], [], 0
    for p, d in zip(P, D, strict=True):
        t1 = time.perf_counter()
        found = []
        for a in alphas:
            found += hierarchical_ik(params, p, float(a)).solutions
        paper_ms.append((time.perf_counter() - t1) * 1000.0)
        if found:
            v = _batch_verdict(robot, ik._batch, np.array(found))
            cos = np.clip(np.einsum("ij,j->i", v.axes, d), -1.0, 1.0)
            ok_axis = np.degrees(np.arccos(cos)) <= prm.angle_tol_deg
            ok_sigma = v.sigma_min >= prm.sigma_threshold
            ok_t = v.margin_n >= 0.0
            sols.append(np.stack([ok_sigma, ok_t, ok_axis], axis=1))
            first_valid += bool(ok_sigma[0] and ok_t[0])
    S = np.concatenate(sols) if sols else np.zeros((0, 3), bool)

    # pyroboplan.
    pyro = None
    if not args.no_pyroboplan:
        python = _peers_venv()
        with tempfile.TemporaryDirectory() as tmp:
            urdf, _ = export_paper_arm(params, tmp)
            job, out = Path(tmp) / "job.npz", Path(tmp) / "out.npz"
            np.savez(job, positions=P, rotations=R)
            subprocess.run(
                [
                    str(python),
                    __file__,
                    "--restarts",
                    str(args.restarts),
                    "--seed",
                    str(args.seed),
                    "--pyroboplan-worker",
                    str(urdf),
                    robot.tip_frame,
                    str(job),
                    str(out),
                ],
                check=True,
            )
            pyro = dict(np.load(out))
        valid_ms = np.full(len(P), np.inf)
        total_ms = np.zeros(len(P))
        answered = np.zeros(len(P), bool)
        checked_ms = np.zeros(len(P))  # our checks of its answers, charged to it
        for q_u, t, k in zip(pyro["q"], pyro["t"], pyro["owner"], strict=True):
            if k < 0:
                total_ms[-1 - k] = t * 1000.0
                continue
            if np.isfinite(valid_ms[k]):
                continue
            answered[k] = True
            t1 = time.perf_counter()
            ok = ik.check(robot.from_urdf_values(q_u), P[k], D[k])[0]
            checked_ms[k] += (time.perf_counter() - t1) * 1000.0
            if ok:
                valid_ms[k] = t * 1000.0 + checked_ms[k]
        pyro_ok = np.isfinite(valid_ms)
        # Time to a valid answer: infinite when none came within the restarts.
        pyro_time = valid_ms
        pyro_spent = np.where(pyro_ok, valid_ms, total_ms + checked_ms)

    n = len(P)
    print(
        f"\npaper arm, {n} targets from the valid workspace (limits, σmin >= "
        f"{prm.sigma_required:g}, tension margin >= {prm.tension_margin_n:g} N); "
        f"IK build {build_s:.2f} s, compiled NLP: {ik.compiled}"
    )
    print(f"{'method':<44}{'valid answers':>14}{'median ms':>11}{'p95 ms':>9}")
    print(
        f"{'tendonplan IK (IPOPT, tensions, σmin)':<44}{_pct(ours_ok.mean()):>14}"
        f"{np.median(ours_ms):>11.2f}{np.percentile(ours_ms, 95, method='inverted_cdf'):>9.2f}"
    )
    print(
        f"{'paper closed form, first answer':<44}{_pct(first_valid / n):>14}"
        f"{np.median(paper_ms):>11.2f}{np.percentile(paper_ms, 95, method='inverted_cdf'):>9.2f}"
    )
    if pyro is not None:
        print(
            f"{f'pyroboplan diff. IK, <= {args.restarts} restarts':<44}{_pct(pyro_ok.mean()):>14}"
            f"{np.median(pyro_time):>11.2f}{np.percentile(pyro_time, 95, method='inverted_cdf'):>9.2f}"
        )
    print(f"\nours by status: {statuses}")
    print(
        f"paper closed form: {len(S)} answers (4 α x 16 γ, position only): "
        f"{_pct(1 - S[:, 1].mean())} tension-infeasible, {_pct(1 - S[:, 0].mean())} singular "
        f"(σmin < {prm.sigma_threshold:g}), {_pct((~S[:, 0] | ~S[:, 1]).mean())} either; "
        f"{_pct(1 - S[:, 2].mean())} miss the approach by > {prm.angle_tol_deg:g}°"
    )
    if pyro is not None:
        solved_median = np.median(pyro_time[pyro_ok]) if pyro_ok.any() else np.inf
        both = pyro_ok & ours_ok
        ratio = np.median(pyro_time[both]) / np.median(ours_ms[both]) if both.any() else np.inf
        print(
            f"pyroboplan: any answer for {_pct(answered.mean())} of targets, a valid one for "
            f"{_pct(pyro_ok.mean())}; time to a valid answer: median {np.median(pyro_time):.2f} "
            f"ms over all targets (inf = none), {solved_median:.2f} ms over those it solved; "
            f"on targets both solved, median pyroboplan / ours = {ratio:.2f}x; total time "
            f"{pyro_spent.sum() / 1000:.1f} s vs ours {ours_ms.sum() / 1000:.1f} s "
            f"({pyro_spent.sum() / ours_ms.sum():.1f}x)"
        )
    if not args.no_scene:
        scene_variant(robot, ik_params)
    return 0


def _viewpoints(scene: Scene, ik: IKSolver, base: CarrierPose) -> list[tuple[np.ndarray, np.ndarray]]:
    """Viewpoints near the seed library's poses (see the module docstring)."""
    from tendonplan.plan.targets import point_on, ring

    out = []
    for cable in scene.cables:
        for s_m in np.arange(0.0, cable.length_m, 0.05):
            if abs(point_on(cable, s_m)[0][0] - base.x) > 0.7:
                continue
            for vp in ring(cable, s_m, sectors=16):
                if ik.seed_gap(vp.position, vp.approach) <= 0.1:
                    out.append((vp.position, vp.approach))
    return out


def scene_variant(robot: Robot, ik_params: IKParams) -> None:
    from tendonplan.plan.ik import IKSolver
    from tendonplan.scene import CarrierPose, CollisionWorld, Scene, build_scene

    base = CarrierPose(5.0, 0.0, 0.0)
    built = build_scene("rect")
    scene = Scene("rect", Path("rect"), "mesh", built.cables, built.corridor, mesh=built.structure)
    arm, world = CollisionWorld.on_carrier(robot, scene, base)
    t0 = time.perf_counter()
    ours = IKSolver(arm, ik_params, collision=world)
    build_s = time.perf_counter() - t0
    plain = IKSolver(arm, ik_params)
    targets = _viewpoints(scene, plain, base)
    rows = []
    for p, d in targets:
        a = ours.solve(p, d)
        t1 = time.perf_counter()
        b = plain.solve(p, d)
        b_free = b.solved and not world.collides(b.q)
        b_ms = (time.perf_counter() - t1) * 1000.0
        assert not a.solved or not world.collides(a.q)
        rows.append((a.status, a.solve_ms, b.status, b_free, b_ms))
    status = np.array([str(r[0]) for r in rows])
    ours_ms = np.array([r[1] for r in rows])
    plain_status = np.array([r[2] for r in rows])
    plain_free = np.array([r[3] for r in rows])
    plain_ms = np.array([r[4] for r in rows])
    ok = status == "solved"
    attainable = ok | plain_free
    n = len(rows)
    print(
        f"\nscene variant: rect, carrier (5, 0, 0), {n} viewpoint targets; IK build "
        f"{build_s:.2f} s, compiled NLP: {ours.compiled}, {len(ours._clearance.sections)} link "
        f"sections x {ours._clearance.slots} plane slots"
    )
    print(f"{'method':<44}{'collision-free':>15}{'median ms':>11}{'p95 ms':>9}")
    for name, good, ms in (
        ("tendonplan IK with clearance rows", ok, ours_ms),
        ("same IK without them, then coal", plain_free, plain_ms),
    ):
        p95 = np.percentile(ms, 95, method="inverted_cdf")
        print(f"{name:<44}{_pct(good.mean()):>15}{np.median(ms):>11.2f}{p95:>9.2f}")
    print(
        f"ours solved {ok.sum()} of {attainable.sum()} targets that either method reached collision-"
        f"free ({_pct(ok.sum() / max(attainable.sum(), 1))}); median on those "
        f"{np.median(ours_ms[ok]):.2f} ms vs {np.median(plain_ms[ok]):.2f} ms without clearance rows (ratio "
        f"{np.median(ours_ms[ok]) / np.median(plain_ms[ok]):.2f}x)"
    )
    counts = {str(s): int((status == s).sum()) for s in dict.fromkeys(status)}
    print(f"ours by status: {counts}")
    collided = (plain_status == "solved") & ~plain_free
    print(
        f"without clearance rows {collided.sum()} answers were valid but collided; ours on those: "
        f"{ {str(s): int((status[collided] == s).sum()) for s in dict.fromkeys(status[collided])} }"
    )


if __name__ == "__main__":
    sys.exit(main())
