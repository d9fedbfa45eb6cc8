"""What an outsider's messages on an agent's own keys can do to a run (issue 26): a message
longer than `MAX_MESSAGE_BYTES` is refused, counted and not recorded; a flood of valid
commands with lower `seq`s does not displace the agent's own."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from test_chaos import TRIANGLE, Up, read_topic

pytestmark = [pytest.mark.chaos, pytest.mark.network, pytest.mark.slow]


def _stranger(up: Up):
    from swarm.runtime.run_config import TransportConfig
    from swarm.runtime.session import open_session, zenoh_config

    endpoint = up.endpoint()
    up.wait_started()
    return open_session(zenoh_config(TransportConfig(), "agent", connect=[endpoint]))


def _largest_recorded(path: Path, topic: str) -> int:
    from mcap.reader import make_reader

    with path.open("rb") as handle:
        sizes = [
            len(message.data)
            for _schema, channel, message in make_reader(handle).iter_messages()
            if channel.topic == topic
        ]
    assert sizes, f"nothing recorded on {topic}"
    return max(sizes)


@pytest.mark.timeout(90)
def test_an_oversized_message_is_refused_counted_and_its_body_not_recorded(tmp_path):
    """Setup: the triangle, wall clock, recorded, 4 s.
    Fault: five valid commands for agent 1 padded to 200 kB (a seq far ahead of its own) on
    its cmd key, and five padded measurements on agent 2's sense key.
    Expected: the bridge counts the five commands malformed and holds none of them (agent
    1's own commands keep being delivered, and nothing over the limit is recorded); agent 2
    counts the measurements malformed; the run converges."""
    import zenoh

    from swarm.runtime.keys import Keys
    from swarm.runtime.messages import MAX_MESSAGE_BYTES

    up = Up(tmp_path, TRIANGLE, "--duration", "4")
    session = _stranger(up)
    keys = Keys(up.run)
    pad = b" " * 200_000
    cmd = b'{"v":1,"seq":900000000,"t":1.0,"u":[0.0,0.0],"sense_seq":null}' + pad
    sense = b'{"v":1,"seq":900000000,"t":1.0,"rel":{"1":[1.0,0.0]}}' + pad
    try:
        block = dict(congestion_control=zenoh.CongestionControl.BLOCK)
        to_cmd = session.declare_publisher(keys.cmd(1), **block)
        to_sense = session.declare_publisher(keys.sense(2), **block)
        for _ in range(5):
            to_cmd.put(cmd)
            to_sense.put(sense)
            time.sleep(0.1)
        to_cmd.undeclare()
        to_sense.undeclare()
    finally:
        session.close()
    code = up.wait(60)
    assert code == 0, (code, up.stderr[-2000:])
    verdict = up.verdict
    final = {s["id"]: s for s in read_topic(up.record, "/status") if s["final"]}
    row = verdict["per_agent"]["1"]
    assert row["malformed"] == 5 + final[1]["malformed"], row
    assert row["delivered"] >= 0.8 * final[1]["sent"], row  # its own still reach the plant
    assert final[2]["malformed"] == 5
    assert _largest_recorded(up.record, "/agent/1/cmd") < MAX_MESSAGE_BYTES
    assert _largest_recorded(up.record, "/agent/2/sense") < MAX_MESSAGE_BYTES


@pytest.mark.timeout(90)
def test_a_flood_of_older_commands_on_an_agents_key_does_not_displace_its_own(tmp_path):
    """Setup: the triangle, wall clock, recorded, 5 s.
    Fault: for 2 s, a valid command with seq 0 on agent 3's cmd key every millisecond, so
    that nearly every plant step takes one after agent 3's own.
    Expected: the bridge keeps the command with the highest seq of each plant step, so
    agent 3's own commands are delivered as often as agent 2's (unflooded) are; the flood
    is counted superseded; the run converges."""
    import zenoh

    from swarm.runtime.keys import Keys

    up = Up(tmp_path, TRIANGLE, "--duration", "5")
    session = _stranger(up)
    keys = Keys(up.run)
    flood = b'{"v":1,"seq":0,"t":0.0,"u":[0.0,0.0],"sense_seq":null}'
    sent = 0
    try:
        publisher = session.declare_publisher(
            keys.cmd(3), congestion_control=zenoh.CongestionControl.BLOCK
        )
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            publisher.put(flood)
            sent += 1
            time.sleep(0.001)
        publisher.undeclare()
    finally:
        session.close()
    code = up.wait(60)
    assert code == 0, (code, up.stderr[-2000:])
    verdict = up.verdict
    final = {s["id"]: s for s in read_topic(up.record, "/status") if s["final"]}
    share = {a: verdict["per_agent"][str(a)]["delivered"] / final[a]["sent"] for a in (2, 3)}
    print(f"{sent} flood commands; delivered/sent {share}")
    assert share[3] >= share[2] - 0.05, (share, verdict["per_agent"]["3"])
    assert verdict["per_agent"]["3"]["superseded"] >= 0.5 * sent
