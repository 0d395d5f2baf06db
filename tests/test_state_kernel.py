"""The compiled state kernel: every compiled piece against the numpy path it stands in for.

Each piece on its own: the batch loop against CasADi's interpreter; the σmin test against an
eigen-solve; the closed-form tension margin against `TensionSolver.solve_batch`, with the rows it
must leave undecided (rank loss at α = ±90°, huge and non-finite loads); then whole checkers,
compiled and not, on the same states and segments. The collision term's compiled path (screen.c)
is held to coal and to its numpy twin in test_fast_collision.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from tendonplan.plan.validity import (
    LimitsTerm,
    SigmaTerm,
    StateBatch,
    StateKernel,
    TensionTerm,
    ValidityChecker,
    gram_exceeds,
)
from tendonplan.robot import Robot
from tendonplan.robot.batch import singular_values
from tendonplan.robot.kernel import BatchFunction

TILTED = pin.SE3(pin.utils.rpyToMatrix(0.7, -0.4, 0.3), np.array([1.0, 0.2, 0.5]))


def test_batch_function_matches_casadi_and_checks_shapes(rng: np.random.Generator) -> None:
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 2)
    f = ca.Function("f", [x, p], [ca.vertcat(ca.sin(x[0]) * p[0], x[1] * x[2] + p[1], ca.SX(0))])
    compiled, interpreted = BatchFunction(f), BatchFunction(f, compile=False)
    assert compiled.compiled and not interpreted.compiled
    X, P = rng.normal(size=(257, 3)), np.array([2.0, -3.0])
    expected = np.column_stack([np.sin(X[:, 0]) * 2.0, X[:, 1] * X[:, 2] - 3.0, np.zeros(len(X))])
    np.testing.assert_allclose(compiled(X, P), expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(interpreted(X, P), expected, rtol=0, atol=1e-15)
    assert compiled(np.zeros((0, 3)), P).shape == (0, 3)
    with pytest.raises(ValueError, match=r"\(K, 3\)"):
        compiled(np.zeros((4, 2)), P)
    with pytest.raises(ValueError, match="columns"):
        BatchFunction(ca.Function("g", [ca.SX.sym("x", 2, 2), p], [p]))


def test_gram_test_is_sigma_min_above_the_floor(rng: np.random.Generator) -> None:
    G, floor = ca.SX.sym("G", 6), ca.SX.sym("floor")
    test = BatchFunction(ca.Function("t", [G, floor], [gram_exceeds(ca.vertsplit(G), floor)]))
    J = rng.normal(size=(20_000, 3, 7)) * rng.uniform(0.001, 0.3, size=(20_000, 1, 1))
    gram = J @ np.swapaxes(J, 1, 2)
    upper = gram[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]
    sigma = singular_values(J)[:, -1]
    near = np.abs(sigma - 0.065) < 1e-9
    got = test(upper, np.array([0.065**2]))[:, 0] == 1.0
    np.testing.assert_array_equal(got[~near], sigma[~near] > 0.065)
    assert 0.05 < got.mean() < 0.95  # both verdicts occur
    assert (test(np.zeros((3, 6)), np.array([0.0])) == 1.0).all()  # σmin ≥ 0 always holds


@pytest.mark.parametrize("mounted", [False, True])
def test_compiled_sigma_and_tension_equal_the_numpy_terms(paper: Robot, rng: np.random.Generator,
                                                         mounted: bool) -> None:
    robot = paper.with_mount(TILTED) if mounted else paper  # gravity turned in the base frame
    force = np.array([1.0, -3.0, 2.0])
    sigma, tension = SigmaTerm(robot, 0.065), TensionTerm(robot, 0.5, force_world=force)
    kernel = StateKernel(robot, [sigma, tension])
    assert kernel.function.compiled and set(kernel.columns) == {sigma, tension}
    Q = robot.random_q(4000, rng)
    checker = ValidityChecker(robot, [sigma, tension], 0.01, compiled=False)
    numpy_batch = StateBatch(Q, checker.kinematics)
    margin = tension.margins(numpy_batch)
    part = StateBatch(Q, checker.kinematics, kernel=kernel).compiled(tension)
    decided = part[:, 1] == 1.0
    assert decided.mean() > 0.99
    span = robot.tension_solver.limits.max_n - robot.tension_solver.limits.min_n
    np.testing.assert_allclose(part[decided, 0], margin[decided], rtol=0, atol=1e-8 * span)
    for term in (sigma, tension):
        fast = term.valid_many(StateBatch(Q, checker.kinematics, kernel=kernel))
        np.testing.assert_array_equal(fast, term.valid_many(StateBatch(Q, checker.kinematics)))
    assert 0.05 < tension.valid_many(numpy_batch).mean() < 0.95  # both verdicts occur


def test_tension_rows_the_closed_form_cannot_decide_go_to_the_exact_solver(
        paper: Robot, rng: np.random.Generator) -> None:
    """At α = ±90° the elbow cables hold no moment (rank loss), a 1e5 N tip force is above the
    closed form's load scale, and a NaN state has no verdict: none is decided in C, and the
    term's verdicts there are the exact solver's."""
    alpha = paper.coordinate_names.index("alpha")
    Q = paper.random_q(60, rng)
    Q[:20, alpha] = math.pi / 2
    Q[20:40, alpha] = -math.pi / 2
    for force, rows in ((None, slice(0, 40)), (np.array([0.0, 0.0, 1e5]), slice(0, 60))):
        term = TensionTerm(paper, 0.5, force_world=force)
        kernel = StateKernel(paper, [term])
        checker = ValidityChecker(paper, [term], 0.01, compiled=False)
        part = StateBatch(Q, checker.kinematics, kernel=kernel).compiled(term)
        assert not (part[rows, 1] == 1.0).any()
        fast = term.valid_many(StateBatch(Q, checker.kinematics, kernel=kernel))
        np.testing.assert_array_equal(fast, term.valid_many(StateBatch(Q, checker.kinematics)))
    nan_state = np.full((1, paper.nq), np.nan)
    term = TensionTerm(paper, 0.5)
    nan_batch = StateBatch(nan_state, checker.kinematics, kernel=StateKernel(paper, [term]))
    assert nan_batch.compiled(term)[0, 1] == 0.0


@pytest.mark.parametrize(("robot_name", "sigma_floor"), [("paper", 0.065), ("panda", 0.15)])
def test_checkers_with_and_without_the_kernel_agree(robot_name: str, sigma_floor: float,
                                                    request: pytest.FixtureRequest,
                                                    rng: np.random.Generator) -> None:
    """First failures of whole segments, and the coarse-first segment verdict, are the same
    (the Panda has no cables: σmin only, with a floor that some of its segments cross)."""
    robot = request.getfixturevalue(robot_name)
    terms = [LimitsTerm(robot), SigmaTerm(robot, sigma_floor)]
    if robot.cables is not None:
        terms.append(TensionTerm(robot, 0.5))
    fast = ValidityChecker(robot, terms, 0.01)
    slow = ValidityChecker(robot, terms, 0.01, compiled=False)
    assert fast.kernel is not None and slow.kernel is None
    starts, ends = robot.random_q(150, rng), robot.random_q(150, rng)
    invalid = 0
    for a, b in zip(starts, ends, strict=True):
        b = a + 0.3 * (b - a)
        Q = fast.segment_states(a, b)
        found, expected = fast.first_invalid(Q), slow.first_invalid(Q)
        assert (found is None) == (expected is None)
        if found is not None:
            invalid += 1
            assert found[0] == expected[0] and found[1].name == expected[1].name
            assert not slow.valid_mask(Q)[found[0]] and slow.valid_mask(Q[: found[0]]).all()
        assert fast.segment_valid(a, b) == (expected is None)
    assert 20 < invalid < 140


def test_without_a_c_compiler_the_checker_takes_the_numpy_paths(paper: Robot, monkeypatch,
                                                                rng: np.random.Generator) -> None:
    """No compiler: the kernel would run in CasADi's interpreter (slower than numpy), so the
    checker keeps the numpy paths, with the same verdicts; BatchFunction still evaluates."""
    import tendonplan.compiled

    monkeypatch.setattr(tendonplan.compiled.shutil, "which", lambda name: None)
    monkeypatch.delenv("CC", raising=False)
    terms = [LimitsTerm(paper), SigmaTerm(paper, 0.065), TensionTerm(paper, 0.5)]
    checker = ValidityChecker(paper, terms, 0.01)
    assert checker.kernel is None
    kernel = StateKernel(paper, terms)
    assert not kernel.function.compiled
    Q = paper.random_q(200, rng)
    with_vm = StateBatch(Q, checker.kinematics, kernel=kernel)
    for term in terms:
        np.testing.assert_array_equal(term.valid_many(with_vm),
                                      term.valid_many(StateBatch(Q, checker.kinematics)))
