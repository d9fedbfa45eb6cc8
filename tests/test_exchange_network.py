"""Peer mode (`exchange: peer`, docs/exchange.md) through real processes over zenoh: lockstep
peer runs equal the peer twin (formation/exchange_twin.py) bit for bit, under faults on the
agent-to-agent links and localisation errors, and the recording keeps every broadcast."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

import harness
from swarm.formation.twin import run_twin

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper-fig1.yaml"
FOUR = {"name": "four-peer", "d": 1.0, "K": 20.0, "triangles": [[1, 2, 3], [3, 2, 4]]}

PEER_FAULTS = {
    "none": {},
    "delay_jitter": {
        "links": [{"direction": "peer", "delay": {"ms": 30, "jitter_ms": 15, "reorder": True}}]
    },
    "iid_loss": {
        "links": [
            {"direction": "peer", "loss": {"kind": "iid", "p": 0.3}},
            {"direction": "peer", "sender": 2, "agent": 4, "delay": {"ms": 25}},
        ]
    },
    "ge_duplicates": {
        "links": [
            {
                "direction": "peer",
                "duplicate": 0.3,
                "delay": {"ms": 20, "jitter_ms": 8, "jitter": "uniform"},
                "loss": {"kind": "gilbert_elliott", "p": 0.1, "r": 0.3},
            }
        ]
    },
    # the localisation and command links' own faults and outages, and cut peer links
    "loc_cmd_outages": {
        "links": [
            {
                "direction": "sense",
                "delay": {"ms": 30, "jitter_ms": 20, "reorder": True},
                "loss": {"kind": "iid", "p": 0.2},
            },
            {"agent": 3, "direction": "cmd", "delay": {"ms": 15}, "duplicate": 0.3},
            {"direction": "peer", "delay": {"ms": 10}},
        ],
        "outages": [
            {"agent": 2, "kind": "deaf", "start": 0.4, "end": 0.7},
            {"agent": 4, "kind": "mute", "start": 0.8, "end": 1.0},
            {"kind": "link", "sender": 2, "agent": 4, "start": 0.3, "end": 1.2},
            {"kind": "link", "agent": 3, "start": 1.5, "end": 1.7},
        ],
    },
}


def _run(tmp_path, data: dict, seed: int, duration: float, *flags):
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
        *flags,
        timeout=150,
    )
    assert result.returncode in (0, 3), result.stderr[-2000:]
    from swarm.tools.recording.reader import read_run

    return json.loads(result.stdout), read_run(record), record


def _first_difference(run, twin):
    from test_twin import first_difference

    return first_difference(run.times, run.positions, twin.positions(0))


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(200)
def test_a_lockstep_run_with_direct_carriage_equals_the_peer_twin_bit_for_bit(tmp_path):
    """peer_carriage: direct: the agents subscribe to their parents' own `peer` keys; the
    bridge carries nothing between them, and a broadcast waits for the tick after its own."""
    data = dict(FOUR, exchange="peer", peer_carriage="direct")
    verdict, run, record = _run(tmp_path, data, 4, 2.0)
    twin = run_twin([run.config], 2.0, seeds=[4])
    problem = _first_difference(run, twin)
    assert problem is None, problem
    assert verdict["peer"]["carriage"] == "direct" and "links" not in verdict["peer"]
    assert verdict["peer"]["broadcasts"] == 4 * 100  # every agent, every tick, seen going by


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(200)
@pytest.mark.parametrize("carriage", ["simulated", "direct"])
def test_the_minimal_example_agent_speaks_peer_mode_from_the_protocol_alone(tmp_path, carriage):
    agent = ROOT / "examples" / "minimal_agent" / "agent.py"
    command = (
        f"python3 {agent} --id {{id}} --run {{run}} --connect {{connect}} --config {{config}} "
        "--lockstep {lockstep}"
    )
    data = dict(FOUR, exchange="peer", peer_carriage=carriage)
    verdict, run, _ = _run(tmp_path, data, 1, 2.0, "--agent-cmd-for", f"3,4={command}")
    twin = run_twin([run.config], 2.0, seeds=[1])
    problem = _first_difference(run, twin)
    assert problem is None, problem
    assert verdict["peer"]["broadcasts"] == 4 * 100


CHANNELS = {  # the radio between agents (`channel:`), with its own draws
    "range": {"range": 1.02, "exponent": 3.0, "shadowing_db": 2.0},
    "contention": {"slots": 3, "budget_hz": 50.0, "range": 5.0, "shadowing_db": 0.0},
}


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(200)
@pytest.mark.parametrize("channel", list(CHANNELS))
def test_a_lockstep_peer_run_with_the_radio_equals_the_peer_twin_bit_for_bit(tmp_path, channel):
    data = dict(FOUR, exchange="peer", channel=CHANNELS[channel])
    verdict, run, _ = _run(tmp_path, data, 2, 2.0)
    twin = run_twin([run.config], 2.0, seeds=[2])
    problem = _first_difference(run, twin)
    assert problem is None, problem
    links = verdict["peer"]["links"]
    assert any(0.0 < link["delivery_ratio"] < 1.0 for link in links.values()), links
    assert all(link["distance"] is not None for link in links.values())


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(200)
@pytest.mark.parametrize("faults", list(PEER_FAULTS))
def test_a_lockstep_peer_run_equals_the_peer_twin_bit_for_bit(tmp_path, faults):
    data = dict(FOUR, exchange="peer", faults=PEER_FAULTS[faults])
    if faults == "delay_jitter":  # with every localisation error as well
        data["localisation"] = {
            "noise": 0.01,
            "bias_sigma": 0.05,
            "bias_tau": 2.0,
            "common_bias_sigma": 0.5,
            "heading_bias_deg": 5.0,
            "heading_noise_deg": 1.0,
        }
    verdict, run, record = _run(tmp_path, data, 3, 2.0)
    assert run.config.exchange == "peer"
    twin = run_twin([run.config], 2.0, seeds=[3])
    assert len(run.times) == 101
    problem = _first_difference(run, twin)
    assert problem is None, problem
    links = verdict["peer"]["links"]
    assert set(links) == {"1->2", "1->3", "2->3", "2->4", "3->4"}
    if faults == "none":
        assert all(link["delivery_ratio"] == 1.0 for link in links.values())
    if faults == "iid_loss":
        assert all(link["dropped"] > 0 for link in links.values())
    if faults == "loc_cmd_outages":
        _check_outage_records(record, links)


def _check_outage_records(record, links) -> None:
    """The cut peer links on /faults with both ids (start, end, and each copy lost), and
    the localisation and command links' own faults beside them."""
    from mcap.reader import make_reader

    outages, cut, own = set(), set(), set()
    with open(record, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=["/faults"]):
            fault = json.loads(message.data)
            if fault["kind"] == "outage" and fault["direction"] == "peer":
                outages.add((fault["from"], fault["agent"], fault["phase"], fault["t"]))
            elif fault.get("cause") == "outage" and fault["direction"] == "peer":
                cut.add((fault["from"], fault["agent"]))
            else:
                own.add((fault["direction"], fault["kind"]))
    assert {(2, 4, "start", 0.3), (2, 4, "end", 1.2), (1, 3, "end", 1.7)} <= outages
    assert cut == {(2, 4), (1, 3), (2, 3)}
    assert {("sense", "drop"), ("sense", "delay"), ("cmd", "duplicate")} <= own
    assert ("sense", "outage") in own and ("cmd", "outage") in own
    assert links["2->4"]["dropped"] >= 40  # 0.9 s of ticks at 50 Hz, all cut


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(200)
def test_the_paper_formation_under_exchange_peer_and_fault_flags_equals_its_twin(
    tmp_path,
):
    data = yaml.safe_load(PAPER.read_text())
    verdict, run, record = _run(
        tmp_path, data, 1, 1.2, "--exchange", "peer", "--delay-ms", "20", "--drop", "0.1"
    )
    # the flags went on the agent-to-agent links, not on the localisation or command links
    assert run.config.faults.links[-1].direction == "peer"
    twin = run_twin([run.config], 1.2, seeds=[1])
    problem = _first_difference(run, twin)
    assert problem is None, problem
    # the bridge's own links are clean
    assert all(
        row["lost"] == 0 and row["sense_dropped"] == 0 for row in verdict["per_agent"].values()
    )
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    with open(record, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/peer":
                copy = json.loads(message.data)
                assert {"id", "to", "seq", "sent_at", "delivered_at", "age", "fault"} <= set(copy)
            if channel.topic == "/faults":
                fault = json.loads(message.data)
                assert fault["direction"] == "peer" and "from" in fault
    assert counts["/peer"] > 0 and counts["/agent/3/loc"] > 0
    assert "/agent/3/sense" not in counts


@pytest.mark.network
@pytest.mark.parametrize(
    "args, line",
    [
        (["up", "{config}", "--exchange", "mesh"], "error: --exchange: must be sensed or peer"),
        (
            ["up", "{config}", "--exchange", "peer", "--noise", "0.1"],
            "error: sensing: models the relative-position sensor",
        ),
    ],
)
def test_bad_peer_flags_are_one_line(tmp_path, args, line):
    config = tmp_path / "four.yaml"
    config.write_text(yaml.safe_dump(FOUR))
    peer = tmp_path / "peer.yaml"
    peer.write_text(yaml.safe_dump(dict(FOUR, exchange="peer")))
    argv = [a.format(config=config, peer=peer, out=tmp_path / "out") for a in args]
    result = harness.run_swarm(*argv, timeout=60)
    assert result.returncode == 1, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(line), result.stderr
