"""Fuzz: random keys and payloads on every key of a running run (issue 26).

A stranger on the run's zenoh network puts pseudo-random payloads on every key of the run,
under canonical and non-canonical agent ids (leading zeros, other scripts' digits, a
5,001-digit id, wildcards), and declares liveliness tokens under such ids. The bridge and
every agent must live through it, and the bridge's counts must add up exactly: every
message under an id that is not one of the formation's, written canonically, is foreign;
every junk command and status on an agent's own key is malformed.
"""

from __future__ import annotations

import os
import random
import signal
import time

import pytest
from test_chaos import TRIANGLE, Up, events, read_topic

pytestmark = [pytest.mark.chaos, pytest.mark.network, pytest.mark.slow]

OURS = (1, 2, 3)
# Ids the bridge must not credit to any agent of the triangle.
NOT_OURS = [
    "0",
    "00",
    "03",
    "003",
    "\u0663",  # ARABIC-INDIC DIGIT THREE
    "\uff13",  # FULLWIDTH DIGIT THREE
    "+3",
    "-1",
    "1e0",
    "0x3",
    "4",
    "99",
    "1000001",
    "9" * 5001,
    "1" + "0" * 40,
    "*",
]


def junk(rng: random.Random) -> bytes:
    """A payload that is never a valid message (it starts with '#')."""
    kind = rng.randrange(5)
    if kind == 0:
        return b"#" + rng.randbytes(rng.randrange(0, 300))
    if kind == 1:
        return b"#" + b"[" * rng.randrange(1, 20_000)
    if kind == 2:
        return b'#{"v":1,"seq":%d,"t":0.5,"u":[0.1,0.2],"sense_seq":null}' % rng.randrange(10**6)
    if kind == 3:
        return b"#" + b"9" * rng.randrange(4000, 6000)  # a number past int()'s digit limit
    return b"#" + bytes(rng.randrange(0x80, 0x100) for _ in range(rng.randrange(1, 50)))


def anything(rng: random.Random, agent: int) -> bytes:
    """Junk or a valid message (for keys the bridge must not credit to anyone)."""
    if rng.random() < 0.5:
        return junk(rng)
    seq = rng.randrange(10**6)
    return b'{"v":1,"seq":%d,"t":1.0,"u":[%r,%r],"sense_seq":%d}' % (
        seq,
        rng.uniform(-1, 1),
        rng.uniform(-1, 1),
        seq,
    )


@pytest.mark.timeout(150)
@pytest.mark.parametrize("lockstep", [False, True], ids=["wall", "lockstep"])
def test_random_keys_and_payloads_on_every_key_kill_nobody_and_the_counts_add_up(
    tmp_path, lockstep
):
    """Setup: the triangle under `swarm up`, recorded, with a long --duration (ended by
    SIGINT once the fuzz is done), in wall-clock or lockstep mode.
    Fault: about 2 s of pseudo-random puts (seeded; the seed is printed) on the cmd, status
    and sense keys of the formation's agents and of ids that are not theirs, on the clock
    and state keys and on keys of the wrong shape; liveliness tokens under ids not theirs.
    Expected: the run ends with its verdict, exit 0; nobody died; every agent published
    its final status; the bridge counted every message under a foreign id as foreign and
    every junk command and status on an agent's own key as malformed, exactly."""
    import zenoh

    from swarm.runtime.keys import Keys
    from swarm.runtime.run_config import TransportConfig
    from swarm.runtime.session import open_session, zenoh_config

    seed = 2026 + lockstep
    print(f"fuzz seed {seed}")
    rng = random.Random(seed)
    up = Up(tmp_path, TRIANGLE, "--duration", "3000", *(["--lockstep"] if lockstep else []))
    endpoint = up.endpoint()
    keys = Keys(up.run)
    up.wait_started()
    session = open_session(zenoh_config(TransportConfig(), "agent", connect=[endpoint]))
    sent = {(agent, kind): 0 for agent in OURS for kind in ("cmd", "status")}
    foreign = 0
    try:
        block = dict(congestion_control=zenoh.CongestionControl.BLOCK)
        tokens = [
            session.liveliness().declare_token(keys.alive(who)) for who in NOT_OURS if who != "*"
        ]
        foreign += 2 * len(tokens)  # each seen twice by the bridge: declared, then undeclared
        targets = []  # (key, what the bridge makes of a message on it, agent)
        for agent in OURS:
            targets += [(keys.cmd(agent), "cmd", agent), (keys.status(agent), "status", agent)]
            targets += [(keys.sense(agent), "unheard", agent)]  # the agent counts these
        for who in NOT_OURS:
            for kind in ("cmd", "status"):
                targets.append((f"{keys.prefix}/agent/{who}/{kind}", "foreign", 0))
            targets.append((f"{keys.prefix}/agent/{who}/sense", "unheard", 0))
        targets += [(keys.clock, "unheard", 0), (keys.state, "unheard", 0)]
        targets += [  # the wrong shape: no subscriber of the run matches these
            (f"{keys.prefix}/agent/1/cmd/more", "unheard", 0),
            (f"{keys.prefix}/agent/1", "unheard", 0),
            (f"{keys.prefix}/alive/1/x", "unheard", 0),
            (f"{keys.prefix}/agent", "unheard", 0),
        ]
        publishers = [(session.declare_publisher(k, **block), what, a) for k, what, a in targets]
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            for publisher, what, agent in rng.sample(publishers, len(publishers)):
                if what in ("cmd", "status"):
                    publisher.put(junk(rng))
                    sent[(agent, what)] += 1
                else:
                    publisher.put(anything(rng, agent))
                    foreign += what == "foreign"
            time.sleep(0.05)
        for token in tokens:
            token.undeclare()
        for publisher, _what, _agent in publishers:
            publisher.undeclare()
    finally:
        session.close()
    time.sleep(1.0)  # for the bridge to take what is still on its way
    os.kill(up.proc.pid, signal.SIGINT)
    code = up.wait(60)

    assert code == 0, (code, up.stderr[-3000:])
    verdict = up.verdict
    assert verdict["converged"], verdict
    assert events(up.record, "died") == [] and verdict["agents_alive"] == 3
    final = {s["id"]: s for s in read_topic(up.record, "/status") if s["final"]}
    assert set(final) == set(OURS), "every agent lived to publish its final status"
    assert verdict["foreign_messages"] == foreign
    for agent in OURS:
        row = verdict["per_agent"][str(agent)]
        assert final[agent]["malformed"] >= 1  # the junk on its sense key reached it
        expected = sent[(agent, "cmd")] + sent[(agent, "status")] + final[agent]["malformed"]
        assert row["malformed"] == expected, (agent, row, sent)
