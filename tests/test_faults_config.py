"""The `faults:` config section: what it accepts, and one clear line for what it does not."""

from __future__ import annotations

import pytest
import yaml

import swarm.formation.faults_config as faults_config
from swarm.formation.config import parse_config
from swarm.formation.errors import ConfigError

TRIANGLE = {"name": "t", "d": 1.0, "K": 20.0, "triangles": [[1, 2, 3]]}


def with_faults(faults) -> dict:
    return {**TRIANGLE, "faults": faults}


def problems(faults) -> list[str]:
    with pytest.raises(ConfigError) as error:
        parse_config(with_faults(faults))
    return error.value.lines


def test_the_documented_example_section_is_valid_and_means_what_it_says():
    doc = faults_config.__doc__
    example = doc[doc.index("    faults:") : doc.index("Delays count")]
    four_agents = {**TRIANGLE, "triangles": [[1, 2, 3], [3, 2, 4]]}
    faults = parse_config({**four_agents, **yaml.safe_load(example)}).faults
    assert faults.seed == 7
    assert faults.link(3, "cmd").loss.kind == "gilbert_elliott"
    assert faults.link(3, "sense").loss.p == 0.1
    assert faults.link(1, "sense").delay.jitter_ms == 10
    assert [o.kind for o in faults.outages] == ["deaf", "mute"]


def test_a_config_without_faults_or_with_null_faults_has_none():
    assert parse_config(TRIANGLE).faults.empty
    assert parse_config(with_faults(None)).faults.empty


def test_a_faults_section_survives_a_json_round_trip_unchanged():
    config = parse_config(
        with_faults(
            {
                "seed": 3,
                "links": [{"agent": "*", "delay": {"ms": 10, "jitter_ms": 2}, "duplicate": 0.1}],
                "outages": [{"agent": 2, "kind": "mute", "start": 1, "end": 2}],
            }
        )
    )
    again = parse_config(config.model_dump(mode="json"))
    assert again == config and not again.faults.empty


@pytest.mark.parametrize(
    "faults, line",
    [
        ({"links": [{"loss": {"p": 1.5}}]}, "faults.links[0].loss.p: must be in [0, 1]"),
        (
            {"links": [{}, {"loss": {"p": float("nan")}}]},
            "faults.links[1].loss.p: must be in [0, 1]",
        ),
        ({"links": [{"duplicate": -0.1}]}, "faults.links[0].duplicate: must be in [0, 1]"),
        (
            {"links": [{"delay": {"ms": -5}}]},
            "faults.links[0].delay.ms: must be a finite number >= 0",
        ),
        (
            {"links": [{"delay": {"ms": float("inf")}}]},
            "faults.links[0].delay.ms: must be a finite number >= 0",
        ),
        (
            {"links": [{"delay": {"ms": 5, "jitter_ms": 10, "jitter": "uniform"}}]},
            "faults.links[0].delay: uniform jitter_ms must not exceed ms (the delay would go negative)",
        ),
        (
            {"links": [{"delay": {"ms": 5, "jiter_ms": 1}}]},
            "faults.links[0].delay.jiter_ms: unknown key; did you mean 'jitter_ms'?",
        ),
        (
            {"links": [{"agent": 0}]},
            "faults.links[0].agent: must be an agent id (1, 2, ...) or '*'",
        ),
        (
            {"links": [{"agent": "all"}]},
            "faults.links[0].agent: must be an agent id (1, 2, ...) or '*'",
        ),
        ({"links": [{"agent": 9}]}, "faults.links[0].agent: no agent 9 in this formation"),
        (
            {"links": [{"direction": "up"}]},
            "faults.links[0].direction: Input should be 'sense', 'cmd', 'both' or 'peer'",
        ),
        (
            {"links": [{"loss": {"kind": "gilbert_elliott", "p": 0.1}}]},
            "faults.links[0].loss: gilbert_elliott needs r, the P(bad -> good) per message",
        ),
        (
            {"links": [{"loss": {"p": 0.1, "r": 0.5}}]},
            "faults.links[0].loss: r is a gilbert_elliott parameter; set kind: gilbert_elliott",
        ),
        (
            {"links": [{"loss": {"kind": "gilbert_elliott", "p": 0.1, "r": 0}}]},
            "faults.links[0].loss: r = 0 makes the bad state permanent; use an outage instead",
        ),
        (
            {"outages": [{"agent": 2, "kind": "deaf", "start": 2, "end": 1}]},
            "faults.outages[0]: end must be after start",
        ),
        (
            {"outages": [{"agent": 4, "kind": "deaf", "start": 0, "end": 1}]},
            "faults.outages[0].agent: no agent 4 in this formation",
        ),
        (
            {"outages": [{"agent": 2, "start": 0, "end": 1}]},
            "faults.outages[0].kind: Field required",
        ),
        ({"drop": 0.1}, "faults.drop: unknown key"),
        ([0.1], "faults: expected a mapping"),
        ({"links": {"agent": 1}}, "faults.links: expected a list"),
    ],
)
def test_a_bad_faults_section_gives_one_clear_line(faults, line):
    assert problems(faults) == [line]


def test_every_problem_in_a_faults_section_is_reported_at_once():
    lines = problems({"links": [{"loss": {"p": 2}}, {"duplicate": 3}], "outages": [{"agent": 2}]})
    assert lines == [
        "faults.links[0].loss.p: must be in [0, 1]",
        "faults.links[1].duplicate: must be in [0, 1]",
        "faults.outages[0].kind: Field required",
        "faults.outages[0].start: Field required",
        "faults.outages[0].end: Field required",
    ]
