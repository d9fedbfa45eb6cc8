"""The sampled loop's delay margin (formation/sampled.py, `swarm certify --rate-hz`),
checked against the agent's law and against the twin's fine robustness map."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import harness
from swarm.formation.config import load_config, with_overrides
from swarm.formation.graph import Formation
from swarm.formation.sampled import certify_sampled, law_jacobian, spectral_radius

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = ROOT / "configs" / "triangle.yaml"


def triangle(K: float, **changes) -> Formation:
    return Formation(with_overrides(load_config(TRIANGLE), K=K, **changes))


@pytest.mark.parametrize("K", [2.0, 20.0])
def test_the_jacobian_is_the_agents_law_differentiated_at_the_target(K):
    from swarm.agent.law import make_local_law

    formation = triangle(K)
    for agent in (2, 3):
        role = formation.roles[agent]
        law = make_local_law(role, K, 1.0, None)
        target = formation.target

        def u(p, law=law, target=target, role=role):
            return np.array(law({parent: tuple(target[parent - 1] - p) for parent in role.parents}))

        h = 1e-6
        numeric = np.column_stack(
            [
                (u(target[agent - 1] + h * e) - u(target[agent - 1] - h * e)) / (2 * h)
                for e in np.eye(2)
            ]
        )
        assert np.abs(numeric - law_jacobian(formation, agent)).max() < 1e-8


def test_without_delay_the_loop_is_forward_euler_at_the_control_period():
    A = np.diag([-1.0, -8.0])
    expected = max(abs(1 + 0.02 * lam) for lam in (-1.0, -8.0))
    assert spectral_radius(A, 50.0, 200.0, 0) == pytest.approx(expected, abs=1e-12)
    assert spectral_radius(np.diag([-120.0, -1.0]), 50.0, 200.0, 0) > 1.0  # T lam < -2


def test_margins_of_the_triangle_at_50_hz():
    fast = certify_sampled(triangle(20.0), 50.0, delay_s=0.1)
    assert (
        fast.margin_s == pytest.approx(0.085)
        and fast.worst.agent == 3
        and fast.delay_inside is False
    )
    slow = certify_sampled(triangle(2.0), 50.0)
    assert (
        slow.margin_s == pytest.approx(0.2) and slow.worst.limited_by_staleness
    )  # stale_after = 0.2 s
    assert certify_sampled(triangle(20.0), 50.0, delay_s=0.085).delay_inside is True


@pytest.mark.network
@pytest.mark.slow
def test_certify_cli_reports_the_margin_the_start_and_exits_3_outside():
    outside = harness.run_swarm("certify", TRIANGLE, "--rate-hz", "50", "--delay-ms", "100")
    assert outside.returncode == 3, outside.stderr
    assert "sampled margin: 85 ms one-way delay (agent 3, triangle (1, 2, 3))" in outside.stdout
    assert "delay 100 ms: OUTSIDE the sampled margin (85 ms)" in outside.stdout
    assert "start: only v_max can make this start safe" in outside.stdout
    assert "the continuous-time certificate above is not the sampled loop's" in outside.stdout
    inside = harness.run_swarm("certify", TRIANGLE, "--rate-hz", "50", "--delay-ms", "60")
    assert inside.returncode == 0 and "delay 60 ms: inside" in inside.stdout
    lonely = harness.run_swarm("certify", TRIANGLE, "--delay-ms", "60")
    assert lonely.returncode == 1 and lonely.stderr.startswith(
        "error: --delay-ms: give --rate-hz too"
    )


@pytest.mark.slow
@pytest.mark.parametrize("K", [2.0, 20.0])
def test_the_twins_fine_map_agrees_with_the_certified_margin_within_one_grid_step(K):
    from swarm.formation.twin import run_twin
    from swarm.tools.flags.overlay import faults_from_flags

    base = with_overrides(load_config(TRIANGLE), K=K, v_max=2.0)
    certified = certify_sampled(Formation(base), base.rate_hz).margin_s * 1e3
    # the map on a 10 ms grid from 0 to 40 ms past the certified margin: far enough to see
    # where it ends, whichever side of the margin that is
    step_ms = 10
    delays = list(range(0, int(certified) + 50, step_ms))
    configs, keys = [], []
    for delay in delays:
        for repeat in range(2):
            config = with_overrides(
                base, seed=repeat, initial={"seed": repeat, "box": [-1.5, -1.5, 1.5, 1.5]}
            )
            faults = faults_from_flags(config.faults, delay_ms=float(delay), drop=0.0)
            configs.append(config.model_copy(update={"faults": faults}))
            keys.append(delay)
    batch = run_twin(configs, 30.0)
    converged = {delay: True for delay in delays}
    for b, delay in enumerate(keys):
        converged[delay] &= batch.verdict(b)["converged"]
    mapped = max(d for d in delays if all(converged[e] for e in delays if e <= d))
    assert abs(mapped - certified) <= step_ms, (mapped, certified, converged)
    assert mapped < delays[-1] and math.isfinite(certified)  # the map's end is inside its range
