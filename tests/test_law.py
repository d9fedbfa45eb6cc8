"""The layered law: gradients of the paper's potentials, frame-free, and the fast
batch kernel equal to the reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from swarm.formation.config import load_config, parse_config
from swarm.formation.graph import Formation
from swarm.formation.law import (
    LayeredLaw,
    distance_law,
    distance_potential,
    saturate,
    triangle_law,
    triangle_potential,
)

ROOT = Path(__file__).resolve().parents[1]
rng = np.random.default_rng(20)


def numerical_gradient(potential, p: np.ndarray, step: float = 1e-6) -> np.ndarray:
    grad = np.zeros(2)
    for axis in range(2):
        dp = np.zeros(2)
        dp[axis] = step
        grad[axis] = (potential(p + dp) - potential(p - dp)) / (2 * step)
    return grad


def rotation(angle: float) -> np.ndarray:
    return np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])


@pytest.mark.parametrize("trial", range(20))
def test_the_distance_law_is_minus_the_gradient_of_its_potential(trial):
    p_i, p_j = rng.normal(scale=2, size=(2, 2))
    d = rng.uniform(0.3, 3)
    expected = -numerical_gradient(lambda p: distance_potential(p_i, p, d), p_j)
    assert np.allclose(distance_law(p_i - p_j, d), expected, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("trial", range(30))
def test_the_triangle_law_is_minus_the_gradient_of_the_papers_potential(trial):
    p_i, p_j, p_k = rng.normal(scale=2, size=(3, 2))
    d_ij, d_jk, d_ki = rng.uniform(0.5, 2.5, size=3)
    area, K, kappa = rng.uniform(-1, 1), rng.uniform(0.1, 30), rng.uniform(0.2, 3)

    def potential(p):
        return triangle_potential(p_i, p_j, p, d_ij, d_jk, d_ki, area, K)

    expected = -kappa * numerical_gradient(potential, p_k)
    got = triangle_law(p_i - p_k, p_j - p_k, d_ki, d_jk, area, K, kappa)
    assert np.allclose(got, expected, rtol=1e-6, atol=1e-6)


def test_the_triangle_law_matches_the_papers_closed_form():
    """Eq. (pkdot) of the proof of Theorem 2: p_i = (-a, 0), p_j = (a, 0)."""
    a, K = 0.7, 1.3
    x, y = rng.normal(size=(2, 50))
    p_k = np.stack([x, y], axis=-1)
    u = triangle_law(
        np.array([-a, 0]) - p_k, np.array([a, 0]) - p_k, 2 * a, 2 * a, np.sqrt(3) * a * a, K
    )
    expected = np.stack([
        -2 * x * (x**2 + y**2 - a**2),
        -2 * y * (x**2 + y**2 - 3 * a**2) + K * a**2 * (np.sqrt(3) * a - y),
    ], axis=-1)  # fmt: skip
    assert np.allclose(u, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("trial", range(10))
def test_the_local_frame_law_is_rotation_equivariant(trial):
    """An agent that sees its neighbours in a rotated frame commands the rotated velocity."""
    r_i, r_j = rng.normal(scale=2, size=(2, 2))
    R = rotation(rng.uniform(0, 2 * np.pi))
    args = (rng.uniform(0.5, 2), rng.uniform(0.5, 2), rng.uniform(0.1, 1), rng.uniform(0.5, 30))
    assert np.allclose(
        triangle_law(R @ r_i, R @ r_j, *args), R @ triangle_law(r_i, r_j, *args), atol=1e-10
    )
    assert np.allclose(distance_law(R @ r_i, 1.3), R @ distance_law(r_i, 1.3), atol=1e-10)


def test_the_whole_formation_law_commutes_with_rotation_and_translation():
    formation = Formation(load_config(ROOT / "configs" / "paper-fig1.yaml"))
    law = LayeredLaw(formation)
    p = rng.normal(scale=2, size=(5, formation.n, 2))
    R = rotation(0.9)
    moved = p @ R.T + np.array([3.0, -7.0])
    assert np.allclose(law(moved), law(p) @ R.T, atol=1e-9)


def test_the_leader_never_moves_and_upper_layers_ignore_lower_ones():
    formation = Formation(load_config(ROOT / "configs" / "paper-fig1.yaml"))
    law = LayeredLaw(formation)
    p = rng.normal(size=(formation.n, 2))
    assert np.all(law(p)[0] == 0)
    moved = p.copy()
    moved[9] += 5.0  # agent 10 is a leaf: nobody depends on it
    changed = np.any(law(moved) != law(p), axis=-1)
    assert changed.tolist() == [False] * 9 + [True]


def test_saturation_caps_the_speed_and_keeps_the_direction():
    u = rng.normal(scale=10, size=(100, 2))
    capped = saturate(u, 2.0)
    speed = np.linalg.norm(capped, axis=-1)
    assert np.all(speed <= 2.0 + 1e-12)
    slow = np.linalg.norm(u, axis=-1) <= 2.0
    assert np.array_equal(capped[slow], u[slow])
    cross = capped[:, 0] * u[:, 1] - capped[:, 1] * u[:, 0]
    assert np.allclose(cross, 0, atol=1e-9) and np.all(np.sum(capped * u, axis=-1) > 0)
    assert saturate(u, None) is u


NON_EQUILATERAL = {
    "name": "kite", "d": 1.0, "K": 7.0, "kappa": 0.6, "triangles": [[1, 2, 3], [3, 2, 4], [4, 2, 5]],
    "target": {1: [0, 0], 2: [1.5, 0.2], 3: [0.4, 1.1], 4: [1.8, 1.4], 5: [2.6, 0.1]},
}  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("samples", [1, 37])
@pytest.mark.parametrize("v_max", [None, 0.5])
@pytest.mark.parametrize("document", ["paper", "kite"])
def test_the_batch_kernel_equals_the_reference_law(document, v_max, samples, compiled):
    config = (
        load_config(ROOT / "configs" / "paper-fig1.yaml")
        if document == "paper"
        else parse_config(NON_EQUILATERAL)
    )
    formation = Formation(config)
    law = LayeredLaw(formation, v_max=v_max)
    p = rng.normal(scale=3, size=(samples, formation.n, 2))
    kernel = law.batch(samples, compiled=compiled)
    x = law.to_rows(p)
    out = np.empty_like(x)
    kernel(x, out)
    assert np.array_equal(law.from_rows(x), p)
    assert np.allclose(law.from_rows(out), law(p), rtol=1e-12, atol=1e-9)


def test_large_formations_get_the_compiled_kernel_and_small_ones_numpy():
    from swarm.formation.lattice import lattice_config
    from swarm.formation.law import COMPILED_FROM_AGENTS, BatchLaw, CompiledBatchLaw

    small = LayeredLaw(Formation(load_config(ROOT / "configs" / "paper-fig1.yaml")))
    large = LayeredLaw(Formation(parse_config(lattice_config(COMPILED_FROM_AGENTS, "hex"))))
    assert type(small.batch(4000)) is BatchLaw
    assert type(large.batch(1)) is CompiledBatchLaw
    assert type(large.batch(1, compiled=False)) is BatchLaw


@pytest.mark.slow  # numba's import and its kernels' load (compiled on a first run)
@pytest.mark.parametrize("v_max", [None, 0.05])
def test_the_fused_rk4_step_equals_numpy_stages_around_the_kernel_bit_for_bit(v_max):
    from swarm.formation.lattice import lattice_config
    from swarm.formation.law import COMPILED_FROM_AGENTS
    from swarm.tools.bench.offline import numpy_rk4_stepper, rk4_stepper

    formation = Formation(parse_config(lattice_config(COMPILED_FROM_AGENTS, "hex")))
    law = LayeredLaw(formation, v_max=v_max)
    kernel = law.batch(1)
    p = formation.target + rng.normal(scale=0.3, size=(1, formation.n, 2))
    fused_x, numpy_x = law.to_rows(p), law.to_rows(p)
    fused = kernel.rk4_step(fused_x.shape)
    assert (
        fused is not None and rk4_stepper(kernel, fused_x.shape).__qualname__ == fused.__qualname__
    )
    stages = numpy_rk4_stepper(kernel, numpy_x.shape)
    for _ in range(20):
        fused(fused_x, 1e-2)
        stages(numpy_x, 1e-2)
    assert np.array_equal(fused_x, numpy_x) and not np.array_equal(fused_x, law.to_rows(p))
    assert kernel.rk4_step((2, formation.n, 3)) is None  # a batch keeps the numpy stages
