"""The twin (formation/twin.py) against real lockstep runs, and its own rules.

The contract: for a lockstep run with no process faults, the twin's state sequence
equals the recorded `/state`, bit for bit (the twin does the same floating-point
operations in the same order). On a mismatch the test names the first sample and
agent where the two part.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

import harness
from swarm.formation.config import load_config, parse_config
from swarm.formation.twin import run_twin, unsupported

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = ROOT / "configs" / "triangle.yaml"
PAPER = ROOT / "configs" / "paper-fig1.yaml"

FAULTS = {
    "none": {},
    "delay_jitter": {
        "links": [
            {
                "agent": "*",
                "direction": "both",
                "delay": {"ms": 40, "jitter_ms": 15, "reorder": True},
            }
        ]
    },
    "iid_loss": {
        "links": [
            {"agent": "*", "direction": "both", "loss": {"kind": "iid", "p": 0.3}},
            {"agent": 2, "direction": "sense", "delay": {"ms": 12}},
        ]
    },
    "ge_duplicates": {
        "links": [
            {
                "agent": "*",
                "direction": "both",
                "duplicate": 0.3,
                "delay": {"ms": 20, "jitter_ms": 8, "jitter": "uniform"},
                "loss": {"kind": "gilbert_elliott", "p": 0.1, "r": 0.3},
            }
        ]
    },
    "outages": {
        "links": [{"agent": "*", "direction": "cmd", "delay": {"ms": 10}}],
        "outages": [
            {"agent": 3, "kind": "deaf", "start": 0.3, "end": 0.8},
            {"agent": "*", "kind": "mute", "start": 0.5, "end": 1.1},
        ],
    },
}


def first_difference(times, recorded: np.ndarray, twin: np.ndarray) -> str | None:
    """None if the two (T, n, 2) sequences are equal (a value missing from a recording
    matches a non-finite one), else where they first part."""
    if recorded.shape != twin.shape:
        return f"recorded {recorded.shape[0]} samples, the twin {twin.shape[0]}"
    same = (recorded == twin) | (~np.isfinite(recorded) & ~np.isfinite(twin))
    if same.all():
        return None
    sample, agent, _ = np.argwhere(~same)[0]
    return (
        f"first difference at sample {sample} (t = {float(times[sample])!r}), agent {agent + 1}: "
        f"recorded {recorded[sample, agent].tolist()}, twin {twin[sample, agent].tolist()} "
        f"(max |difference| {np.nanmax(np.abs(recorded - twin)):.3g})"
    )


def test_a_difference_is_reported_at_its_first_sample_and_agent():
    times = np.arange(4) * 0.02
    recorded = np.zeros((4, 3, 2))
    twin = recorded.copy()
    assert first_difference(times, recorded, twin) is None
    twin[2, 1, 0] = 1e-15
    twin[3, 0, 0] = 1.0
    assert first_difference(times, recorded, twin).startswith(
        "first difference at sample 2 (t = 0.04), agent 2"
    )


def test_twin_mirrors_the_runtime_constants():
    from swarm.agent import agent_bus, core
    from swarm.formation import twin
    from swarm.runtime import messages

    assert twin.STALE_TOLERANCE == core.STALE_TOLERANCE
    assert twin.MAX_ABS == messages.MAX_ABS
    assert twin.RING_SLOTS == agent_bus.LOCKSTEP_SLOTS <= core.MAX_PER_TICK


@pytest.mark.slow
def test_a_batch_gives_each_run_what_it_gives_alone():
    base = yaml.safe_load(TRIANGLE.read_text())
    configs = []
    for seed, faults in enumerate(FAULTS.values()):
        data = dict(
            base, seed=seed, K=[2.0, 20.0][seed % 2], v_max=[None, 1.5][seed % 2], faults=faults
        )
        configs.append(parse_config(data))
    together = run_twin(configs, 1.5)
    for b, config in enumerate(configs):
        alone = run_twin([config], 1.5)
        assert first_difference(alone.times, together.positions(b), alone.positions(0)) is None


def test_faults_change_the_trajectory_and_seeds_change_the_faults():
    config = load_config(TRIANGLE)
    faulty = parse_config(dict(config.model_dump(mode="json"), faults=FAULTS["ge_duplicates"]))
    runs = run_twin([config, faulty, faulty], 1.0, seeds=[0, 0, 1])
    assert not np.array_equal(runs.positions(0), runs.positions(1))
    assert not np.array_equal(runs.positions(1), runs.positions(2))


@pytest.mark.slow
def test_until_converged_ends_a_run_after_a_second_converged():
    config = load_config(TRIANGLE)
    full = run_twin([config], 20.0)
    early = run_twin([config], 20.0, until_converged=True)
    verdict = early.verdict(0)
    assert verdict["converged"] and early.ends[0] < full.ends[0]
    assert early.run_times(0)[-1] == pytest.approx(verdict["convergence_time"] + 1.0, abs=0.021)


def test_a_config_section_the_twin_does_not_model_is_refused_in_one_line(monkeypatch):
    from pydantic import Field, create_model

    from swarm.formation.config import FormationConfig

    assert unsupported(load_config(TRIANGLE)) is None
    Extended = create_model(
        "Extended", __base__=FormationConfig, sensing=(dict, Field(default_factory=dict))
    )
    data = yaml.safe_load(TRIANGLE.read_text())
    assert unsupported(Extended.model_validate(data)) is None  # at its default: ideal sensing
    problem = unsupported(Extended.model_validate(dict(data, sensing={"noise": 0.1})))
    assert problem and "sensing" in problem and "\n" not in problem
    with pytest.raises(ValueError, match="sensing"):
        run_twin([Extended.model_validate(dict(data, sensing={"noise": 0.1}))], 1.0)


def _lockstep_case(tmp_path, source: Path, faults: dict, seed: int, duration: float, **changes):
    data = yaml.safe_load(source.read_text())
    data.update(changes)
    data["faults"] = faults
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(data))
    record = tmp_path / "run.mcap"
    result = harness.run_swarm(
        "up",
        path,
        "--lockstep",
        "--duration",
        f"{duration:g}",
        "--seed",
        str(seed),
        "--record",
        record,
        "--json",
        timeout=150,
    )
    assert result.returncode in (0, 3), result.stderr[-2000:]
    from swarm.tools.recording.reader import read_run

    run = read_run(record)
    twin = run_twin([run.config], duration, seeds=[seed])
    return run, twin


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(200)
@pytest.mark.parametrize(
    "faults, seed", [(name, 5 * (index % 2)) for index, name in enumerate(FAULTS)]
)
def test_the_twin_reproduces_a_lockstep_run_of_the_triangle_bit_for_bit(tmp_path, faults, seed):
    # v_max and a low K on every other case: the saturation path is part of the contract too
    # (one seed a fault kind: the paper's cases below add a second seed of each)
    run, twin = _lockstep_case(
        tmp_path,
        TRIANGLE,
        FAULTS[faults],
        seed,
        2.0,
        v_max=1.5 if seed else None,
        K=2.0 if seed else 20.0,
    )
    assert len(run.times) == 101
    problem = first_difference(run.times, run.positions, twin.positions(0))
    assert problem is None, problem


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(200)
@pytest.mark.parametrize("faults, seed", [(name, index + 1) for index, name in enumerate(FAULTS)])
def test_the_twin_reproduces_a_lockstep_run_of_the_paper_formation_bit_for_bit(
    tmp_path, faults, seed
):
    run, twin = _lockstep_case(
        tmp_path, PAPER, FAULTS[faults], seed, 1.2, v_max=2.0 if seed == 3 else None
    )
    problem = first_difference(run.times, run.positions, twin.positions(0))
    assert problem is None, problem
    assert math.isclose(run.times[-1], 1.2)
