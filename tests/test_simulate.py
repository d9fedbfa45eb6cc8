"""The batch simulator: accuracy from far away, per-sample steps, grid semantics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from swarm.formation.config import load_config, parse_config
from swarm.formation.errors import SimulationError
from swarm.formation.graph import Formation
from swarm.formation.metrics import convergence_time, is_converged
from swarm.formation.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = Formation(parse_config({"name": "t", "d": 1.0, "K": 20.0, "triangles": [[1, 2, 3]]}))
PAPER = Formation(load_config(ROOT / "configs" / "paper-fig1.yaml"))


@pytest.mark.parametrize("x0", [5.0, 10.0, 0.2])
def test_the_distance_agent_follows_the_closed_form_solution_from_far_away(x0):
    """On the x-axis, s = x^2 obeys s' = -2 s (s - d^2): a logistic curve."""
    p0 = np.array([[0.0, 0.0], [x0, 0.0], [0.3, 2.0]])
    times = np.linspace(0, 3, 301)
    result = simulate(TRIANGLE, p0, 3.0, times=times, record=True)
    exact = np.sqrt(1 / (1 + (1 / x0**2 - 1) * np.exp(-2 * times)))
    x = result.trajectory[:, 0, 1, 0]
    assert np.abs(x - exact).max() < 1e-6 * x0
    assert np.all(result.trajectory[:, 0, 1, 1] == 0.0)


@pytest.mark.slow
def test_starts_5_d_away_match_a_tight_tolerance_reference():
    rng = np.random.default_rng(7)
    p0 = PAPER.initial_positions(20, seed=7)
    direction = rng.normal(size=(20, PAPER.n, 2))
    p0 = p0 + 5 * direction / np.linalg.norm(direction, axis=-1, keepdims=True)
    times = np.concatenate([[0.0], np.geomspace(1e-4, 20.0, 200)])
    fast = simulate(PAPER, p0, 20.0, times=times, record=True)
    reference = simulate(PAPER, p0, 20.0, times=times, record=True, rtol=1e-12, atol=1e-13)
    assert np.all(np.isfinite(fast.trajectory))
    assert np.abs(fast.trajectory - reference.trajectory).max() < 1e-5
    assert fast.converged.all() and reference.converged.all()
    assert np.array_equal(fast.convergence_time, reference.convergence_time)


def test_each_sample_takes_its_own_steps():
    """A sample's result does not depend on which other samples share the batch."""
    near = TRIANGLE.initial_positions(1, seed=1)
    far = near * 10
    alone = simulate(TRIANGLE, near, 5.0)
    together = simulate(TRIANGLE, np.concatenate([far, near, far]), 5.0)
    assert together.steps[0] > alone.steps[0]  # the far starts needed more steps ...
    assert together.steps[1] == alone.steps[0]  # ... and did not impose them on the near one
    assert np.allclose(together.final_positions[1], alone.final_positions[0], rtol=0, atol=1e-12)


def test_convergence_time_follows_the_metrics_definition_on_the_grid():
    p0 = PAPER.initial_positions(30, seed=2)
    result = simulate(PAPER, p0, 15.0, record=True)
    ok = is_converged(PAPER, result.trajectory)  # (T, B)
    expected = convergence_time(result.times, ok)
    assert np.array_equal(result.convergence_time, expected, equal_nan=True)
    assert np.array_equal(result.converged, ok[-1])
    assert np.array_equal(result.converged, np.isfinite(result.convergence_time))
    assert np.array_equal(result.trajectory[-1], result.final_positions)
    assert np.array_equal(result.trajectory[0], p0)


def test_an_unconverged_sample_reports_its_flipped_triangle():
    p0 = np.array([[[0, 0], [1, 0], [0.5, -0.8]], [[0, 0], [1, 0], [0.5, 0.8]]], dtype=float)
    result = simulate(TRIANGLE, p0, 0.002)
    assert result.converged.tolist() == [False, False]
    assert result.flipped_triangles == [[(1, 2, 3)], []]
    assert np.isnan(result.convergence_time).all()


@pytest.mark.slow
def test_speed_saturation_bounds_every_velocity_and_still_converges():
    formation = Formation(
        parse_config({"name": "t", "d": 1.0, "K": 20.0, "v_max": 0.5, "triangles": [[1, 2, 3]]})
    )
    p0 = formation.initial_positions(20, seed=3) * 5
    times = np.linspace(0, 40, 201)
    result = simulate(formation, p0, 40.0, times=times, record=True)
    speed = (
        np.linalg.norm(np.diff(result.trajectory, axis=0), axis=-1) / np.diff(times)[:, None, None]
    )
    assert speed.max() <= 0.5 * (1 + 1e-6)
    assert result.converged.all()


def test_the_step_budget_is_a_clear_error():
    with pytest.raises(SimulationError, match="after 5 steps"):
        simulate(TRIANGLE, TRIANGLE.initial_positions(3), 100.0, max_steps=5)


@pytest.mark.parametrize(
    "initial, t_end, message",
    [
        (np.zeros((2, 4, 2)), 1.0, "shape"),
        (np.zeros((0, 3, 2)), 1.0, "shape"),
        (np.full((1, 3, 2), np.nan), 1.0, "finite"),
        (np.zeros((1, 3, 2)), 0.0, "t_end"),
        (np.zeros((1, 3, 2)), float("inf"), "t_end"),
    ],
)
def test_bad_arguments_are_rejected(initial, t_end, message):
    with pytest.raises(ValueError, match=message):
        simulate(TRIANGLE, initial, t_end)


@pytest.mark.network
@pytest.mark.slow
def test_the_compiled_kernel_runs_where_numba_cannot_write_its_cache(tmp_path):
    """A read-only install without a home: numba compiles in memory, and `swarm simulate`
    of a formation large enough for the compiled kernel prints what it prints elsewhere."""
    import os
    import shutil

    import yaml

    import harness
    from swarm.formation.lattice import lattice_config
    from swarm.formation.law import COMPILED_FROM_AGENTS

    config = tmp_path / "lattice.yaml"
    config.write_text(yaml.safe_dump(lattice_config(COMPILED_FROM_AGENTS + 20, "hex")))
    site = tmp_path / "site"
    # site/swarm/formation comes before the installed swarm.formation (a namespace portion)
    copy = site / "swarm" / "formation"
    shutil.copytree(ROOT / "formation", copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "__pycache__").write_text("")  # a file: no cache directory beside the source
    not_a_directory = tmp_path / "file"
    not_a_directory.write_text("")
    env = {
        **os.environ,
        "PYTHONPATH": str(site),
        "HOME": str(not_a_directory),
        "NUMBA_CACHE_DIR": str(not_a_directory / "numba"),
    }

    import subprocess
    import sys

    where = subprocess.run(
        [sys.executable, "-c", "import swarm.formation.kernel as k; print(k.__file__)"],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert where.stdout.strip() == str(copy / "kernel.py"), where.stderr  # the copy is the one run
    uncached = harness.run_swarm("simulate", config, "--t-end", "1", env=env, timeout=120)
    usual = harness.run_swarm("simulate", config, "--t-end", "1", timeout=120)
    assert "Traceback" not in uncached.stderr and uncached.returncode != 1, uncached.stderr[-2000:]
    assert (uncached.returncode, uncached.stdout) == (usual.returncode, usual.stdout), usual.stderr
    assert "lattice-hex-120" in usual.stdout and usual.returncode in (0, 3)
    assert (copy / "__pycache__").is_file()
