"""The paper's results (Sugie, Anderson, Sun, Dong), reproduced with the offline simulator.

Theorem 2's setting is that of its proof and of Figs. 2-3: agents i, j pinned at
(-1, 0) and (1, 0), so d = 2 and a = d/2 = 1, agent k free. In the simulator,
the leader never moves and the distance agent, started at exactly distance d,
has zero velocity, so the 3-agent formation *is* the pinned problem.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from swarm.formation.config import load_config, parse_config
from swarm.formation.graph import Formation
from swarm.formation.law import LayeredLaw
from swarm.formation.metrics import clique_areas, edge_errors
from swarm.formation.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
A = 1.0  # a = d / 2
CORRECT = np.array([0.0, np.sqrt(3) * A])


def pinned(K: float) -> Formation:
    return Formation(parse_config({"name": "pinned", "d": 2 * A, "K": K, "triangles": [[1, 2, 3]]}))


def starts(p_k) -> np.ndarray:
    p_k = np.atleast_2d(p_k)
    p = np.zeros((len(p_k), 3, 2))
    p[:, 0], p[:, 1], p[:, 2] = (-A, 0.0), (A, 0.0), p_k
    return p


def wrong_equilibrium(K: float) -> np.ndarray:
    """p_b* of the proof of Theorem 2."""
    return np.array([0.0, -(np.sqrt(3 / 4 - K / 2) + np.sqrt(3) / 2) * A])


# --- Theorem 1 --------------------------------------------------------------------


def test_theorem_1_the_distance_agent_reaches_distance_d_from_any_start():
    formation = pinned(20.0)
    rng = np.random.default_rng(1)
    p0 = starts(np.array([0.0, np.sqrt(3)]))
    p0 = np.repeat(p0, 300, axis=0)
    p0[:, 1] = rng.uniform(-10, 10, size=(300, 2))  # agent 2 anywhere, up to 5 d away
    result = simulate(formation, p0, 10.0)
    gap = np.linalg.norm(result.final_positions[:, 1] - result.final_positions[:, 0], axis=-1)
    assert np.allclose(gap, 2 * A, rtol=1e-6)


def test_theorem_1_the_origin_is_an_unstable_equilibrium_of_the_distance_agent():
    formation = pinned(20.0)
    p0 = starts(np.array([0.0, np.sqrt(3)]))
    p0 = np.repeat(p0, 2, axis=0)
    p0[0, 1] = p0[0, 0]  # exactly on the leader: the gradient vanishes
    p0[1, 1] = p0[1, 0] + (1e-6, 0)  # a hair away: it leaves
    result = simulate(formation, p0, 20.0)
    assert np.array_equal(result.final_positions[0, 1], p0[0, 1])
    assert np.linalg.norm(
        result.final_positions[1, 1] - result.final_positions[1, 0]
    ) == pytest.approx(2 * A)


# --- Theorem 2 --------------------------------------------------------------------


@pytest.mark.parametrize("K", [0.6, 1.0, 1.4])
def test_theorem_2_the_wrong_equilibrium_is_where_the_proof_puts_it(K):
    law = LayeredLaw(pinned(K))
    p = starts(wrong_equilibrium(K))[0]
    assert np.allclose(law(p), 0.0, atol=1e-12)


def test_agent_k_stays_at_the_wrong_equilibrium_for_K_1_40():
    K = 1.40
    result = simulate(pinned(K), starts(wrong_equilibrium(K) + (0.01, 0.01)), 40.0)
    assert np.linalg.norm(result.final_positions[0, 2] - wrong_equilibrium(K)) < 1e-6
    assert result.flipped_triangles[0] == [(1, 2, 3)] and not result.converged[0]


def test_agent_k_leaves_the_wrong_equilibrium_for_K_1_50():
    K = 1.50
    result = simulate(pinned(K), starts(wrong_equilibrium(K) + (0.01, 0.01)), 40.0)
    assert np.linalg.norm(result.final_positions[0, 2] - CORRECT) < 1e-4
    assert result.converged[0] and result.flipped_triangles[0] == []


@pytest.mark.slow
def test_random_starts_with_K_20_all_end_correct():
    rng = np.random.default_rng(2)
    p_k = rng.uniform(-10, 10, size=(2000, 2))  # up to 5 d from the target
    result = simulate(pinned(20.0), starts(p_k), 10.0)
    assert result.converged.all()
    assert np.abs(result.final_positions[:, 2] - CORRECT).max() < 1e-4


def test_random_starts_with_all_three_agents_free_and_K_20_all_end_correct():
    formation = Formation(load_config(ROOT / "configs" / "triangle.yaml"))
    result = simulate(formation, formation.initial_positions(1000, seed=3) * 4, 10.0)
    assert result.converged.all()


def test_with_K_0_6_a_substantial_share_of_random_starts_ends_at_the_wrong_equilibrium():
    K = 0.6
    rng = np.random.default_rng(4)
    p_k = rng.uniform(-3, 3, size=(1000, 2))  # the region of Fig. 2
    result = simulate(pinned(K), starts(p_k), 30.0)
    wrong = ~result.converged
    assert 0.2 < wrong.mean() < 0.8
    # every wrong end is the proof's p_b*, flipped, and it is reached from below the pinned edge
    assert np.abs(result.final_positions[wrong, 2] - wrong_equilibrium(K)).max() < 1e-4
    assert all(result.flipped_triangles[b] == [(1, 2, 3)] for b in np.flatnonzero(wrong))
    assert np.all(p_k[wrong, 1] < 0)
    assert np.abs(result.final_positions[~wrong, 2] - CORRECT).max() < 1e-4


# --- Section IV: the 10-agent formation of Fig. 1 ------------------------------------


@pytest.mark.slow
def test_the_fig_1_formation_converges_from_random_starts_with_K_20():
    formation = Formation(load_config(ROOT / "configs" / "paper-fig1.yaml"))
    assert formation.config.K == 20
    # 15 s: these 200 starts converge within 11.4 s (docs/paper.md), so every one has settled.
    result = simulate(formation, formation.initial_positions(200, seed=5), 15.0)
    final = result.final_positions
    areas = clique_areas(formation, final)
    errors = edge_errors(formation, final)
    assert areas.shape == (200, 9) and errors.shape == (200, 18)
    assert np.all(areas > 0)
    assert np.all(errors <= 0.01)
    assert result.converged.all() and np.all(np.isfinite(result.convergence_time))
