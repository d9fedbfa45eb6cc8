"""The warm pool's messages and key expressions (runtime/pool_messages.py, runtime/keys.py)."""

from __future__ import annotations

import pytest

from swarm.runtime.keys import Keys, PoolKeys
from swarm.runtime.pool_messages import (
    Done,
    PoolMessageError,
    RunRequest,
    decode_done,
    decode_request,
    decode_run_id,
    encode_done,
    encode_request,
    encode_run_id,
)


def test_a_run_request_an_end_and_a_done_come_back_as_they_went():
    request = RunRequest(
        run="triangle-1a2b3c",
        config={"name": "triangle", "K": 20.0},
        lockstep=True,
        duration=5.0,
        tolerance=0.02,
        seed=7,
        record="/tmp/r.mcap",
        finish_grace=3.0,
    )
    assert decode_request(encode_request(request)) == request
    assert decode_run_id(encode_run_id("triangle-1a2b3c")) == "triangle-1a2b3c"
    assert decode_run_id(encode_run_id(None), "reset") is None
    done = Done("triangle-1a2b3c", "bridge", verdict={"converged": True})
    assert decode_done(encode_done(done)) == done


@pytest.mark.parametrize(
    "payload, words",
    [
        (b"\xff", "not JSON"),
        (b"[]", "not a JSON object"),
        (b'{"v":2,"run":"a"}', "version 2"),
        (b'{"v":1,"run":"a b","config":{},"duration":1}', "run id"),
        (b'{"v":1,"run":"a","config":[],"duration":1}', "config must be"),
        (b'{"v":1,"run":"a","config":{},"duration":0}', "duration must be"),
        (b'{"v":1,"run":"a","config":{},"duration":1,"lockstep":"yes"}', "lockstep must be"),
        (b'{"v":1,"run":"a","config":{},"duration":1,"seed":1.5}', "seed must be"),
        (b'{"v":1,"run":"a","config":{},"duration":1,"record":3}', "record must be"),
    ],
)
def test_a_bad_run_request_is_one_line_naming_what_is_wrong(payload, words):
    with pytest.raises(PoolMessageError) as error:
        decode_request(payload)
    assert words in str(error.value) and "\n" not in str(error.value)


def test_no_pool_key_matches_a_key_of_a_run_even_a_run_named_pool():
    import zenoh

    run = Keys("pool")
    theirs = [
        run.every_cmd,
        run.every_status,
        run.every_alive,
        run.clock,
        run.state,
        run.sense(1),
        run.alive("bridge"),
    ]
    for word in ("agent", "alive", "clock", "state"):
        with pytest.raises(ValueError):
            PoolKeys(word)
    for pool_id in ("pool-1a2b3c4d", "agents", "done", "member", "run"):
        pool = PoolKeys(pool_id)
        ours = [
            pool.run,
            pool.end,
            pool.reset,
            pool.every_done,
            pool.every_member,
            pool.done("bridge"),
            pool.member("agent-1"),
            pool.done("agent-12"),
        ]
        for mine in ours:
            for key in theirs:
                assert not zenoh.KeyExpr(mine).intersects(zenoh.KeyExpr(key)), (mine, key)
        assert pool.member_of(pool.member("agent-3")) == "agent-3"
        assert pool.member_of(pool.done("bridge")) == "bridge"
        assert pool.member_of(pool.run) is None


def test_a_pool_run_request_holds_what_the_fresh_command_line_gives_the_bridge(tmp_path):
    """The fresh path writes numbers through `{:g}` on `swarm up`'s command line; the pool's
    request must hold the same rounded values, or its runs would differ."""
    from harness import CONFIGS
    from swarm.formation.config import load_config
    from swarm.tools.flags.overlay import faults_from_flags
    from swarm.tools.sweep import grid as sweeps
    from swarm.tools.sweep.warm_pool import request_for

    base = load_config(CONFIGS / "triangle.yaml")
    settings = sweeps.Settings(
        config=base.model_dump(mode="json"),
        duration=1.23456789,
        lockstep=True,
        jitter_ms=0.3333333,
        tolerance=0.02,
    )
    job = sweeps.Sweep(tmp_path, settings, sweeps.grid([20], [12.3456789], [0.1234567]), 1, None)
    job.prepare()
    (spec,) = job.specs()
    args = sweeps.SwarmUpRunner(60).command(spec)
    flag = lambda name: float(args[args.index(name) + 1])  # noqa: E731
    request, config = request_for(spec, "triangle-000000")
    expected = faults_from_flags(
        load_config(spec.config_path).faults,
        delay_ms=flag("--delay-ms"),
        jitter_ms=flag("--jitter-ms"),
        drop=flag("--drop"),
    )
    assert config.faults == expected
    assert request.config["faults"] == expected.model_dump(mode="json")
    assert request.duration == flag("--duration") == 1.23457
    assert request.tolerance == flag("--tolerance") and request.lockstep and request.seed is None
    assert request.record == str(spec.record_path) and request.finish_grace == 3.0
