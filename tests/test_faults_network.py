"""Faults through the real path: `swarm up --lockstep` with fault flags or a `faults:`
section, real agent processes over zenoh on loopback, read back from the MCAP file."""

from __future__ import annotations

import collections
import json
from pathlib import Path

import pytest
import yaml

import harness

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = ROOT / "configs" / "triangle.yaml"

pytestmark = [pytest.mark.network, pytest.mark.slow]


def swarm_up(*args, timeout: float = 120.0) -> tuple[int, dict, str]:
    """Run `swarm up ... --json` (tests/harness.py); (exit code, verdict, stderr)."""
    result = harness.run_swarm("up", *args, "--json", timeout=timeout)
    verdict = json.loads(result.stdout) if result.returncode in (0, 3) else {}
    return result.returncode, verdict, result.stderr


def topics(path: Path) -> dict[str, list[dict]]:
    from mcap.reader import make_reader

    found = collections.defaultdict(list)
    with path.open("rb") as handle:
        for _schema, channel, message in make_reader(handle).iter_messages(log_time_order=False):
            found[channel.topic].append(json.loads(message.data))
    return found


@pytest.mark.timeout(180)
def test_delay_and_loss_flags_show_up_in_every_message_and_in_the_faults_topic(tmp_path):
    record = tmp_path / "run.mcap"
    code, verdict, err = swarm_up(
        TRIANGLE,
        "--lockstep",
        "--duration",
        "2",
        "--record",
        record,
        "--delay-ms",
        "20",
        "--drop",
        "0.3",
    )
    assert code in (0, 3), err
    recorded = topics(record)
    faults = recorded["/faults"]
    for agent in (1, 2, 3):
        senses = recorded[f"/agent/{agent}/sense"]
        lost = [s for s in senses if s["delivered_at"] is None]
        delivered = [s for s in senses if s["delivered_at"] is not None]
        # Every loss is recorded once on the message and once in /faults, and counted.
        drops = [
            f
            for f in faults
            if f["kind"] == "drop" and f["agent"] == agent and f["direction"] == "sense"
        ]
        assert len(lost) == len(drops) == verdict["per_agent"][str(agent)]["sense_dropped"]
        assert {s["fault"] for s in lost} == {"drop"} and all(s["age"] is None for s in lost)
        assert 0.15 < len(lost) / len(senses) < 0.45  # 0.3 of ~100, with room
        # A fixed 20 ms delay in plant time, delivered at the next 5 ms plant step at most.
        ages = [s["age"] for s in delivered]
        assert min(ages) >= 0.02 - 1e-9 and max(ages) <= 0.025 + 1e-9
        assert {s["fault"] for s in delivered} == {"delay"}
        cmd_drops = [
            f
            for f in faults
            if f["kind"] == "drop" and f["agent"] == agent and f["direction"] == "cmd"
        ]
        assert 0.15 < len(cmd_drops) / verdict["per_agent"][str(agent)]["sent"] < 0.45


@pytest.mark.timeout(180)
def test_a_scheduled_deaf_outage_silences_one_agent_in_its_window_and_it_counts_stale_ticks(
    tmp_path,
):
    config = yaml.safe_load(TRIANGLE.read_text())
    config["faults"] = {"outages": [{"agent": 3, "kind": "deaf", "start": 0.4, "end": 1.0}]}
    path = tmp_path / "deaf.yaml"
    path.write_text(yaml.safe_dump(config))
    record = tmp_path / "run.mcap"
    code, verdict, err = swarm_up(path, "--lockstep", "--duration", "1.5", "--record", record)
    assert code in (0, 3), err
    recorded = topics(record)
    outage = [(f["phase"], f["t"]) for f in recorded["/faults"] if f["kind"] == "outage"]
    assert outage == [("start", 0.4), ("end", 1.0)]
    lost = [s["t"] for s in recorded["/agent/3/sense"] if s["delivered_at"] is None]
    assert lost and 0.4 - 1e-9 <= min(lost) and max(lost) < 1.0
    assert len(lost) == pytest.approx(0.6 * 50, abs=1)
    assert all(s["delivered_at"] is not None for a in (1, 2) for s in recorded[f"/agent/{a}/sense"])
    # Deaf for 0.6 s with stale_after 0.2 s: about 0.4 s of ticks command zero.
    assert 15 <= verdict["per_agent"]["3"]["stale_ticks"] <= 25
    assert verdict["per_agent"]["1"]["stale_ticks"] == 0


@pytest.mark.timeout(240)
def test_two_lockstep_runs_with_one_seed_and_random_faults_are_identical(tmp_path):
    flags = [
        "--lockstep",
        "--duration",
        "1.5",
        "--delay-ms",
        "15",
        "--jitter-ms",
        "10",
        "--burst",
        "moderate",
        "--seed",
        "11",
    ]
    runs = []
    for name in ("a", "b"):
        record = tmp_path / f"{name}.mcap"
        code, verdict, err = swarm_up(TRIANGLE, *flags, "--record", record)
        assert code in (0, 3), err
        recorded = topics(record)
        runs.append((recorded["/state"], recorded["/faults"]))
    (state_a, faults_a), (state_b, faults_b) = runs
    assert len(faults_a) > 100 and {f["kind"] for f in faults_a} >= {"delay", "drop"}
    assert state_a == state_b
    assert faults_a == faults_b
