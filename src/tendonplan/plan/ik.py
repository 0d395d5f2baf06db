"""Cable-tension-feasible inverse kinematics: one IPOPT NLP over the coordinates q and tensions T.

For a probe target (tip position p*, approach direction d, optional tip force F) find q with

    tip(q) = p*,  z_tip(q) ∥ d (roll free),  lower ≤ q ≤ upper,
    J_Lᵀ(q) T + ∇V(q) - Jᵀ(q) F = 0,  T_min + s ≤ T ≤ T_max - s,  s ≥ margin,
    J Jᵀ - σ² I ⪰ 0   (σ = σ_threshold + σ_margin),

(the statics rows as `statics.balance_system` writes them: at a ball joint, torques about its
centre, which stay full rank at θb = 0) and, with a scene, every link section above the tangent
planes of the nearby obstacles by its clearance (plan/ik_clearance.py), maximising the tension
margin s while staying close to a seed posture. The NLP itself, with the approach and the
singular-value bound written as smooth full-rank rows, is built in plan/ik_nlp.py.

The NLP is written in the arm's base frame, with gravity in that frame a parameter: the carrier
pose only turns the target, approach, force and gravity into the base frame, so one NLP (one
compiled library, cached on disk) serves every pose (`IKSolver.set_base`). The seeds are
sampled once per base-frame gravity, that is per tilt (plan/ik_seeds.py); the parameters and the
re-check are plan/ik_params.py and plan/ik_verdict.py.

The NLP is built once per IKSolver; targets, approach, force and seed are parameters, and the
diagnosis of a failure (plan/ik_diagnose.py) only changes constraint bounds: relax the tensions
(s free), then the singular-value bound, then solve for the closest reachable pose (with a scene,
the clearance rows go first: a valid pose without them that collides is the "collision" verdict;
when no start reached the target, the closest-reach solve goes first and a miss ends it).
Every answer is re-checked independently (Pinocchio FK, SVD, the exact statics test, coal against
the scene) before it is called solved. Before any IPOPT run, the first given start (the seed)
is moved onto the target by Newton steps (plan/ik_project.py); if that same re-check accepts it,
it is the answer and IPOPT does not run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from tendonplan.errors import UserInputError
from tendonplan.interrupts import raise_if_interrupted
from tendonplan.plan.ik_clearance import OBSTACLES
from tendonplan.plan.ik_diagnose import diagnose_failure
from tendonplan.plan.ik_nlp import IKProblem, perpendicular_basis
from tendonplan.plan.ik_params import IPOPT_OPTIONS, IKParams
from tendonplan.plan.ik_project import project_tip
from tendonplan.plan.ik_seeds import SeedLibraries, SeedLibrary, _batch_verdict
from tendonplan.plan.ik_verdict import (
    MAX_TIP_FORCE_N,
    STATICS_TOL_N_M,
    STATUSES,
    UNDIAGNOSED,
    IKResult,
    _Check,
    _judge,
    _measure,
    _Target,
    _target_of,
    angle_limit_deg,
    pose_verdict,
)
from tendonplan.robot.batch import BatchKinematics
from tendonplan.robot.model import Robot
from tendonplan.robot.statics import balance_system

if TYPE_CHECKING:
    from tendonplan.scene.collision import CarrierPose, CollisionWorld

# Re-exported: the IK's public names live in plan/ik_*.py, split by concept.
__all__ = [
    "IPOPT_OPTIONS",
    "MAX_TIP_FORCE_N",
    "STATICS_TOL_N_M",
    "STATUSES",
    "UNDIAGNOSED",
    "IKParams",
    "IKResult",
    "IKSolver",
    "SeedLibrary",
    "_batch_verdict",
    "angle_limit_deg",
    "pose_verdict",
]

class IKSolver:
    """Tension-feasible, non-singular IK for one Robot; the IPOPT solver is built once and reused."""

    def __init__(
        self,
        robot: Robot,
        params: IKParams | None = None,
        collision: CollisionWorld | None = None,
    ) -> None:
        """`collision`, a scene world for this robot at its carrier pose (the robot's mount),
        adds clearance rows to the NLP and gives the exact verdict on every answer.

        The NLP is written in the arm's base frame with gravity a parameter, so `set_base`
        moves the solver (robot and world) to another carrier pose without building anything
        again: the compiled NLP is shared by every pose (and cached on disk), the seed library
        by every pose with the same tilt.

        A robot with closed-form seeds (`robot.analytic_seeds`, the paper arm's hierarchical IK)
        gets them as starts after the nearest library sample."""
        self.robot = robot
        self.collision = collision
        self._base: CarrierPose | None = collision.base if collision is not None else None
        self.params = params or IKParams()
        self.n = robot.nq
        self.m = len(robot.cables) if robot.cables is not None else 0
        self._batch = BatchKinematics(robot)
        self._libraries = SeedLibraries(self.params)
        self._nlp = IKProblem(robot, self.params, scene=collision is not None)
        self._clearance = self._nlp.clearance
        self.compiled = self._nlp.compiled

    @property
    def library(self) -> SeedLibrary:
        """The seed library for the current carrier pose's gravity (base frame)."""
        return self._libraries.for_robot(self.robot, self._batch)

    def seed_gap(self, target: np.ndarray, approach: np.ndarray) -> float:
        """How far a probe pose (world) is from the nearest seed-library pose: tip metres plus
        `seed_direction_m` per unit of axis chord (a cheap screen of hopeless targets)."""
        base = self._in_base(_target_of(target, approach, None))
        return self.library.gap(base.position, base.approach)

    def set_base(self, pose: CarrierPose) -> None:
        """Move the solver to another carrier pose: the robot's mount, gravity and the world.

        A pose outside the scene's corridor or mast range raises CarrierPoseError (the world
        refuses it) and leaves the solver where it was. The pose it stands at already costs
        nothing (callers move it before every call)."""
        if pose == self._base:
            return
        if self.collision is not None:
            self.collision.set_base(pose)
        self.robot = self.robot.with_mount(pose.se3())
        self._batch = BatchKinematics(self.robot)
        self._base = pose

    # --- public API -------------------------------------------------------------------------

    def solve(
        self,
        target: np.ndarray | list[float],
        approach: np.ndarray | list[float],
        force: np.ndarray | list[float] | None = None,
        seed: np.ndarray | None = None,
        acceptance_deg: float = 0.0,
        diagnose: bool = True,
        more_seeds: Sequence[np.ndarray] = (),
        joint_box: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> IKResult:
        """IK for a probe tip `target` (world, m) pointing along `approach` (world, any length).

        `force` is the external force on the tip (world, N); `seed` a posture to start from and
        stay close to (e.g. the previous viewpoint's answer); `more_seeds` are tried after it and
        before the closed form and the seed library (e.g. valid, collision-free configurations
        sampled near the pose). Before any IPOPT run the first `projected_starts` of the given
        starts (the seed, then `more_seeds`) are moved onto the target by Newton steps
        (plan/ik_project.py): the first such pose the re-check accepts is the answer, with no
        IPOPT start (from the seed, the least change from it). `acceptance_deg` > 0 is the
        sensor's acceptance cone: the probe axis z need only satisfy dᵀz ≥ cos θ, one inequality
        in place of the two equalities of the exact approach. `diagnose=False` skips the
        diagnosis of a failure (the relaxed solves, most of a failure's cost): the status is then
        the verdict on the best pose the starts found, for callers that only need to know
        whether it is reachable. `joint_box` = (lower, upper) narrows the joint limits for this
        call (rad, within the robot's): the answer lies in it, e.g. on one side of a barrier that
        no motion crosses (plan/barriers.py), and so do the starts. Malformed input (wrong size,
        non-finite, zero approach, a box outside the limits) raises UserInputError; every solver
        outcome is an IKResult.
        """
        t0 = time.perf_counter()
        tgt = self._validated(target, approach, force, acceptance_deg)
        if joint_box is not None:
            tgt = replace(tgt, joint_box=self._checked_box(joint_box))
        distance = math.hypot(*(tgt.position - self.robot.mount.translation))  # no overflow at 1e300
        if not distance <= self.robot.reach_m:  # no seed, no NLP: nothing near can get there
            return self._result("unreachable", f"the target is {distance:.4g} m from the arm base; no "
                                f"point of the arm gets farther than {self.robot.reach_m:.4g} m",
                                None, t0, 0, 0)
        given_starts = ([] if seed is None else [seed]) + list(more_seeds)
        projected = self._projected(tgt, given_starts[: self.params.projected_starts])
        if projected is not None:
            return self._result("solved", "", projected, t0, 0, 0)
        seeds = self._seeds(tgt, seed, more_seeds)
        given = (seed is not None) + len(more_seeds)
        best: _Check | None = None
        colliding: _Check | None = None
        starts = iterations = 0
        blocked = False
        tried = 0
        while tried < min(len(seeds), self.params.max_starts):
            if tried == max(1, given) and self.robot.analytic_seeds is not None:
                # The given seeds (or the nearest sample) did not lead to a solution: the closed
                # form goes next. (The list grows in place, so the loop runs over it by index.)
                seeds[tried:tried] = self._analytic_seeds(tgt)
            q0 = seeds[tried]
            tried += 1
            planes, blocked = self._start_planes(tgt, q0)
            # A target that leaves the probe too close to the scene needs no clearance rows to
            # fail: the first valid pose found without them says "collision" and where.
            check, runs, its = self._start(tgt, q0, None if blocked else planes, blocked)
            starts, iterations = starts + runs, iterations + its
            if check is None:
                continue
            best = best or check
            if self._valid(check):
                return self._result("solved", "", check, t0, starts, iterations)
            if self._pose_verdict(check)[0] == "solved":
                colliding = colliding or check
                if blocked:
                    break
        if blocked and colliding is not None:
            status, reason = self._verdict(colliding, "the target leaves the probe's end too close "
                                           "to the scene; a valid pose there collides")
            return self._result(status, reason, colliding, t0, starts, iterations)
        if not diagnose:
            found = colliding or best
            if found is None:
                return self._result("solver-failure", f"{UNDIAGNOSED}: IPOPT returned no usable point",
                                    None, t0, starts, iterations)
            status, reason = self._verdict(found)
            return self._result(status, f"{UNDIAGNOSED}: at the best pose found: {reason}", found, t0,
                                starts, iterations)
        status, reason, check, extra_starts, extra_its = diagnose_failure(self, tgt, seeds, best, colliding)
        return self._result(status, reason, check, t0, starts + extra_starts, iterations + extra_its)

    def diagnose(
        self,
        prior: IKResult,
        target: np.ndarray | list[float],
        approach: np.ndarray | list[float],
        force: np.ndarray | list[float] | None = None,
        acceptance_deg: float = 0.0,
        closest_first: bool = True,
    ) -> IKResult:
        """The diagnosis of `prior`, a failure `solve(..., diagnose=False)` gave for this target
        from the solver's current carrier pose, without running its starts again.

        A prior whose best pose is valid but collides is the "collision" verdict at once (what
        `solve` would conclude from it); otherwise the relaxed solves of plan/ik_diagnose.py run,
        from that pose first, then the closed form and the seed library. A prior that is solved
        or already diagnosed is returned as it is. Its time and counts include the prior's.
        `closest_first=False` runs the whole ladder (plan/ik_diagnose.py), for comparison."""
        if prior.solved or not prior.reason.startswith(UNDIAGNOSED):
            return prior
        t0 = time.perf_counter()
        tgt = self._validated(target, approach, force, acceptance_deg)
        best = None if prior.q is None else self._check(prior.q, tgt)
        valid_colliding = best is not None and best.colliding and self._pose_verdict(best)[0] == "solved"
        colliding = best if valid_colliding else None
        seeds = self._seeds(tgt, prior.q)
        if self.robot.analytic_seeds is not None:  # after the given seed, as in `solve`
            seeds[1:1] = self._analytic_seeds(tgt)
        status, reason, check, starts, iterations = diagnose_failure(self, tgt, seeds, best, colliding,
                                                                     closest_first)
        return self._result(status, reason, check, t0 - prior.solve_ms / 1000.0, prior.starts + starts,
                            prior.iterations + iterations)

    def check(
        self, q: np.ndarray, target: np.ndarray, approach: np.ndarray, force: np.ndarray | None = None,
        acceptance_deg: float = 0.0,
    ) -> tuple[bool, str]:
        """Independent verdict on a configuration for a target: (valid, reason if not)."""
        tgt = self._validated(target, approach, force, acceptance_deg)
        c = self._check(np.asarray(q, float), tgt)
        return self._valid(c), self._verdict(c)[1]

    # --- internals --------------------------------------------------------------------------

    def _validated(self, target: Any, approach: Any, force: Any, acceptance_deg: float = 0.0) -> _Target:
        world = self.collision
        if world is not None and not self.robot.mount.isApprox(world.base.se3(), 1e-9):
            raise ValueError(  # a programming error, not a user's: the two frames must be one
                "the robot's mount and the collision world's carrier pose differ; build both "
                "with CollisionWorld.on_carrier(robot, scene, pose)"
            )
        return _target_of(target, approach, force, acceptance_deg)

    def _checked_box(self, box: tuple[Any, Any]) -> tuple[np.ndarray, np.ndarray]:
        lower = self.robot.check_q(box[0], "joint_box lower")
        upper = self.robot.check_q(box[1], "joint_box upper")
        if not (np.all(lower <= upper) and np.all(lower >= self.robot.lower - 1e-12)
                and np.all(upper <= self.robot.upper + 1e-12)):
            raise UserInputError("joint_box must lie within the robot's joint limits, lower <= upper")
        return np.maximum(lower, self.robot.lower), np.minimum(upper, self.robot.upper)

    def _limits(self, tgt: _Target) -> tuple[np.ndarray, np.ndarray]:
        """The joint limits of one call: the robot's, or the target's narrower box."""
        return tgt.joint_box if tgt.joint_box is not None else (self.robot.lower, self.robot.upper)

    def _in_base(self, tgt: _Target) -> _Target:
        """The target, approach and force in the arm's base frame (the NLP's frame)."""
        M = self.robot.mount
        R = M.rotation
        return replace(tgt, position=R.T @ (tgt.position - M.translation), approach=R.T @ tgt.approach,
                       force=R.T @ tgt.force)

    def _seeds(self, tgt: _Target, seed: np.ndarray | None,
               more: Sequence[np.ndarray] = ()) -> list[np.ndarray]:
        lower, upper = self._limits(tgt)
        given = ([] if seed is None else [seed]) + list(more)
        seeds = [np.clip(self.robot.check_q(q, "seed"), lower, upper) for q in given]
        k = self.params.max_starts + self.params.diagnose_starts
        # In a scene, look further and start from the collision-free samples first; in a box,
        # from the samples inside it first (clipped, the others start on its faces).
        base = self._in_base(tgt)
        near = self.library.nearest(base.position, base.approach, 3 * k if self.collision else k)
        library = self._free_first([self.library.q[i] for i in near])
        if tgt.joint_box is not None:
            outside = [not np.all((q >= lower) & (q <= upper)) for q in library]
            library = [np.clip(library[i], lower, upper) for i in np.argsort(outside, kind="stable")]
        seeds += library[:k]
        if not seeds:
            seeds.append((lower + upper) / 2.0)
        return seeds

    def _projected(self, tgt: _Target, starts: Sequence[np.ndarray]) -> _Check | None:
        """The first of `starts` that Newton steps move onto the target into a valid,
        collision-free pose (plan/ik_project.py), checked like an IPOPT answer; else None."""
        lower, upper = self._limits(tgt)
        for q0 in starts:
            q = project_tip(self.robot, self.robot.check_q(q0, "seed"), tgt.position, lower, upper,
                            self.params.position_tol_m)
            if q is not None and self._valid(check := self._check(q, tgt)):
                return check
        return None

    def _analytic_seeds(self, tgt: _Target) -> list[np.ndarray]:
        """Closed-form candidates, the valid ones first, by tension margin then σmin."""
        robot, base = self.robot, self._in_base(tgt)
        lower, upper = self._limits(tgt)
        Q = robot.analytic_seeds(
            base.position,
            base.approach,
            lower,
            upper,
            phis=np.linspace(lower[1], upper[1], 5),
            psis=np.linspace(lower[5], upper[5], 3),
        )
        if not len(Q):
            return []
        v = _batch_verdict(robot, self._batch, Q)
        ok = (v.sigma_min >= self.params.sigma_required) & (v.margin_n >= self.params.tension_margin_n)
        order = np.lexsort((-v.sigma_min, -np.minimum(v.margin_n, 1e6), ~ok))
        return self._free_first([Q[i] for i in order])[: self.params.max_starts]

    def _free_first(self, Q: list[np.ndarray]) -> list[np.ndarray]:
        """The collision-free configurations first, each group in its given order."""
        if self.collision is None or not Q:
            return Q
        hit = self.collision.collides_many(np.array(Q))
        return [Q[i] for i in np.argsort(hit, kind="stable")]

    def _start_planes(self, tgt: _Target, q0: np.ndarray) -> tuple[np.ndarray | None, bool]:
        """Planes for one start (slots (S, K, 4)): the links at the seed, the tip's at the
        target; and whether the target itself leaves the probe too close to the scene."""
        rows = self._clearance
        if rows is None or self.collision is None:
            return None, False
        planes = rows.inactive()
        tip = rows.tip_joint_at(self.robot, tgt.position, tgt.approach, q0)
        first, blocked = rows.planes(self.collision, q0, self.params.clearance_buffer_m, tip)
        planes[:, :OBSTACLES] = first
        return planes, blocked < 0.0

    def _add_planes(self, planes: np.ndarray, rnd: int, q: np.ndarray) -> None:
        assert self._clearance is not None and self.collision is not None
        new, _ = self._clearance.planes(self.collision, q, self.params.clearance_buffer_m)
        planes[:, rnd * OBSTACLES : (rnd + 1) * OBSTACLES] = new

    def _start(
        self, tgt: _Target, q0: np.ndarray, planes: np.ndarray | None, blocked: bool
    ) -> tuple[_Check | None, int, int]:
        """One start from q0: (last answer checked or None, IPOPT runs, iterations).

        While the answer is valid but collides, the planes seen from it fill the next slots
        and IPOPT goes on from it (`clearance_rounds` in all)."""
        relax = ("clearance",) if blocked else ()
        rounds = self.params.clearance_rounds if planes is not None else 1
        check, q_start, iterations = None, q0, 0
        for rnd in range(rounds):
            q, its = self._run(tgt, q_start, q0, relax, planes=planes)
            iterations += its
            if q is None:
                return check, rnd + 1, iterations
            check = self._check(q, tgt)
            if rnd + 1 == rounds or not check.colliding or self._pose_verdict(check)[0] != "solved":
                return check, rnd + 1, iterations
            assert planes is not None
            self._add_planes(planes, rnd + 1, q)
            q_start = q
        return check, rounds, iterations

    def _run(
        self,
        tgt: _Target,
        q0: np.ndarray,
        q_seed: np.ndarray,
        relax: tuple[str, ...] = (),
        reach: bool = False,
        planes: np.ndarray | None = None,
    ) -> tuple[np.ndarray | None, int]:
        """One IPOPT start; `relax` names constraint groups to drop, `planes` are the clearance
        planes (none: every clearance row holds). Returns (q or None, iterations)."""
        base = self._in_base(tgt)
        u, w = perpendicular_basis(base.approach)
        # The closest-reach objective weighs the angle exactly when the axis rows are relaxed
        # (an exact approach); a cone that holds leaves the tip's distance alone (plan/ik_nlp.py).
        axis_weight = 1.0 if "axis_sign" in relax else 0.0
        p = np.r_[base.position, u, w, base.approach, base.force, q_seed, 1.0 if reach else 0.0,
                  axis_weight, self.robot.model.gravity.linear]
        if self._clearance is not None:
            p = np.r_[p, (planes if planes is not None else self._clearance.inactive()).ravel()]
        rows = self._nlp.rows
        lbg, ubg = self._nlp.lbg.copy(), self._nlp.ubg.copy()
        if tgt.acceptance_deg > 0.0 and "axis" not in relax:
            # The cone: the two axis equalities give way to dᵀz ≥ cos θ (the axis_sign row).
            lbg[rows["axis"]], ubg[rows["axis"]] = -math.inf, math.inf
            lbg[rows["axis_sign"]] = math.cos(math.radians(tgt.acceptance_deg))
        lbx, ubx = self._nlp.lbx.copy(), self._nlp.ubx.copy()
        lower, upper = self._limits(tgt)
        lbx[: self.n], ubx[: self.n] = lower, upper
        for name in relax:
            if name == "tension":
                # Free tensions and margin: the margin then says how far outside
                # [T_min, T_max] the best balance must go.
                lbx[self.n :] = -math.inf
                ubx[self.n : -1] = math.inf
            elif name in rows:
                lbg[rows[name]], ubg[rows[name]] = -math.inf, math.inf
        x0 = np.r_[q0, self._tension_guess(q0, tgt.force)] if self.m else q0
        try:
            sol = self._nlp.solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        except RuntimeError:  # a NaN in an evaluation, or IPOPT giving up abnormally
            return None, 0
        finally:
            # CasADi turns Ctrl-C into an aborted solve and returns normally: stop here instead.
            raise_if_interrupted(self._nlp.solver)
        stats = self._nlp.solver.stats()
        iters = int(stats.get("iter_count", 0))
        x = np.array(sol["x"]).ravel()
        if not np.all(np.isfinite(x)):
            return None, iters
        # A local solver's "failure" can still end on a valid pose; the re-check decides.
        return np.clip(x[: self.n], lower, upper), iters

    def _tension_guess(self, q: np.ndarray, force: np.ndarray) -> np.ndarray:
        state = self.robot.state(q)
        res = self.robot.tension_solver.solve(*balance_system(self.robot, state, force))
        lim = self.robot.tension
        T = res.tensions if res.tensions is not None else np.full(self.m, (lim.min_n + lim.max_n) / 2)
        T = np.clip(T, lim.min_n, lim.max_n)
        s = float(np.clip(res.margin_n, self.params.tension_margin_n, (lim.max_n - lim.min_n) / 2))
        return np.r_[T, s] / self._nlp.tension_scale

    def _check(self, q: np.ndarray, tgt: _Target) -> _Check:
        hit = self.collision is not None and self.collision.collides(q)
        return replace(_measure(self.robot, q, tgt), colliding=hit)

    def _valid(self, c: _Check) -> bool:
        return self._pose_verdict(c)[0] == "solved" and not c.colliding

    def _verdict(self, c: _Check, prefix: str = "collides") -> tuple[str, str]:
        """The pose verdict, then the scene's: "collision" with the pairs and min clearance."""
        status, reason = self._pose_verdict(c)
        if status != "solved" or not c.colliding:
            return status, reason
        assert self.collision is not None
        hit = self.collision.check(c.q)  # slow (all distances): only to say why
        return "collision", (
            f"{prefix}: {', '.join(map(' / '.join, hit.pairs))} "
            f"(min clearance {hit.min_clearance_m * 1000:.3g} mm)"
        )

    def _pose_verdict(self, c: _Check) -> tuple[str, str]:
        """Reach, limits, σmin and tensions, the scene left out (`pose_verdict`'s judgement)."""
        return _judge(self.robot, self.params, c)

    def _result(
        self, status: str, reason: str, c: _Check | None, t0: float, starts: int, iterations: int
    ) -> IKResult:
        ms = (time.perf_counter() - t0) * 1000.0
        if c is None:
            return IKResult(status, reason, solve_ms=ms, starts=starts, iterations=iterations)
        return IKResult(
            status,
            reason,
            c.q,
            c.tensions,
            c.sigma_min,
            c.position_error,
            c.angle_error_deg,
            c.margin_n if self.m else math.nan,
            ms,
            starts,
            iterations,
        )
