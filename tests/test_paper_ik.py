"""The paper's hierarchical IK: round trips, limits, unreachable targets."""

from __future__ import annotations

import numpy as np

from tendonplan.robot import PaperArmParams
from tendonplan.robot.paper_ik import hierarchical_ik


def test_every_solution_reaches_the_target(paper, rng) -> None:
    p = PaperArmParams()
    solved = 0
    for q0 in paper.random_q(100, rng):
        target = paper.tip_position(q0)
        result = hierarchical_ik(p, target, alpha=q0[3], phi=q0[1], psi=q0[5],
                                 gammas=np.linspace(-np.pi, np.pi, 8, endpoint=False))
        for q in result.solutions:
            np.testing.assert_allclose(paper.tip_position(q), target, atol=1e-9)
            assert paper.within_limits(q)
            assert q[3] == q0[3] and q[1] == q0[1] and q[5] == q0[5]
        solved += result.reachable
    assert solved >= 95


def test_swivel_reproduces_the_sampled_configuration(paper, rng) -> None:
    """With γ dense enough, one solution is (close to) the configuration that made the target."""
    p = PaperArmParams()
    q0 = np.array([0.3, -0.2, 0.5, 0.8, -0.4, 0.1, 0.6])
    result = hierarchical_ik(p, paper.tip_position(q0), q0[3], q0[1], q0[5],
                             gammas=np.linspace(-np.pi, np.pi, 3600, endpoint=False))
    best = min(np.abs(q - q0).max() for q in result.solutions)
    assert best < 5e-3


def test_unreachable_target_has_a_reason() -> None:
    p = PaperArmParams()
    result = hierarchical_ik(p, np.array([2.0, 0.0, 0.5]), alpha=0.3)
    assert not result.reachable
    assert "outside" in result.reason
    result = hierarchical_ik(p, np.array([0.0, 0.0, 1.0]), alpha=3.0)
    assert not result.reachable and "alpha" in result.reason
