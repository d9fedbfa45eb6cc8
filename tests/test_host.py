"""`swarm host`: the pure parts (id ranges, splitting) and bad input."""

from __future__ import annotations

import pytest

import harness
from harness import CONFIGS
from swarm.agent.host import format_ids, parse_ids, split_ids


def test_parse_ids_reads_ranges_single_ids_and_lists_in_order():
    assert parse_ids("1-5", 10) == [1, 2, 3, 4, 5]
    assert parse_ids("7", 10) == [7]
    assert parse_ids("9, 1-3,5-5", 10) == [1, 2, 3, 5, 9]
    assert parse_ids("2-4,3-6", 10) == [2, 3, 4, 5, 6]


@pytest.mark.parametrize(
    "spec, problem",
    [
        ("0-3", "outside"),
        ("1-11", "outside"),
        ("5-2", "backwards"),
        ("a-b", "not an id"),
        ("", "not an id"),
        ("1-", "not an id"),
        ("-3", "not an id"),
    ],
)
def test_parse_ids_names_the_problem_of_a_bad_spec(spec, problem):
    with pytest.raises(ValueError, match=problem):
        parse_ids(spec, 10)


def test_format_ids_is_the_inverse_of_parse_ids():
    for ids in ([1], [1, 2, 3, 7], [2, 4, 6], list(range(1, 251)), [1, 3, 4, 5, 10]):
        assert parse_ids(format_ids(ids), 250) == ids


def test_split_ids_gives_contiguous_nearly_equal_groups_covering_every_id_once():
    ids = list(range(1, 1001))
    groups = split_ids(ids, 3)
    assert [len(g) for g in groups] == [334, 333, 333]
    assert [a for g in groups for a in g] == ids
    assert split_ids([1, 2], 5) == [[1], [2]]  # never an empty host


@pytest.mark.network
@pytest.mark.parametrize("ids", ["0-3", "4", "3-1", "x"])
def test_swarm_host_with_bad_ids_prints_one_error_line_and_exits_1(ids):
    result = harness.run_swarm(
        "host",
        CONFIGS / "triangle.yaml",
        "--ids",
        ids,
        "--connect",
        harness.free_endpoint(),
        timeout=30,
    )
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "--ids" in lines[0], result.stderr


def test_swarm_up_with_hosts_starts_that_many_host_processes_sharing_the_ids_out_in_order():
    from swarm.formation.config import load_config
    from swarm.formation.graph import Formation
    from swarm.tools.launch.up import UpOptions, agent_commands

    formation = Formation(load_config(CONFIGS / "paper-fig1.yaml"))
    commands = agent_commands(
        "c.yaml", formation, "r", "tcp/127.0.0.1:7447", UpOptions(lockstep=True, hosts=3), ["swarm"]
    )
    assert [label for label, _ in commands] == ["host 1-4", "host 5-7", "host 8-10"]
    assert commands[0][1] == [
        "swarm",
        "host",
        "c.yaml",
        "--ids",
        "1-4",
        "--run",
        "r",
        "--connect",
        "tcp/127.0.0.1:7447",
        "--lockstep",
    ]
    alone = agent_commands("c.yaml", formation, "r", "e", UpOptions(), ["swarm"])
    assert [label for label, _ in alone] == [f"agent {a}" for a in range(1, 11)]
    assert alone[2][1] == ["swarm", "agent", "c.yaml", "--id", "3", "--run", "r", "--connect", "e"]


@pytest.mark.network
@pytest.mark.parametrize(
    "args, problem",
    [(["--hosts", "-1"], "--hosts"), (["--hosts", "2", "--misbehave", "2:hang"], "--hosts")],
)
def test_swarm_up_refuses_a_bad_hosts_option_with_one_line(args, problem):
    result = harness.run_swarm("up", CONFIGS / "triangle.yaml", *args, timeout=30)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and problem in lines[0], result.stderr
