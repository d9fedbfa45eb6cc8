"""Misbehaving agents for chaos tests (hidden `swarm agent --misbehave KIND`).

After dora's misbehaving test nodes: each kind is a way a real process goes wrong.

- `ignore-sigterm`: works normally but ignores SIGTERM (only SIGKILL ends it).
- `hang`: connects and holds its liveliness token, then never computes or answers
  again, and ignores SIGTERM and SIGINT (a deadlocked process).
- `silent`: connects and holds its token but never publishes; exits on SIGTERM.

Broken laws and protocol mistakes, each one that `swarm conformance` must name:

- `world-frame`: computes from the world positions on `state` (as if its frame were the
  world's) instead of its own measurement, and commands in the world frame.
- `flip-area`: the signed-area term with the wrong sign (the law with -K).
- `ignore-stale`: keeps applying its law to a stale measurement instead of commanding zero.
- `token-first`: declares its liveliness token before its subscriptions.

On the ROS 2 face (`--ros2`, docs/ros2.md) every kind works the same way: `world-frame`
reads the world positions from `/<ns>/state` (a PoseArray, one pose per agent in id
order), and `token-first` declares its subscriptions' liveliness tokens (its presence in
the ROS graph) before their zenoh subscribers (agent/ros2_bus.py).
"""

from __future__ import annotations

import signal
import threading
import time
from typing import Callable

KINDS = (
    "ignore-sigterm",
    "hang",
    "silent",
    "world-frame",
    "flip-area",
    "ignore-stale",
    "token-first",
)


def check(kind: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"--misbehave: unknown kind {kind!r}; choose from {', '.join(KINDS)}")
    return kind


def prepare(kind: str) -> None:
    """Change signal handling; call after the normal handlers are installed."""
    if kind in ("ignore-sigterm", "hang"):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if kind == "hang":
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def run(
    kind: str,
    loop: Callable[[], None],
    stop: threading.Event,
    announce: Callable[[], None] = lambda: None,
) -> None:
    """Run the agent's loop the way `kind` misbehaves. `announce` declares the liveliness
    token (the normal loops do it themselves, once they listen)."""
    if kind == "ignore-sigterm":
        loop()
    elif kind == "hang":
        announce()
        while True:  # only SIGKILL gets us out
            time.sleep(3600)
    elif kind == "silent":
        announce()
        stop.wait()
    else:  # the kinds that break the law or the handshake run the normal loop
        loop()


def before_bus(kind: str, session, keys, agent_id: int, ros2=None):
    """`token-first`: the token, declared before the bus declares its subscriptions (on
    the ROS 2 face the bus declares its tokens first itself: `tokens_first`)."""
    if kind == "token-first" and ros2 is None:
        return session.liveliness().declare_token(keys.alive(agent_id))
    return None


def tokens_first(kind: str) -> bool:
    """Whether a ROS 2 bus declares its subscriptions' tokens before their subscribers."""
    return kind == "token-first"


def _state_subscriber(session, keys, ros2, on_positions):
    """World positions as {agent: (x, y)} from `state`: the JSON State, or, with `ros2` =
    (its Ros2Names, the ids in pose order), the ROS 2 face's PoseArray."""
    import zenoh

    if ros2 is None:
        from swarm.runtime.messages import DecodeError, decode_state

        def on_state(sample) -> None:
            try:
                received = decode_state(sample.payload.to_bytes()).positions
            except DecodeError:
                return
            # None: a coordinate that is not a finite number (runtime.messages.State)
            on_positions({agent: xy for agent, xy in received.items() if None not in xy})

        key = keys.state
    else:
        import math

        from swarm.runtime import cdr
        from swarm.runtime.messages import DecodeError

        names, ids = ros2

        def on_state(sample) -> None:
            try:
                poses = cdr.decode_pose_array(sample.payload.to_bytes())[2]
            except DecodeError:
                return
            # NaN: an agent the bridge does not place (runtime/cdr.py)
            on_positions({a: (x, y) for a, (x, y) in zip(ids, poses) if math.isfinite(x + y)})

        key = names.state_key
    # zenoh's receive thread: in order with sense and tick
    return session.declare_subscriber(key, zenoh.handlers.Callback(on_state, indirect=False))


def adjust(kind: str, agent, session, keys, config, ros2=None) -> list:
    """Break the agent's law or its use of measurements the way `kind` says; returns the
    zenoh entities it declared (to undeclare before the session closes). `ros2`: the
    run's `Ros2Names` on the ROS 2 face."""
    if kind == "flip-area":
        from swarm.agent.law import make_local_law

        agent.law = make_local_law(agent.role, -config.K, config.kappa, config.v_max)
    elif kind == "ignore-stale":
        too_old = agent._too_old
        # it still takes a restarted bridge's measurements (an old one is stale for that) ...
        agent._stale = lambda now, now_plant: too_old(agent._age(now, now_plant))
        agent._too_old = lambda age: False  # ... but commands from whatever it holds, however old
    elif kind == "world-frame":
        positions: dict = {}
        # the PoseArray's order: the /state record's, sorted ids (runtime/cdr.py)
        face = None if ros2 is None else (ros2, sorted(config.agent_ids))
        subscriber = _state_subscriber(session, keys, face, positions.update)
        law, me = agent.law, agent.id

        def world_law(rel):
            if me not in positions or any(nb not in positions for nb in rel):
                return law(rel)
            x0, y0 = positions[me]
            return law({nb: (positions[nb][0] - x0, positions[nb][1] - y0) for nb in rel})

        agent.law = world_law
        return [subscriber]
    return []
