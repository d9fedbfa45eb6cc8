"""swarm.formation.verdict on synthetic trajectories of the 3-agent triangle (d = 1)."""

import numpy as np
import pytest

from recording_helpers import TRIANGLE
from swarm.formation.config import load_config
from swarm.formation.graph import Formation
from swarm.formation.verdict import verdict_from_states

FORMATION = Formation(load_config(TRIANGLE))
TARGET = FORMATION.target  # counter-clockwise 1, 2, 3
MIRROR = TARGET * np.array([1.0, -1.0])  # reflected: clique (1, 2, 3) clockwise


def blend(start: np.ndarray, end: np.ndarray, times: np.ndarray, rate: float) -> np.ndarray:
    """start -> end exponentially, (T, n, 2)."""
    w = np.exp(-rate * times)[:, None, None]
    return w * start + (1 - w) * end


def test_a_trajectory_settling_on_the_target_converges_at_its_first_sample_within_one_percent():
    times = np.linspace(0.0, 10.0, 1001)
    start = TARGET * 1.5
    positions = blend(start, TARGET, times, rate=1.0)
    verdict = verdict_from_states(FORMATION, times, positions)

    # edges scale with (1 + 0.5 e^{-t}); within 1 % once 0.5 e^{-t} <= 0.01 -> t >= ln 50 = 3.912
    assert verdict["converged"] is True
    assert verdict["convergence_time"] == pytest.approx(3.92, abs=1e-9)
    assert verdict["final_max_edge_error"] == pytest.approx(0.5 * np.exp(-10.0), rel=1e-6)
    assert verdict["flipped_cliques"] == []
    assert verdict["flips"] == 0
    assert verdict["duration"] == 10.0
    assert verdict["samples"] == 1001


def test_a_trajectory_that_ends_reflected_has_the_right_edges_but_a_flipped_clique_and_does_not_converge():
    times = np.linspace(0.0, 5.0, 501)
    # agent 3 crosses edge (1, 2) to its mirror image; every edge length ends right
    positions = blend(TARGET, MIRROR, times, rate=2.0)
    positions[:, :2] = TARGET[:2]
    verdict = verdict_from_states(FORMATION, times, positions)

    assert verdict["converged"] is False
    assert verdict["convergence_time"] is None
    assert verdict["final_max_edge_error"] < 1e-3
    assert verdict["flipped_cliques"] == [[1, 2, 3]]
    assert verdict["flips"] == 1


def test_a_clique_that_flips_and_flips_back_counts_two_flips_and_converges_after_the_second():
    times = np.linspace(0.0, 6.0, 601)
    positions = np.repeat(TARGET[None], len(times), axis=0)
    away = (times >= 1.0) & (times < 3.0)
    positions[away] = MIRROR
    verdict = verdict_from_states(FORMATION, times, positions)

    assert verdict["flips"] == 2
    assert verdict["converged"] is True
    assert verdict["convergence_time"] == pytest.approx(3.0)
    assert verdict["flipped_cliques"] == []


def test_a_trajectory_stuck_five_percent_off_never_converges():
    times = np.linspace(0.0, 8.0, 81)
    positions = np.repeat((TARGET * 1.05)[None], len(times), axis=0)
    verdict = verdict_from_states(FORMATION, times, positions)

    assert verdict["converged"] is False
    assert verdict["convergence_time"] is None
    assert verdict["final_max_edge_error"] == pytest.approx(0.05)
    assert verdict["flips"] == 0


def test_a_blown_up_trajectory_reports_null_edge_error_rather_than_nan():
    times = np.array([0.0, 1.0])
    positions = np.stack([TARGET, np.full_like(TARGET, np.nan)])
    verdict = verdict_from_states(FORMATION, times, positions)
    assert verdict["converged"] is False
    assert verdict["final_max_edge_error"] is None


def test_samples_of_the_wrong_shape_are_refused_with_the_shape_in_the_message():
    with pytest.raises(ValueError, match=r"expected \(2, 3, 2\)"):
        verdict_from_states(FORMATION, np.array([0.0, 1.0]), np.zeros((2, 4, 2)))
    with pytest.raises(ValueError, match="at least one sample"):
        verdict_from_states(FORMATION, np.array([]), np.zeros((0, 3, 2)))
