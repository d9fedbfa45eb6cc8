"""The verdict computed as the run goes equals the verdict of all the samples at once."""

from __future__ import annotations

import json

import numpy as np
import pytest

import harness
from recording_helpers import PAPER, TRIANGLE, record_synthetic_run
from swarm.formation.config import load_config
from swarm.formation.graph import Formation
from swarm.formation.running_verdict import RunningVerdict
from swarm.formation.verdict import verdict_from_states
from swarm.tools.recording.reader import read_run


def streamed(formation, times, positions, **options) -> dict:
    running = RunningVerdict(formation, **options)
    for t, p in zip(times, positions):
        running.add(float(t), p)
    return running.result()


@pytest.mark.slow
@pytest.mark.parametrize(
    "config, K, seconds",
    [
        (TRIANGLE, None, 3.0),  # converges
        (PAPER, None, 6.0),
        # too stiff for the step: blows up, with flips and non-finite errors (numpy warns)
        pytest.param(PAPER, 400.0, 2.0, marks=pytest.mark.filterwarnings("ignore::RuntimeWarning")),
    ],
)
def test_on_recorded_runs_the_running_verdict_is_exactly_the_batch_one(
    tmp_path, config, K, seconds
):
    path = tmp_path / "run.mcap"
    record_synthetic_run(path, config, seconds, K=K)
    run = read_run(path)
    batch = verdict_from_states(run.formation, run.times, run.positions)
    assert streamed(run.formation, run.times, run.positions) == batch  # floats included


@pytest.mark.parametrize("plain", [True, False], ids=["plain-floats", "numpy"])
def test_flips_convergence_and_a_nan_sample_are_tracked_like_the_batch(monkeypatch, plain):
    from swarm.formation import running_verdict

    if not plain:  # a formation this small is measured on plain floats unless told otherwise
        monkeypatch.setattr(running_verdict, "PLAIN_MAX", 0)
    formation = Formation(load_config(TRIANGLE))
    assert RunningVerdict(formation)._sample_metrics.plain is plain
    rng = np.random.default_rng(7)
    target = formation.initial_positions()[0]
    for trial in range(20):
        length = int(rng.integers(1, 60))
        positions = target + rng.normal(
            scale=rng.choice([1e-4, 0.3, 2.0]), size=(length, formation.n, 2)
        )
        if trial % 5 == 0:
            positions[rng.integers(length)] = np.nan
        times = np.cumsum(rng.uniform(0.01, 0.05, size=length))
        assert streamed(formation, times, positions) == verdict_from_states(
            formation, times, positions
        )


def test_a_tail_longer_than_its_capacity_is_thinned_and_says_so():
    formation = Formation(load_config(TRIANGLE))
    rng = np.random.default_rng(1)
    length = 2000
    positions = formation.initial_positions()[0] + rng.normal(scale=0.05, size=(length, 3, 2))
    times = np.arange(length) * 0.02
    exact = verdict_from_states(formation, times, positions)
    small = streamed(formation, times, positions, tail_capacity=64)
    steady = small.pop("steady_error")
    assert steady["stride"] > 1
    assert small == {k: v for k, v in exact.items() if k != "steady_error"}
    # an evenly spaced subsample of the tail: close to the exact figures, not equal
    assert steady["median"] == pytest.approx(exact["steady_error"]["median"], rel=0.2)
    # 250 samples: a tail of 62 fits in 64, so exact
    assert streamed(
        formation, times[:250], positions[:250], tail_capacity=64
    ) == verdict_from_states(formation, times[:250], positions[:250])


def test_a_sample_leaves_nothing_behind_in_memory():
    import gc
    import tracemalloc

    formation = Formation(load_config(TRIANGLE))
    running = RunningVerdict(formation)
    p = formation.initial_positions()[0]
    for index in range(100):
        running.add(index * 0.02, p)
    tracemalloc.start()
    try:
        gc.collect()
        before = tracemalloc.get_traced_memory()[0]
        for index in range(100, 600):
            running.add(index * 0.02, p)
        gc.collect()
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    # the tail of 150 samples is in the ring allocated at the start (as Python floats: 5 kB)
    assert grown < 1000, f"{grown} bytes for 500 samples"


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(120)
def test_a_real_noisy_wall_clock_run_records_the_verdict_analyze_recomputes(tmp_path):
    recording = tmp_path / "noisy.mcap"
    up = harness.run_swarm(
        "up",
        TRIANGLE,
        "--duration",
        "3",
        "--noise",
        "0.01",
        "--record",
        recording,
        "--json",
        timeout=90,
    )
    assert up.returncode in (0, 3), up.stderr[-2000:]
    verdict = json.loads(up.stdout)
    run = read_run(recording)
    batch = verdict_from_states(run.formation, run.times, run.positions)
    assert {k: verdict[k] for k in batch} == batch
    assert verdict["samples"] > 100 and verdict["steady_error"]["median"] is not None


@pytest.mark.parametrize("plain", [True, False], ids=["plain-floats", "numpy"])
@pytest.mark.parametrize("config", [TRIANGLE, PAPER])
def test_one_samples_metrics_are_those_of_the_metrics_module_to_the_bit(config, plain):
    from swarm.formation.metrics import edge_errors, flipped
    from swarm.formation.running_verdict import _SampleMetrics

    formation = Formation(load_config(config))
    metrics = _SampleMetrics(formation, plain=plain)
    assert metrics.plain is plain
    rng = np.random.default_rng(7)
    with np.errstate(all="ignore"):  # overflowing samples warn, in both
        for index in range(3000):
            scale = 10.0 ** rng.uniform(-300, 300) if index % 3 == 0 else rng.uniform(0.1, 10)
            p = rng.normal(size=(formation.n, 2)) * scale
            if index % 7 == 0:
                p[rng.integers(formation.n), rng.integers(2)] = rng.choice(
                    [np.inf, -np.inf, np.nan]
                )
            if index % 11 == 0:
                p[:] = p[0]  # every edge of length 0, every area 0
            if index % 13 == 0:
                p = np.asfortranarray(p)
            error, wrong_side = metrics(p)
            expected = edge_errors(formation, p).max(axis=-1)
            assert type(error) is float and type(wrong_side) is int
            assert np.float64(error).tobytes() == np.float64(expected).tobytes()
            bits = [bool(wrong_side >> c & 1) for c in range(len(formation.cliques))]
            assert wrong_side >> len(formation.cliques) == 0
            assert np.array_equal(bits, flipped(formation, p))
