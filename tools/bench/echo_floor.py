"""Floor stand-ins of the runtime's own exchanges, in pure zenoh-python: no law, no JSON.

One bridge-like peer (this process, a peer session listening on a free loopback port)
and N echo processes (client sessions connected to it, one per agent), started as the
runtime starts its processes (`tools.launch.spawn`: each in its own session and process
group, so the scheduler treats them alike). Every session comes from
`runtime.session.zenoh_config` with the run's
`transport`, and every publisher has the settings of the runtime's own
(`sim_bridge.bridge_bus.ZenohBridgeBus`, `agent.agent_bus.ZenohAgentBus`). The messages are opaque
bytes of the real messages' sizes (`message_sizes`), and each echo answers on zenoh's
receive thread (a callback with `indirect=False`), with one put and nothing else; a lone
echo runs zenoh on one network thread, as a lone agent does (`use_one_network_thread`). The
peer counts the answers on its receive thread too, and wakes once a tick. Every callback
keeps its thread's Python state (`runtime.thread_state.kept`), as the agents' do: without
it each call builds and tears one down, some 40 µs an answer (benchmarks/README.md,
"The floor's thread states kept").

Patterns (`--pattern`):
- `lockstep`: today's lockstep exchange. Per tick the peer puts N measurements (one
  per agent key, batched) and one express tick; each echo keeps its measurement and
  answers the tick with a command; the peer waits for all N.
- `batched`: a cheaper lockstep exchange the runtime does not use (yet). Per tick one
  express put on a shared key carries every agent's measurement; each echo takes its
  slice and answers with a command; the peer waits for all N.
- `peer`: the lockstep exchange of peer mode with the simulated channel
  (docs/exchange.md). Per tick the peer puts N localisations and the tick; each echo
  keeps its localisation and answers the tick with its broadcast, then a command; once
  all N commands are in, the peer hands each broadcast on to the sender's children (one
  `heard` put per link), which the echoes keep.
- `peer_direct`: the same with direct carriage: each echo subscribes to its parents' own
  broadcast keys, and the peer only takes the broadcasts in.
- `wall`: the wall-clock exchange. On an absolute-deadline schedule at `rate_hz` the
  peer puts N measurements (a deadline it missed entirely is skipped); each echo
  answers every measurement, stamping when its handler ran.

`codecs` (`--codecs`; every pattern but `batched`): the same exchange in our own
messages and codecs, and nothing else. The peer writes each tick's measurements with the
bridge's encoder (`Sensors.encode_all`, on the starting positions) and, in lockstep, the
tick with `encode_tick`, and decodes every answer with `decode_cmd`; each echo decodes
its measurement (`decode_sense`) and the tick (`decode_tick`) and answers with
`encode_cmd`'s bytes. In the peer patterns the measurement is a localisation
(`encode_loc`, on the starting positions, heading 0), each echo answers the tick with
its broadcast (`encode_peer`, from the decoded localisation) before its command and
decodes what it hears (`decode_peer`), and the peer decodes every broadcast before it
hands it on. No law, plant, verdict or bookkeeping: the floor of any Python runtime that
speaks this wire. On the wall clock each message still carries the opaque
pattern's head before its JSON (tick; and agent, handler time), which the peer's
accounting reads.

`hosts` (`--hosts H`; the `lockstep` and `wall` patterns): the agents in H host stand-ins
instead of one echo each (`_host_echo`), on the same keys: a host's process and thread
layout, each answer still one put and nothing else. With `codecs` too, each host
stand-in decodes every measurement it answers (and in lockstep the tick) and answers with
`encode_cmd`'s bytes: the floor of any Python host that speaks this wire.

    python -m swarm.tools.bench.echo_floor lockstep|batched [--codecs] [--n N] [--seconds S]
    python -m swarm.tools.bench.echo_floor lockstep|wall --hosts H [--codecs] [--n N] [--seconds S]
    python -m swarm.tools.bench.echo_floor wall [--codecs] [--n N] [--rate-hz R] [--seconds S]
    python -m swarm.tools.bench.echo_floor peer|peer_direct [--codecs] [--n N] [--seconds S]
"""

from __future__ import annotations

import json
import secrets
import signal
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from typing import Optional

PATTERNS = ("lockstep", "batched", "wall", "peer", "peer_direct")
CODEC_PATTERNS = ("lockstep", "wall", "peer", "peer_direct")  # also in our messages (`codecs`)
CODEC_U = (0.1234567890123456, -0.9876543210987654)  # `codecs`: the command, full-length
HEAD = struct.Struct("<QId")  # tick, agent id, when the echo's handler ran (monotonic s)


@dataclass(frozen=True)
class Sizes:
    """Byte sizes of the real messages: each agent's measurement, one command, one tick."""

    sense: dict[int, int]
    cmd: int
    tick: int
    loc: dict[int, int]  # peer mode: each agent's localisation, and its broadcast
    peer: dict[int, int]
    parents: dict[int, tuple[int, ...]]


def message_sizes(config) -> Sizes:
    """The sizes `config`'s bridge and agents would send: measurements of the starting
    positions (full-length floats), a command of two full-length floats."""
    import numpy as np

    from swarm.formation.graph import Formation
    from swarm.runtime.messages import encode_cmd, encode_tick
    from swarm.runtime.peer_messages import encode_loc, encode_peer
    from swarm.sim_bridge.sensors import Sensors

    formation = Formation(config)
    sensors = Sensors(formation, config.seed)
    p = np.asarray(formation.initial_positions(samples=1))[0]
    seq, t = 123_456, 1234.56
    sense = {a: len(b) for a, b in sensors.encode_all(seq, t, p, formation.ids).items()}
    cmd = len(encode_cmd(seq, t, 0.1234567890123456, -0.9876543210987654, seq))
    heading = -2.718281828459045
    loc = {a: len(encode_loc(seq, t, *p[a - 1].tolist(), heading)) for a in formation.ids}
    peer = {a: len(encode_peer(a, seq, t, *p[a - 1].tolist())) for a in formation.ids}
    parents = {a: formation.roles[a].parents for a in formation.ids}
    return Sizes(sense, cmd, len(encode_tick(seq, t)), loc, peer, parents)


class _Keys:
    def __init__(self, run: str):
        self.root = f"bench/echo/{run}"
        self.tick = f"{self.root}/tick"
        self.all = f"{self.root}/all"  # the batched pattern's one message per tick
        self.every_cmd = f"{self.root}/agent/*/cmd"
        self.every_alive = f"{self.root}/alive/*"
        self.every_peer = f"{self.root}/agent/*/peer"

    def sense(self, agent: int) -> str:
        return f"{self.root}/agent/{agent}/sense"

    def peer(self, agent: int) -> str:
        return f"{self.root}/agent/{agent}/peer"

    def heard(self, agent: int) -> str:
        return f"{self.root}/agent/{agent}/heard"

    def cmd(self, agent: int) -> str:
        return f"{self.root}/agent/{agent}/cmd"

    def alive(self, agent: int) -> str:
        return f"{self.root}/alive/{agent}"


# ---- the echo process ------------------------------------------------------------------------


def _codec_answers():
    """`codecs`: the answers every stand-in in our own messages gives, whether one echo or a
    host's stand-in (imported only where `codecs` is asked for):
    `wall(payload, agent, ran)`: to a measurement (the opaque pattern's head, then our JSON),
    the head, this agent and when its handler ran, then `encode_cmd`'s bytes;
    `lockstep(tick, measurement)`: to a decoded tick, from the agent's newest measurement."""
    from swarm.runtime.messages import decode_sense, encode_cmd

    pack = struct.Struct("<Id").pack

    def wall(payload: bytes, agent: int, ran: float) -> bytes:
        sense = decode_sense(payload[8:])
        return payload[:8] + pack(agent, ran) + encode_cmd(sense.seq, sense.t, *CODEC_U, sense.seq)

    def lockstep(tick, measurement: bytes) -> bytes:
        return encode_cmd(tick.tick, tick.t, *CODEC_U, decode_sense(measurement).seq)

    return wall, lockstep


def _codec_peer_answers(agent: int):
    """`codecs` in the peer patterns: `answers(tick, localisation)` gives an echo's
    broadcast (`encode_peer`: the tick, the fix's time and position, as the agent sends
    it) and its command; and the decoder of what it hears."""
    from swarm.runtime.messages import encode_cmd
    from swarm.runtime.peer_messages import decode_loc, decode_peer, encode_peer

    def answers(tick, localisation: bytes) -> tuple[bytes, bytes]:
        fix = decode_loc(localisation)
        mine = encode_peer(agent, tick.tick, fix.t, fix.p[0], fix.p[1])
        return mine, encode_cmd(tick.tick, tick.t, *CODEC_U, fix.seq)

    return answers, decode_peer


def _echo(
    endpoint: str,
    run: str,
    agent: int,
    pattern: str,
    transport_json: str,
    cmd_size: int,
    offset: int,
    width: int,
    peer_size: int = 0,
    parents: tuple[int, ...] = (),
    hosted: Optional[list[int]] = None,
    codecs: bool = False,
) -> None:
    """One agent's stand-in: answer on zenoh's receive thread until stdin closes or SIGTERM.
    `hosted` (the wall pattern): the ids of a host's stand-in instead, see `_host_echo`.
    `codecs`: in our messages (the module's docstring)."""
    import zenoh

    from swarm.runtime.run_config import TransportConfig
    from swarm.runtime.session import open_with_retry, use_one_network_thread, zenoh_config
    from swarm.runtime.thread_state import kept

    transport = TransportConfig.model_validate_json(transport_json)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    if not hosted:
        # zenoh's threads as a lone agent's, on either clock (agent/driver.py): one network
        # thread, whose receive task runs the answer. A lockstep answer is a blocking put on
        # that thread, which waits only if the send queue is full; with one or two messages
        # a tick in flight it never is. A host's stand-in keeps zenoh's usual threads, as a
        # host does
        use_one_network_thread()
    session = open_with_retry(zenoh_config(transport, "agent", connect=[endpoint]), timeout=30.0)
    keys = _Keys(run)
    if hosted:
        _host_echo(session, keys, hosted, cmd_size, stop, pattern == "lockstep", codecs)
        return
    lockstep = pattern != "wall"
    congestion = zenoh.CongestionControl.BLOCK if lockstep else zenoh.CongestionControl.DROP
    cmd = session.declare_publisher(
        keys.cmd(agent),
        express=True,
        congestion_control=congestion,
        priority=zenoh.Priority.REAL_TIME,
    )
    tail = struct.pack("<Id", agent, 0.0) + _filler_of(cmd_size - HEAD.size)  # the command's size
    held = [b""]  # the measurement this agent would compute from

    def on_sense(sample) -> None:
        held[0] = sample.payload.to_bytes()

    def on_tick(sample) -> None:
        cmd.put(sample.payload.to_bytes()[:8] + tail)

    if codecs:
        from swarm.runtime.messages import decode_tick

        wall_answer, tick_answer = _codec_answers()

    def on_codecs_tick(sample) -> None:
        cmd.put(tick_answer(decode_tick(sample.payload.to_bytes()), held[0]))

    def on_codecs_wall_sense(sample) -> None:
        ran = time.monotonic()
        cmd.put(wall_answer(sample.payload.to_bytes(), agent, ran))

    def on_all(sample) -> None:
        message = sample.payload.to_bytes()
        held[0] = message[offset : offset + width]
        cmd.put(message[:8] + tail)

    def on_wall_sense(sample) -> None:
        ran = time.monotonic()
        cmd.put(sample.payload.to_bytes()[:8] + struct.pack("<Id", agent, ran) + tail[12:])

    def callback(handler):  # its thread's Python state kept, as the agent's (`kept`)
        return zenoh.handlers.Callback(kept(handler), indirect=False)

    if pattern in ("peer", "peer_direct"):
        # the broadcast: as the agent's (agent/peer.py), published just before the command
        broadcast = session.declare_publisher(
            keys.peer(agent),
            express=True,
            congestion_control=congestion,
            priority=zenoh.Priority.REAL_TIME,
        )
        mine = struct.pack("<I", agent) + _filler_of(peer_size - 12)
        heard: list = []  # what it hears of its parents, kept (the agent's NeighbourTable)

        def on_peer_tick(sample) -> None:
            head = sample.payload.to_bytes()[:8]
            broadcast.put(head + mine)
            cmd.put(head + tail)

        def on_heard(sample) -> None:
            heard.append(sample.payload.to_bytes())
            if len(heard) > 64:
                del heard[:32]

        if codecs:
            peer_answers, decode_peer = _codec_peer_answers(agent)

        def on_codecs_peer_tick(sample) -> None:
            mine, command = peer_answers(decode_tick(sample.payload.to_bytes()), held[0])
            broadcast.put(mine)
            cmd.put(command)

        def on_codecs_heard(sample) -> None:
            heard.append(decode_peer(sample.payload.to_bytes()))
            if len(heard) > 64:
                del heard[:32]

        sources = [keys.heard(agent)] if pattern == "peer" else [keys.peer(a) for a in parents]
        on_tick_here = on_codecs_peer_tick if codecs else on_peer_tick
        on_heard_here = on_codecs_heard if codecs else on_heard
        subscribers = [
            session.declare_subscriber(keys.sense(agent), callback(on_sense)),
            *(session.declare_subscriber(key, callback(on_heard_here)) for key in sources),
            session.declare_subscriber(keys.tick, callback(on_tick_here)),
        ]
        subscribers.append(broadcast)
    elif pattern == "lockstep":
        subscribers = [
            session.declare_subscriber(keys.sense(agent), callback(on_sense)),
            session.declare_subscriber(keys.tick, callback(on_codecs_tick if codecs else on_tick)),
        ]
    elif pattern == "batched":
        subscribers = [session.declare_subscriber(keys.all, callback(on_all))]
    else:
        on_measurement = on_codecs_wall_sense if codecs else on_wall_sense
        subscribers = [session.declare_subscriber(keys.sense(agent), callback(on_measurement))]
    token = session.liveliness().declare_token(keys.alive(agent))  # last: the subscribers exist
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    try:
        stop.wait()
    finally:
        for entity in (token, *subscribers, cmd):
            entity.undeclare()
        session.close()


def _host_echo(
    session,
    keys,
    ids: list[int],
    cmd_size: int,
    stop: threading.Event,
    lockstep: bool = False,
    codecs: bool = False,
) -> None:
    """A `swarm host`'s stand-in: the agents `ids` on one session, on the same keys as the
    host's (a subscriber and a command publisher per agent). The wall pattern: each
    measurement is answered on zenoh's receive thread as it lands, with one put and
    nothing else; the publishers are not express, so zenoh batches the answers to one
    burst of measurements as it batches a host's commands. `lockstep`: `_host_lockstep`.
    `codecs`: in our own messages (the module's docstring)."""
    if lockstep:
        entities = _host_lockstep(session, keys, ids, cmd_size, codecs)
    else:
        entities = _host_wall(session, keys, ids, cmd_size, codecs)
    tokens = [session.liveliness().declare_token(keys.alive(a)) for a in ids]  # last
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    try:
        stop.wait()
    finally:
        for entity in (*tokens, *entities):
            entity.undeclare()
        session.close()


def _host_lockstep(session, keys, ids: list[int], cmd_size: int, codecs: bool = False) -> list:
    """The lockstep host's stand-in: each agent's measurements wait in a ring of zenoh's, as
    a lockstep host's do (agent/agent_bus.py), and the tick, on zenoh's receive thread,
    takes each ring's newest and answers every agent in one pass, all but the last command
    batched and the last express, as a host's pass puts them (agent/batch.py). `codecs`:
    the tick and each agent's newest measurement decoded, each answer `encode_cmd`'s."""
    import zenoh

    from swarm.agent.agent_bus import LOCKSTEP_SLOTS
    from swarm.runtime.thread_state import kept

    block, realtime = zenoh.CongestionControl.BLOCK, zenoh.Priority.REAL_TIME
    rings, puts = [], []
    for agent in ids:
        ring = zenoh.handlers.RingChannel(LOCKSTEP_SLOTS)
        rings.append(session.declare_subscriber(keys.sense(agent), ring))
        more = agent != ids[-1]
        puts.append(
            session.declare_publisher(
                keys.cmd(agent), express=not more, congestion_control=block, priority=realtime
            )
        )
    tails = [struct.pack("<Id", a, 0.0) + _filler_of(cmd_size - HEAD.size) for a in ids]
    held = [b""] * len(ids)  # each agent's newest measurement, what it would compute from
    answers = list(enumerate(zip(rings, [p.put for p in puts], tails)))

    def on_tick(sample) -> None:
        head = sample.payload.to_bytes()[:8]
        for at, (ring, put, tail) in answers:
            while (measured := ring.try_recv()) is not None:
                held[at] = measured.payload.to_bytes()
            put(head + tail)

    if codecs:
        from swarm.runtime.messages import decode_tick

        _, tick_answer = _codec_answers()

    def on_codecs_tick(sample) -> None:
        tick = decode_tick(sample.payload.to_bytes())
        for at, (ring, put, _) in answers:
            while (measured := ring.try_recv()) is not None:
                held[at] = measured.payload.to_bytes()
            put(tick_answer(tick, held[at]))

    tick = session.declare_subscriber(
        keys.tick,
        zenoh.handlers.Callback(kept(on_codecs_tick if codecs else on_tick), indirect=False),
    )
    return [tick, *rings, *puts]


def _host_wall(session, keys, ids: list[int], cmd_size: int, codecs: bool = False) -> list:
    """The wall pattern's host stand-in (`_host_echo`): its subscribers and publishers.
    `codecs`: each measurement decoded, each answer `encode_cmd`'s after the head."""
    import zenoh

    from swarm.runtime.thread_state import kept

    if codecs:
        wall_answer, _ = _codec_answers()
    tails = {a: _filler_of(cmd_size - HEAD.size) for a in ids}
    pack = struct.Struct("<Id").pack
    clock = time.monotonic
    entities = []
    for agent in ids:
        cmd = session.declare_publisher(
            keys.cmd(agent),
            express=False,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
        )
        entities.append(cmd)

        def on_sense(sample, agent=agent, put=cmd.put, tail=tails[agent]) -> None:
            ran = clock()
            put(sample.payload.to_bytes()[:8] + pack(agent, ran) + tail)

        def on_codecs_sense(sample, agent=agent, put=cmd.put) -> None:
            ran = clock()
            put(wall_answer(sample.payload.to_bytes(), agent, ran))

        handler = on_codecs_sense if codecs else on_sense
        entities.append(
            session.declare_subscriber(
                keys.sense(agent), zenoh.handlers.Callback(kept(handler), indirect=False)
            )
        )
    return entities


# ---- the bridge-like peer --------------------------------------------------------------------


class EchoFloor:
    """This process as the bridge and N echo processes, ready for one pattern.

    with EchoFloor(config, pattern="lockstep") as floor:
        ticks_per_s = floor.lockstep(seconds=3.0)["ticks_per_s"]
    """

    def __init__(
        self,
        config,
        pattern: str,
        ids: Optional[list[int]] = None,
        start_timeout: float = 60.0,
        hosts: int = 0,
        codecs: bool = False,
    ):
        """`hosts` (the wall and lockstep patterns): the agents in that many host stand-ins
        (`_host_echo`) instead of one echo process each. `codecs` (the lockstep and wall
        patterns, in echoes or host stand-ins): in our own messages and codecs (the
        module's docstring)."""
        if pattern not in PATTERNS:
            raise ValueError(f"pattern must be one of {', '.join(PATTERNS)}, got {pattern!r}")
        if hosts and pattern not in ("wall", "lockstep"):
            raise ValueError("echo_floor: hosts stand in for the wall and lockstep patterns only")
        if codecs and pattern not in CODEC_PATTERNS:
            raise ValueError("echo_floor: codecs are for the lockstep and wall patterns")
        self.hosts = hosts
        self.codecs = codecs
        self.config = config
        self.pattern = pattern
        self.sizes = message_sizes(config)
        self.ids = sorted(self.sizes.sense) if ids is None else sorted(ids)
        self.start_timeout = start_timeout
        self.run = secrets.token_hex(4)
        self.keys = _Keys(self.run)
        self.session = None
        self.children: list[subprocess.Popen] = []
        self.started = 0  # echoes whose liveliness arrived within the start timeout
        self._tick_count = 0
        self._entities: list = []

    def __enter__(self) -> EchoFloor:
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def n(self) -> int:
        return len(self.ids)

    def _start(self) -> None:
        import queue

        import zenoh

        from swarm.runtime.session import (
            LOOPBACK_ANY_PORT,
            bound_endpoints,
            loopback_first,
            open_session,
            zenoh_config,
        )
        from swarm.runtime.thread_state import kept
        from swarm.tools.processes import spawn

        transport = self.config.transport
        self.session = open_session(zenoh_config(transport, "bridge", listen=[LOOPBACK_ANY_PORT]))
        endpoint = loopback_first(bound_endpoints(self.session))
        if endpoint is None:
            raise RuntimeError("echo_floor: the listening session reports no endpoint")
        lockstep = self.pattern != "wall"
        congestion = zenoh.CongestionControl.BLOCK if lockstep else zenoh.CongestionControl.DROP
        realtime = zenoh.Priority.REAL_TIME
        batched = dict(express=False, congestion_control=congestion, priority=realtime)
        block = zenoh.CongestionControl.BLOCK
        express = dict(express=True, congestion_control=block, priority=realtime)
        declare = self.session.declare_publisher
        self._sense = {a: declare(self.keys.sense(a), **batched) for a in self.ids}
        self._tick = declare(self.keys.tick, **express)
        self._all = declare(self.keys.all, **express)
        self._complete: queue.SimpleQueue = queue.SimpleQueue()  # one item per completed tick
        self._lock = threading.Lock()
        # what the current tick's answers carry: its first 8 bytes, or (`codecs`) its number
        self._expected: object = b""
        self._pending = 0
        self._arrivals: list[tuple[float, bytes]] = []
        on_cmd = self._on_wall_cmd if self.pattern == "wall" else self._on_answer
        if self.codecs:  # the bridge's own encoder, on the starting positions
            on_cmd = self._on_codecs_wall_cmd if self.pattern == "wall" else self._on_codecs_answer
            import numpy as np

            from swarm.formation.graph import Formation
            from swarm.runtime.messages import decode_cmd, encode_tick
            from swarm.sim_bridge.sensors import Sensors

            formation = Formation(self.config)
            self._sensors = Sensors(formation, self.config.seed)
            self._p = np.asarray(formation.initial_positions(samples=1))[0]
            self._decode_cmd, self._encode_tick = decode_cmd, encode_tick
            if self.pattern in ("peer", "peer_direct"):
                from swarm.runtime.peer_messages import decode_peer, encode_loc

                self._encode_loc, self._decode_peer = encode_loc, decode_peer
        self._cmds = self.session.declare_subscriber(  # on zenoh's receive thread, as the bridge's
            self.keys.every_cmd,
            zenoh.handlers.Callback(
                kept(lambda sample: on_cmd(sample.payload.to_bytes())), indirect=False
            ),
        )
        alive: set[str] = set()
        self._alive = self.session.liveliness().declare_subscriber(
            self.keys.every_alive, lambda sample: alive.add(str(sample.key_expr)), history=True
        )
        self._entities = [self._cmds, self._alive, self._tick, self._all, *self._sense.values()]
        self._peer_pattern = self.pattern in ("peer", "peer_direct")
        if self._peer_pattern:
            # the localisation goes out as the measurement does (the same batched puts), in
            # its own size; broadcasts come in on zenoh's receive thread, and with the
            # simulated channel each goes on to the sender's children as the bridge's do
            self._broadcasts: list[bytes] = []
            self._peer_in = self.session.declare_subscriber(
                self.keys.every_peer,
                zenoh.handlers.Callback(
                    kept(lambda sample: self._broadcasts.append(sample.payload.to_bytes())),
                    indirect=False,
                ),
            )
            parents = self.sizes.parents
            self._children = {s: [a for a in self.ids if s in parents[a]] for s in self.ids}
            relay = self.pattern == "peer"
            self._heard = {a: declare(self.keys.heard(a), **batched) for a in self.ids if relay}
            self._entities += [self._peer_in, *self._heard.values()]

        offsets, at = {}, 8
        for a in self.ids:
            offsets[a] = at
            at += self.sizes.sense[a]
        self._all_size = at
        transport_json = transport.model_dump_json()
        common = [sys.executable, "-m", "swarm.tools.bench.echo_floor", self.pattern]
        common += ["--echo", endpoint, "--run", self.run, "--transport", transport_json]
        common += ["--cmd-size", str(self.sizes.cmd)]
        common += ["--codecs"] if self.codecs else []
        if self.hosts:
            from swarm.agent.host import format_ids, split_ids

            lines = [[*common, "--ids", format_ids(g)] for g in split_ids(self.ids, self.hosts)]
        else:
            lines = [
                [*common, "--id", str(a), "--offset", str(offsets[a])]
                + ["--width", str(self.sizes.sense[a])]
                + ["--peer-size", str(self.sizes.peer[a])]
                + ["--parents", ",".join(map(str, self.sizes.parents[a]))]
                for a in self.ids
            ]
        for line in lines:
            self.children.append(spawn(line, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL))
        deadline = time.monotonic() + self.start_timeout
        while len(alive) < self.n and time.monotonic() < deadline:
            if any(child.poll() is not None for child in self.children):
                raise RuntimeError("echo_floor: an echo process exited while starting")
            time.sleep(0.02)
        self.started = len(alive)

    def _on_wall_cmd(self, payload: bytes) -> None:  # on zenoh's receive thread
        self._arrivals.append((time.monotonic(), payload))

    def _on_codecs_wall_cmd(self, payload: bytes) -> None:  # on zenoh's receive thread
        arrived = time.monotonic()
        self._decode_cmd(payload[HEAD.size :])  # as the bridge decodes each command
        self._arrivals.append((arrived, payload))

    # ---- lockstep patterns -------------------------------------------------------------------

    def lockstep(self, seconds: float, warmup: int = 50) -> dict:
        """Lockstep ticks for `seconds` of wall time: ticks per second, CPU per answer."""
        prepare, send = self._exchange()
        for _ in range(warmup):
            send(*prepare(self._next_tick()))
        cpu0 = _children_cpu(self.children)
        peer0 = time.process_time()  # this process: the peer and zenoh's threads in it
        ticks, start = 0, time.monotonic()
        while time.monotonic() - start < seconds:
            send(*prepare(self._next_tick()))
            ticks += 1
        wall = time.monotonic() - start
        peer_cpu = time.process_time() - peer0
        cpu1 = _children_cpu(self.children)
        return {
            "ticks_per_s": round(ticks / wall, 1),
            "ticks": ticks,
            "wall_s": round(wall, 3),
            "agents": self.n,
            "pattern": self.pattern,
            "echo_cpu_us_per_answer": _per(cpu1 - cpu0, ticks * self.n),
            "peer_cpu_us_per_tick": _per(peer_cpu, ticks),
        }

    def round_trips(self, count: int) -> list[int]:
        """`count` lockstep exchanges, each one's wall time in nanoseconds (from the first put
        to the last answer)."""
        prepare, send = self._exchange()
        clock = time.perf_counter_ns
        out = []
        for _ in range(count):
            messages = prepare(self._next_tick())  # before the clock, as `ControlPeer` does
            start = clock()
            send(*messages)
            out.append(clock() - start)
        return out

    def _exchange(self):
        """(prepare, send) of this pattern's tick: `prepare(tick)` gives what `send` takes
        (the tick's messages, where they are encoded apart from being put), `send` puts
        them and waits for the answers."""
        if self.pattern == "wall":
            raise RuntimeError("echo_floor: this floor was started for the wall pattern")
        if self.started < self.n:
            missing = self.n - self.started
            raise RuntimeError(f"echo_floor: {missing} of {self.n} echoes did not start")
        if self._peer_pattern:
            return _as_is, self._codecs_peer_tick if self.codecs else self._peer_tick
        if self.pattern == "batched":
            return _as_is, self._batched_tick
        if self.codecs:
            return self._codecs_payloads, self._put_codecs
        return _as_is, self._lockstep_tick

    def _next_tick(self) -> int:
        self._tick_count += 1
        return self._tick_count

    def _lockstep_tick(self, tick: int) -> None:
        head = self._arm(tick)
        for a, publisher in self._sense.items():
            publisher.put(head + _filler_of(self.sizes.sense[a] - 8))
        self._tick.put(head + _filler_of(self.sizes.tick - 8))
        self._await_answers()

    def _codecs_payloads(self, tick: int) -> tuple[int, dict[int, bytes], bytes]:
        """A tick's messages in our codecs: each measurement (the bridge's encoder) and the tick."""
        t = tick / self.config.rate_hz
        return (
            tick,
            self._sensors.encode_all(tick, t, self._p, self.ids),
            self._encode_tick(tick, t),
        )

    def _put_codecs(self, tick: int, measurements: dict[int, bytes], tick_payload: bytes) -> None:
        self._arm(tick)
        for a, payload in measurements.items():
            self._sense[a].put(payload)
        self._tick.put(tick_payload)
        self._await_answers()

    def _on_codecs_answer(self, payload: bytes) -> None:  # on zenoh's receive thread
        self._count_answer(self._decode_cmd(payload).seq)

    def _peer_tick(self, tick: int) -> None:
        head = self._arm(tick)
        for a, publisher in self._sense.items():
            publisher.put(head + _filler_of(self.sizes.loc[a] - 8))
        self._tick.put(head + _filler_of(self.sizes.tick - 8))
        self._await_answers()
        # every broadcast of the tick came before its sender's command (one link, in order)
        taken, self._broadcasts = self._broadcasts, []
        heard = self._heard
        if heard:
            children = self._children
            for payload in taken:
                for child in children.get(struct.unpack_from("<I", payload, 8)[0], ()):
                    heard[child].put(payload)

    def _codecs_peer_tick(self, tick: int) -> None:
        t = tick / self.config.rate_hz
        self._arm(tick)
        p, encode = self._p, self._encode_loc
        for a, publisher in self._sense.items():
            x, y = p[a - 1].tolist()
            publisher.put(encode(tick, t, x, y, 0.0))
        self._tick.put(self._encode_tick(tick, t))
        self._await_answers()
        taken, self._broadcasts = self._broadcasts, []
        heard, children, decode = self._heard, self._children, self._decode_peer
        for payload in taken:  # decoded as the bridge decodes them, then handed on as they came
            sender = decode(payload).id
            for child in children.get(sender, ()) if heard else ():
                heard[child].put(payload)

    def _batched_tick(self, tick: int) -> None:
        head = self._arm(tick)
        self._all.put(head + _filler_of(self._all_size - 8))
        self._await_answers()

    def _arm(self, tick: int) -> bytes:
        """Expect N answers to `tick` (before anything is put: they may come at once)."""
        head = struct.pack("<Q", tick)
        with self._lock:
            self._expected, self._pending = (tick if self.codecs else head), self.n
        return head

    def _on_answer(self, payload: bytes) -> None:  # on zenoh's receive thread
        self._count_answer(payload[:8])

    def _count_answer(self, carried) -> None:
        # Counted here, so that the waiting thread wakes once per tick, not once per answer.
        with self._lock:
            if carried != self._expected or self._pending <= 0:
                return
            self._pending -= 1
            if self._pending:
                return
        self._complete.put(True)

    def _await_answers(self) -> None:
        import queue

        try:
            self._complete.get(timeout=2.0)
        except queue.Empty:
            raise RuntimeError("echo_floor: a tick was not answered within 2 s") from None

    # ---- the wall-clock pattern --------------------------------------------------------------

    def wall(self, rate_hz: float, settle: float, window: float) -> dict:
        """`settle + window` s at `rate_hz`; what became of the window's deadlines.

        An echo's tick is its handler, which zenoh's receive thread runs as the measurement
        arrives: by the agents' own count (lateness from that arrival) it is never late, so
        `late` counts the ticks that never ran (measurements not answered, deadlines this
        peer skipped). `late_from_put` counts, besides, handlers that ran more than a tenth
        of a period after the measurement's put: that delay holds the transit and the wait
        for the receive thread, which the agents' count does not see."""
        from swarm.runtime.clock import late_threshold

        if self.pattern != "wall":
            raise RuntimeError("wall: this floor was started for a lockstep pattern")
        period = 1.0 / rate_hz
        payloads = {a: _filler_of(size - 8) for a, size in self.sizes.sense.items()}
        encode = self._sensors.encode_all if self.codecs else None
        puts: dict[int, list[float]] = {}  # tick -> put time of each agent's measurement
        skipped = 0
        start = time.monotonic() + 0.1
        first_counted = int(settle * rate_hz)
        total = first_counted + int(window * rate_hz)
        cpu0 = None
        tick = 0
        while tick < total:
            deadline = start + tick * period
            now = time.monotonic()
            if now < deadline:
                time.sleep(deadline - now)
            elif now - deadline >= period:  # missed whole deadlines: skipped, as an overrun
                missed = min(total, int((now - start) / period)) - tick
                skipped += sum(1 for k in range(tick, tick + missed) if k >= first_counted)
                tick += missed
                continue
            if tick >= first_counted and cpu0 is None:
                cpu0 = _children_cpu(self.children)
                peer0 = time.process_time()  # this process: the bridge's stand-in
            head = struct.pack("<Q", tick)
            stamps = []
            if encode is not None:  # our messages, written as the bridge writes them
                payloads = encode(tick, tick * period, self._p, self.ids)
            for a, publisher in self._sense.items():
                stamps.append(time.monotonic())
                publisher.put(head + payloads[a])
            puts[tick] = stamps
            tick += 1
        time.sleep(0.3)  # the last answers
        cpu1 = _children_cpu(self.children)
        peer_cpu = 0.0 if cpu0 is None else time.process_time() - peer0
        arrivals = list(self._arrivals)
        index = {a: i for i, a in enumerate(self.ids)}
        late_after = late_threshold(rate_hz)
        answered: set[tuple[int, int]] = set()
        late_from_put = 0
        round_trips_us = []
        since_measured_us = []  # from the tick's first put, as the bridge times its measuring
        reporting = set()
        for arrived, payload in arrivals:
            tick, agent, ran = HEAD.unpack_from(payload)
            if tick < first_counted or tick not in puts or agent not in index:
                continue
            if (tick, agent) in answered:
                continue
            answered.add((tick, agent))
            reporting.add(agent)
            put = puts[tick][index[agent]]
            if ran - put > late_after:
                late_from_put += 1
            round_trips_us.append((arrived - put) * 1e6)
            since_measured_us.append((arrived - puts[tick][0]) * 1e6)
        sent = sum(1 for k in puts if k >= first_counted) * self.n
        deadlines = sent + skipped * self.n
        never_ran = (sent - len(answered)) + skipped * self.n
        return {
            "late": never_ran,
            "late_from_put": late_from_put + never_ran,
            "deadlines": deadlines,
            "round_trips_us": round_trips_us,
            "since_measured_us": since_measured_us,
            "agents_reporting": len(reporting),
            "skipped_deadlines": skipped,
            "echo_cpu_us_per_answer": _per(cpu1 - (cpu1 if cpu0 is None else cpu0), len(answered)),
            # the bridge's stand-in: puts the measurements, takes the answers (per agent tick)
            "peer_cpu_us_per_agent_tick": _per(peer_cpu, sent),
        }

    def close(self) -> None:
        from swarm.tools.processes import stop_all

        for child in self.children:
            if child.stdin is not None:
                try:
                    child.stdin.close()
                except OSError:
                    pass
        stop_all(self.children, grace=3.0)
        self.children = []
        for entity in self._entities:
            try:
                entity.undeclare()
            except Exception:  # best effort: the session closes next
                pass
        self._entities = []
        if self.session is not None:
            self.session.close()
            self.session = None


_FILLERS: dict[int, bytes] = {}


def _as_is(tick: int) -> tuple[int]:
    return (tick,)


def _filler_of(size: int) -> bytes:
    filler = _FILLERS.get(size)
    if filler is None:
        filler = _FILLERS[size] = b"x" * max(0, size)
    return filler


def _per(cpu_s: float, count: int) -> Optional[float]:
    return round(cpu_s / count * 1e6, 1) if count else None


def cpu_split(bridge: subprocess.Popen, others) -> tuple[float, float]:
    """CPU seconds so far (every thread, user and system) of the bridge and of `others`
    (its agents or hosts), from /proc: `max_agents`' trials and `lockstep_rtf`'s runs."""
    return _children_cpu([bridge]), _children_cpu(list(others))


def _children_cpu(children: list[subprocess.Popen]) -> float:
    """CPU seconds (every thread, user and system) of running children, from /proc."""
    import os

    ticks = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for child in children:
        try:
            with open(f"/proc/{child.pid}/stat") as handle:
                fields = handle.read().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError, IndexError):
            continue
        total += (int(fields[11]) + int(fields[12])) / ticks  # utime, stime
    return total


# ---- command line ----------------------------------------------------------------------------


def main(argv: list[str]) -> None:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m swarm.tools.bench.echo_floor")
    parser.add_argument("pattern", nargs="?", choices=PATTERNS)
    parser.add_argument("--n", type=int, default=None, help="agents (default: the paper's)")
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--rate-hz", type=float, default=50.0)
    parser.add_argument("--echo", metavar="ENDPOINT", help=argparse.SUPPRESS)
    parser.add_argument("--run", help=argparse.SUPPRESS)
    parser.add_argument("--id", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--transport", default="{}", help=argparse.SUPPRESS)
    parser.add_argument("--cmd-size", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--offset", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--width", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--peer-size", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--parents", default="", help=argparse.SUPPRESS)
    parser.add_argument("--ids", help=argparse.SUPPRESS)  # a host stand-in's agents
    parser.add_argument(
        "--hosts", type=int, default=0, help="wall, lockstep: the agents in H host stand-ins"
    )
    parser.add_argument("--codecs", action="store_true", help="in our own messages and codecs")
    args = parser.parse_args(argv)
    if args.echo:
        hosted = None
        if args.ids:
            from swarm.agent.host import parse_ids

            hosted = parse_ids(args.ids, 1_000_000)
        _echo(
            args.echo,
            args.run,
            args.id,
            args.pattern,
            args.transport,
            args.cmd_size,
            args.offset,
            args.width,
            args.peer_size,
            tuple(int(a) for a in args.parents.split(",") if a),
            hosted,
            args.codecs,
        )
        return
    if args.pattern is None:
        parser.error("a pattern is required")
    from swarm.tools.bench.settings import paper_config

    if args.pattern == "wall":
        from swarm.runtime.run_config import parse_config
        from swarm.tools.bench.max_agents import lattice

        config = parse_config(lattice(args.n or 10, args.rate_hz))
        with EchoFloor(config, "wall", hosts=args.hosts, codecs=args.codecs) as floor:
            out = floor.wall(args.rate_hz, settle=1.0, window=args.seconds)
        out["round_trips_us"] = len(out["round_trips_us"])
        out["since_measured_us"] = len(out["since_measured_us"])
    else:
        config = paper_config()
        ids = None if args.n is None else list(range(1, args.n + 1))
        with EchoFloor(
            config, args.pattern, ids=ids, hosts=args.hosts, codecs=args.codecs
        ) as floor:
            out = floor.lockstep(args.seconds)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main(sys.argv[1:])
