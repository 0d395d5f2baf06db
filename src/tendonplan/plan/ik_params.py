"""The IK's parameters: tolerances, margins, weights, budgets and the IPOPT options it may pass on."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

from tendonplan.config import (
    LENGTH,
    MAX_LENGTH_M,
    Checked,
    Rule,
    checked,
    fits_memory,
    ge,
    gt,
    integer,
    le,
    load_dataclass,
    number,
    one_of,
    options,
    rules,
    string,
)

IPOPT_INT_MAX = 2**31 - 1  # IPOPT's Index is a C int
# Peak memory of one seed-library sample (batch placements, Jacobians, statics): 3.5 KiB measured
# for the paper arm's 7 joints.
SEED_SAMPLE_BYTES = 4096


@functools.cache
def _linear_solver_loads(name: str) -> bool:
    """Whether casadi's IPOPT can load this linear solver (the HSL ones need libhsl at run time);
    an unavailable one would fail every solve with Invalid_Option."""
    x = ca.SX.sym("x")
    probe = ca.nlpsol("linear_solver_probe", "ipopt", {"x": x, "f": x**2},
                      {"print_time": False, "error_on_fail": False,
                       "ipopt": {"linear_solver": name, "print_level": 0, "sb": "yes"}})
    probe(x0=1.0)
    return probe.stats()["return_status"] != "Invalid_Option"


def _loadable(name: str, _obj: object) -> str | None:
    return None if _linear_solver_loads(name) else "is not available in this IPOPT build"


# The IPOPT options an [ik.extra] table may set, with the types and ranges of IPOPT's options
# reference; anything else is refused by name rather than left to fail inside the solver.
IPOPT_OPTIONS: dict[str, tuple[Rule, ...]] = {
    "tol": (number, gt(0.0)),
    "acceptable_tol": (number, gt(0.0)),
    "acceptable_iter": (integer, ge(0), le(IPOPT_INT_MAX)),
    "acceptable_constr_viol_tol": (number, gt(0.0)),
    "constr_viol_tol": (number, gt(0.0)),
    "dual_inf_tol": (number, gt(0.0)),
    "compl_inf_tol": (number, gt(0.0)),
    "max_iter": (integer, ge(1), le(IPOPT_INT_MAX)),
    "max_wall_time": (number, gt(0.0)),
    "max_cpu_time": (number, gt(0.0)),
    "print_level": (integer, ge(0), le(12)),
    "mu_strategy": (string, one_of("monotone", "adaptive")),
    "mu_init": (number, gt(0.0)),
    "mu_min": (number, gt(0.0)),
    "bound_push": (number, gt(0.0)),
    "bound_frac": (number, gt(0.0), le(0.5)),
    "linear_solver": (string, one_of("mumps", "spral", "ma27", "ma57", "ma77", "ma86", "ma97"),
                      _loadable),
    "hessian_approximation": (string, one_of("exact", "limited-memory")),
    "limited_memory_max_history": (integer, ge(0), le(IPOPT_INT_MAX)),
    "nlp_scaling_method": (string, one_of("none", "gradient-based", "equilibration-based")),
    "warm_start_init_point": (string, one_of("yes", "no")),
    "derivative_test": (string, one_of("none", "first-order", "second-order")),
}


def _library_memory(p: IKParams) -> tuple[float, str]:
    return p.library_size * SEED_SAMPLE_BYTES, "the seed library's samples"


@dataclass(frozen=True)
class IKParams(Checked):
    """IK tolerances, singularity and tension margins, weights and budgets (units in the names)."""

    position_tol_m: float = checked(1e-3, gt(0.0), le(1.0))
    angle_tol_deg: float = checked(2.0, gt(0.0), le(180.0))
    sigma_threshold: float = checked(0.06, ge(0.0))  # paper: singular region σmin < 0.06
    sigma_margin: float = checked(0.01, ge(0.0))  # preset margin added to the threshold
    # required distance of every tension from both limits
    tension_margin_n: float = checked(1.0, ge(0.0))
    posture_weight: float = checked(1.0, ge(0.0))  # on Σ((q - q_seed) / range)²
    margin_weight: float = checked(0.1, ge(0.0))  # on -s / ((T_max - T_min) / 2)
    max_starts: int = checked(4, ge(1), le(1000))  # IPOPT starts before the failure is diagnosed
    diagnose_starts: int = checked(2, ge(1), le(1000))  # starts per relaxation level of the diagnosis
    max_iter: int = checked(50, ge(1), le(IPOPT_INT_MAX))
    max_solve_s: float = checked(0.5, gt(0.0), le(3600.0))  # wall-clock budget of one IPOPT start
    # random configurations sampled for seeds (kept if valid)
    library_size: int = checked(20000, ge(1), fits_memory(_library_memory))
    library_seed: int = checked(0, ge(0))  # numpy's generators refuse negative seeds
    # how many metres of tip distance one radian of approach is worth
    seed_direction_m: float = checked(0.3, *LENGTH)
    ipopt_tol: float = checked(1e-6, gt(0.0))
    compile: bool = True  # compile the NLP to C once (cached); falls back if no C compiler
    # gap the NLP keeps beyond the collision world's margins
    clearance_buffer_m: float = checked(2e-4, ge(0.0), le(MAX_LENGTH_M))
    # plane sets per start: at the seed, then at a colliding answer
    clearance_rounds: int = checked(2, ge(1), le(100))
    # longest piece of a link that gets planes of its own
    section_length_m: float = checked(0.2, *LENGTH)
    # the first this many of a call's given starts (its seed, then `more_seeds`) are moved onto
    # the target by Newton steps and checked before any IPOPT run (plan/ik_project.py); a pose
    # that passes is the answer (0: off)
    projected_starts: int = checked(1, integer, ge(0), le(1000))
    # further IPOPT options, by name (IPOPT_OPTIONS)
    extra: dict[str, int | float | str] = field(default_factory=dict,
                                                metadata=rules(options(IPOPT_OPTIONS, "IPOPT option")))

    @property
    def sigma_required(self) -> float:
        return self.sigma_threshold + self.sigma_margin

    @classmethod
    def load(cls, path: str | Path) -> IKParams:
        """Read from the [ik] table of a TOML file; unknown keys are rejected."""
        return load_dataclass(cls, path, table="ik")
