"""The one driver of agent processes: `swarm agent` is a host of one id, `swarm host` of many.

    main(config, [3], run=..., connect=[...])          # a process: its session, its agents
    with hosted(session, keys, formation, ids, lockstep) as agents:
        drive(agents, lockstep, stop)                  # one run on a session already open

`hosted` declares each agent's bus on the session and, on leaving, publishes every
agent's final status and undeclares its bus. `main` adds what a process has around
that: the signal handlers and the session. Everything is closed by `ExitStack`s, in
the reverse order of opening, whatever fails. A warm pool (agent/pool_agent.py) calls
`hosted` and `drive` once per run on one session.

Hosted agents share the process: one session, one loop ticking them all (each on its
own measurements' arrivals), and in lockstep mode one subscriber on the bridge's clock
that hands each tick to every hosted agent, in one pass (agent/batch.py).
"""

from __future__ import annotations

import threading
from contextlib import ExitStack, contextmanager
from typing import Callable, Iterator, Optional, Sequence

from swarm.runtime.messages import DecodeError, decode_tick, received
from swarm.runtime.run_config import RunConfig

CLOSE_WAIT_S = 2.0  # how long a fanout's close waits for a tick still being answered


class TickGate:
    """Lets a subscriber's callback run until `close`, which waits (at most `timeout`) for
    one in flight: undeclaring a subscriber does not wait for its callback, and a tick still
    being answered on zenoh's receive thread while the buses are undeclared ended the agent
    with `RuntimeError: Already borrowed` (its command publisher, inside a put)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._open = True

    def run(self, callback, argument) -> None:
        with self._lock:
            if self._open:
                callback(argument)

    def close(self, timeout: float = CLOSE_WAIT_S) -> None:
        acquired = self._lock.acquire(timeout=timeout)
        self._open = False
        if acquired:
            self._lock.release()


def tick_handler(deliver, receive_thread: bool):
    """How a process takes the bridge's ticks. `receive_thread` (a lone agent's process,
    `main`): on zenoh's receive thread (`indirect=False`), which with that process's one
    network thread (`runtime.session.use_one_network_thread`) wakes no other thread per
    tick; its blocking puts there wait only if the send queue is full, and with one or
    two messages a tick in flight it never is (a backlog of missed ticks, after a stop past
    the lockstep timeout, can fill it: docs/running.md). Else (hosts, the pool): on the thread
    zenoh-python starts for the subscriber, so that the receive thread goes on filling
    the other agents' rings while they compute (benchmarks/README.md, "Lockstep speed").
    On the receive thread, the callback keeps that thread's Python state from one tick to
    the next (runtime/thread_state.py), rather than zenoh-python building a new one each."""
    if not receive_thread:
        return deliver
    import zenoh

    from swarm.runtime.thread_state import kept

    return zenoh.handlers.Callback(kept(deliver), indirect=False)


class TickFanout:
    """One subscriber on the bridge's clock; each tick goes to every hosted agent in turn.

    The callback runs after zenoh's receive thread has put the tick's measurements into
    the agents' rings (same link, same order; `tick_handler` says on which thread), so
    each tick finds its measurement."""

    def __init__(self, session, keys, agents, receive_thread: bool = False):
        from swarm.agent.batch import LawBatch, batchable

        self.agents = list(agents)
        # plain agents answer in one pass: every law at once, then every command
        self._batch = LawBatch(self.agents) if batchable(self.agents) else None
        self._gate = TickGate()
        self._subscriber = session.declare_subscriber(
            keys.clock, tick_handler(self._deliver, receive_thread)
        )

    def _deliver(self, sample) -> None:
        self._gate.run(self.deliver, received(sample.payload))

    def deliver(self, payload: bytes) -> None:
        """Hand one tick's payload to every agent (in one pass, where they allow it)."""
        batch = self._batch
        if batch is None:
            for agent in self.agents:
                agent.on_tick(payload)
            return
        try:
            tick = decode_tick(payload)
        except DecodeError:
            for agent in self.agents:
                agent.malformed += 1
            return
        for agent in self.agents:
            agent.answer_tick(tick, batch)
        batch.flush()

    def close(self) -> None:
        import zenoh

        try:
            self._subscriber.undeclare()
        except zenoh.ZError:
            pass
        self._gate.close()  # no tick answered any more once the buses close


def check_ids(formation, ids: Sequence[int], option: str = "--ids") -> None:
    for agent_id in ids:
        if agent_id not in formation.roles:
            raise ValueError(
                f"{option}: formation {formation.config.name!r} has agents "
                f"1..{formation.n}, not {agent_id}"
            )


@contextmanager
def hosted(
    session,
    keys,
    formation,
    ids: Sequence[int],
    lockstep: bool,
    misbehave: Optional[str] = None,
    ros2=None,
) -> Iterator[list]:
    """The agents `ids` of `formation` on `session`, under `keys`: fresh `Agent`s on fresh
    buses. On leaving: every agent's final status, then its bus undeclared.
    `ros2`: the run's `Ros2Names`, to speak the ROS 2 face (agent/ros2_bus.py)."""
    from swarm.agent.agent_bus import ZenohAgentBus
    from swarm.agent.core import Agent

    # wall clock: a host answers a burst of measurements at once, and zenoh batching
    # those commands costs much less CPU than express puts (docs/performance.md);
    # a lone agent answers one measurement at a time, at once
    express = lockstep or len(ids) == 1
    with ExitStack() as stack:
        if misbehave:  # chaos tests only (agent/misbehave.py); one id
            from swarm.agent import misbehave as chaos

            stack.callback(
                _undeclare, chaos.before_bus(misbehave, session, keys, ids[0], ros2=ros2)
            )
        agents = []
        bus_type, agent_type = ZenohAgentBus, Agent
        if formation.config.exchange == "peer":  # agents that talk to each other
            from swarm.agent.peer import PeerAgent as agent_type
            from swarm.agent.peer import PeerAgentBus as bus_type
        counter = None
        if ros2 is not None:
            import itertools

            from swarm.agent.ros2_bus import Ros2AgentBus as bus_type

            if formation.config.exchange == "peer":  # agent/ros2_peer_bus.py
                from swarm.agent.ros2_peer_bus import Ros2PeerAgentBus as bus_type
            counter = itertools.count()  # entity ids of the session, as rmw_zenoh's context
        direct = formation.config.exchange == "peer" and formation.config.peer_carriage == "direct"
        for agent_id in ids:
            more = {"direct_from": formation.roles[agent_id].parents} if direct else {}
            if ros2 is not None:
                bus = bus_type(
                    session,
                    keys,
                    ros2,
                    agent_id,
                    lockstep,
                    express=express,
                    counter=counter,
                    tokens_first=bool(misbehave) and chaos.tokens_first(misbehave),
                    **more,
                )
                bus.rate_hz = formation.config.rate_hz  # /clock's time -> the tick number
            else:
                if bus_type is ZenohAgentBus and len(ids) > 1:  # ticked in passes (agent/batch.py)
                    more["passes"] = True
                    more["polled"] = not lockstep  # a wall-clock host's (agent/loop.py)
                bus = bus_type(session, keys, agent_id, lockstep=lockstep, express=express, **more)
            stack.callback(bus.close)
            # ticks from its first measurement
            agent = agent_type(formation, agent_id, bus, lockstep=lockstep, start=None)
            stack.callback(agent.publish_status, final=True)  # before its bus closes
            agents.append(agent)
        if misbehave:
            adjusted = chaos.adjust(
                misbehave, agents[0], session, keys, formation.config, ros2=ros2
            )
            for entity in adjusted:
                stack.callback(_undeclare, entity)
        yield agents


def _undeclare(entity) -> None:
    if entity is not None:
        entity.undeclare()


def drive(
    session,
    keys,
    agents: list,
    lockstep: bool,
    stop,
    misbehave: Optional[str] = None,
    groups: Optional[list] = None,
    ros2=None,
    receive_thread: bool = False,
) -> None:
    """Run `agents` until `stop` is set: each announced once it listens, then ticked on its
    measurements (wall clock) or on the bridge's ticks (lockstep). `groups`: [(session,
    its agents)] when the agents are on sessions of their own (a secured host), each
    session then with its own clock subscriber, on the link its measurements come by.
    `receive_thread`: lockstep ticks on zenoh's receive thread (`tick_handler`)."""
    from swarm.agent.loop import run_wall

    def loop() -> None:
        if not lockstep:
            run_wall(agents, stop)  # announces every agent first
            return
        if ros2 is not None:
            from swarm.agent.ros2_bus import Ros2TickFanout

            fanouts = [
                Ros2TickFanout(s, ros2, members, members[0].bus.rate_hz, receive_thread)
                for s, members in groups or [(session, agents)]
            ]
        else:
            fanouts = [
                TickFanout(s, keys, members, receive_thread)
                for s, members in groups or [(session, agents)]
            ]
        try:
            # after the tick subscription: the bridge starts ticking once it sees them
            for agent in agents:
                agent.bus.announce()
            while not stop.wait(0.2):
                pass
        finally:
            for fanout in fanouts:
                fanout.close()

    if misbehave:
        from swarm.agent import misbehave as chaos

        chaos.run(misbehave, loop, stop, agents[0].bus.announce)
    else:
        loop()


def main(
    config: RunConfig,
    ids: Sequence[int],
    *,
    run: str,
    connect: Optional[list[str]] = None,
    lockstep: bool = False,
    connect_timeout: float = 30.0,
    misbehave: Optional[str] = None,
    identity=None,
    on_connected: Optional[Callable[[], None]] = None,
    option: str = "--ids",
    identities: Optional[dict] = None,
    ros2: bool = False,
) -> None:
    """A process running the agents `ids` on one client session until SIGINT / SIGTERM.

    identity: a secured run's credentials file (runtime/secure.py), for one id only.
    identities: {id: its credentials file}: a secured host, each agent on a session of its
    own (one identity per session, which the router's ACL holds to that agent's keys).
    `on_connected()` is called once the session is open and the agents' keys are declared.
    `option` names the flag the ids came from, in errors. `ros2`: speak the ROS 2 face."""
    from swarm.formation.graph import Formation
    from swarm.runtime.keys import Keys
    from swarm.runtime.session import open_with_retry, use_one_network_thread, zenoh_config
    from swarm.runtime.signals import StopFlag, on_stop_signals

    formation = Formation(config)
    check_ids(formation, ids, option)
    if (misbehave or identity is not None) and len(ids) != 1:
        raise ValueError(f"{option}: --misbehave and --secure run one agent per process")
    keys = Keys(run)
    names = None
    if ros2:
        from swarm.runtime.ros2_face import Ros2Names, domain_from_env

        names = Ros2Names(run, domain_from_env())
        names.namespace  # noqa: B018 -- a run id that is no ROS name fails here, not later
    zconf = zenoh_config(config.transport, "agent", connect=connect)
    if identity is not None:
        from swarm.runtime.secure import secured_client

        zconf = secured_client(zconf, identity, list(connect or config.transport.connect))

    stop = StopFlag()
    with ExitStack() as stack:
        stack.callback(on_stop_signals(stop.set))
        if misbehave:  # after the normal handlers: it changes them
            from swarm.agent import misbehave as chaos

            chaos.prepare(misbehave)
        if len(ids) == 1:
            # wall clock: its one agent ticks on zenoh's receive thread and its puts drop,
            # never block. Lockstep: it ticks there too (`tick_handler`), and its blocking
            # puts wait only on a full send queue, which one or two messages a tick in
            # flight never fill
            use_one_network_thread()
        if identities is not None:
            _drive_secured_host(
                stack, config, formation, ids, keys, connect, identities, lockstep, stop,
                connect_timeout, on_connected, names,
            )  # fmt: skip
            return
        session = open_with_retry(zconf, connect_timeout, stop.is_set)
        if session is None:
            return
        stack.callback(session.close)
        agents = stack.enter_context(
            hosted(session, keys, formation, ids, lockstep, misbehave, ros2=names)
        )
        if on_connected is not None:
            on_connected()
        # a lone agent's process runs zenoh on one network thread (above), and ticks on it;
        # not a misbehaving one, which may stall in its tick (the thread also keeps the
        # session alive)
        drive(
            session, keys, agents, lockstep, stop, misbehave, ros2=names,
            receive_thread=len(ids) == 1 and not misbehave,
        )  # fmt: skip


def _drive_secured_host(
    stack, config, formation, ids, keys, connect, identities, lockstep, stop, timeout, on_connected,
    ros2=None,
) -> None:  # fmt: skip
    """`swarm host --secure`: one session per agent, each opened with that agent's identity
    (with `ros2`, each agent's node then on a session, a context, of its own)."""
    from swarm.runtime.secure import secured_client
    from swarm.runtime.session import open_with_retry, zenoh_config

    endpoints = list(connect or config.transport.connect)
    groups, agents = [], []
    for agent_id in ids:
        zconf = secured_client(
            zenoh_config(config.transport, "agent", connect=connect),
            identities[agent_id],
            endpoints,
        )
        session = open_with_retry(zconf, timeout, stop.is_set)
        if session is None:
            return
        stack.callback(session.close)
        members = stack.enter_context(
            hosted(session, keys, formation, [agent_id], lockstep, ros2=ros2)
        )
        groups.append((session, members))
        agents += members
    if on_connected is not None:
        on_connected()
    drive(groups[0][0], keys, agents, lockstep, stop, groups=groups, ros2=ros2)
