"""Property tests: config validation never crashes, and valid fault sections behave.

Any document either parses or raises ConfigError whose lines are single
`place: problem` lines; nothing else escapes. Valid fault sections round-trip,
and the injector built from them never delivers before sending, keeps FIFO
order unless reordering is allowed, and is reproducible from its seed.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm.formation.errors import ConfigError
from swarm.formation.faults_config import FaultsConfig
from swarm.runtime.run_config import parse_config
from swarm.sim_bridge.faults import FaultInjector
from tiers import examples

TRIANGLE = {"name": "t", "d": 1.0, "K": 20.0, "triangles": [[1, 2, 3]]}

junk = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8)
    | st.sampled_from(
        ["*", "sense", "cmd", "both", "iid", "gilbert_elliott", "deaf", "mute", "uniform"]
    ),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)

FAULT_KEYS = ["agent", "direction", "delay", "loss", "duplicate", "ms", "jitter_ms", "jitter", "reorder",
              "kind", "p", "r", "loss_good", "loss_bad", "start", "end", "seed", "links", "outages"]  # fmt: skip

near_faults = st.recursive(
    junk,
    lambda inner: (
        st.dictionaries(st.sampled_from(FAULT_KEYS), inner, max_size=5)
        | st.lists(inner, max_size=3)
    ),
    max_leaves=16,
)

CONFIG_KEYS = list(TRIANGLE) + ["kappa", "v_max", "extra_edges", "target", "initial", "rate_hz", "plant_hz",
                                "cmd_timeout", "stale_after", "seed", "transport", "faults", "bogus"]  # fmt: skip


def assert_parses_or_explains(document) -> None:
    try:
        parse_config(document)
    except ConfigError as error:
        assert error.lines, "a ConfigError must say what is wrong"
        for line in error.lines:
            assert "\n" not in line and ": " in line, line


@pytest.mark.slow
@settings(max_examples=examples(150), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(faults=near_faults)
def test_any_faults_section_parses_or_gives_one_line_per_problem(faults):
    assert_parses_or_explains({**TRIANGLE, "faults": faults})


@settings(max_examples=examples(150), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(changes=st.dictionaries(st.sampled_from(CONFIG_KEYS), junk, max_size=4))
def test_any_config_document_parses_or_gives_one_line_per_problem(changes):
    assert_parses_or_explains({**TRIANGLE, **changes})


probability = st.floats(0, 1)
millis = st.floats(0, 500)
delay = st.builds(
    lambda ms, jitter, kind, reorder: {
        "ms": ms, "jitter_ms": min(jitter, ms) if kind == "uniform" else jitter, "jitter": kind, "reorder": reorder
    },
    millis, millis, st.sampled_from(["normal", "uniform"]), st.booleans(),
)  # fmt: skip
loss = st.one_of(
    st.builds(lambda p: {"kind": "iid", "p": p}, probability),
    st.builds(
        lambda p, r, g, b: {"kind": "gilbert_elliott", "p": p, "r": r, "loss_good": g, "loss_bad": b},
        probability, st.floats(0.01, 1), probability, probability,
    ),
)  # fmt: skip
rule = st.fixed_dictionaries(
    {},
    optional={
        "agent": st.sampled_from(["*", 1, 2, 3]),
        "direction": st.sampled_from(["sense", "cmd", "both"]),
        "delay": delay,
        "loss": loss,
        "duplicate": probability,
    },
)
outage = st.builds(
    lambda agent, kind, start, length: {"agent": agent, "kind": kind, "start": start, "end": start + length},
    st.sampled_from(["*", 1, 2, 3]), st.sampled_from(["deaf", "mute"]), st.floats(0, 2), st.floats(0.01, 1),
)  # fmt: skip
valid_faults = st.fixed_dictionaries(
    {"links": st.lists(rule, max_size=3), "outages": st.lists(outage, max_size=2)},
    optional={"seed": st.integers(0, 2**31)},
)


@settings(max_examples=examples(150), deadline=None)
@given(faults=valid_faults)
def test_a_valid_faults_section_parses_and_survives_a_json_round_trip(faults):
    config = parse_config({**TRIANGLE, "faults": faults})
    assert parse_config(config.model_dump(mode="json")) == config


def schedule(faults: FaultsConfig, seed: int) -> list:
    injector = FaultInjector(faults, agents=[1, 2, 3], seed=seed)
    log = []
    for step in range(60):
        t = step * 0.05
        for agent in (1, 2, 3):
            for direction in ("sense", "cmd"):
                for d in injector.submit(agent, direction, {"seq": step}, t):
                    log.append((agent, direction, step, d.deliver_at, d.tag))
    released = injector.due(math.inf)
    return log, released


@settings(max_examples=examples(100), deadline=None)
@given(faults=valid_faults, seed=st.integers(0, 2**32 - 1))
def test_the_injector_never_delivers_early_keeps_fifo_when_asked_and_repeats_from_its_seed(
    faults, seed
):
    model = FaultsConfig.model_validate(faults)
    log, released = schedule(model, seed)
    assert (log, [d.deliver_at for d in released]) == (
        (again := schedule(model, seed))[0],
        [d.deliver_at for d in again[1]],
    )
    assert all(d.deliver_at >= d.sent_at for d in released)
    assert [d.deliver_at for d in released] == sorted(d.deliver_at for d in released)
    for agent in (1, 2, 3):
        for direction in ("sense", "cmd"):
            link = model.link(agent, direction)
            if link.delay is not None and link.delay.reorder:
                continue
            seqs = [d.msg["seq"] for d in released if d.agent == agent and d.direction == direction]
            assert seqs == sorted(seqs), (agent, direction)
