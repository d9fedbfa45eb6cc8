"""What the bridge needs from the network, as a small interface, and its zenoh form.

Incoming commands and statuses land in zenoh FIFO channels that the bridge loop
drains once per plant step (no Python runs on zenoh's threads per message). In
lockstep mode the loop blocks on the command FIFO itself until as many have arrived
as the tick still waits for (`wait_cmds`): zenoh's receive thread wakes it directly,
with no Python thread between them, and a `WaitAlarm` ends a wait that ran out of
time. (A callback's thread did that job until issue 30's sixth round: it took the GIL
for every command and then woke the loop, a thread hop more on each tick's critical
path; benchmarks/README.md, "The lockstep bridge's tick".) Liveliness changes (rare)
always come through a callback.
"""

from __future__ import annotations

import math
import os
import queue
import threading
import time
from typing import Iterable, NamedTuple, Optional, Protocol

from swarm.runtime.keys import BRIDGE, Keys
from swarm.runtime.messages import received
from swarm.runtime.wake_queue import WakeQueue

CMD_QUEUE = 1 << 16
STATUS_QUEUE = 1 << 12
ALARM_POLL_S = 0.05  # how often the wait alarm looks (`WaitAlarm`)


class BridgeBus(Protocol):
    foreign: int  # messages on the run's keys from ids outside the formation, dropped
    # Whether the bus encodes messages of its own from the bridge's numbers (the ROS 2
    # face's CDR): then the bridge hands them beside the JSON it makes (`numbers`), and a
    # bus that does not want them is spared the building of them.
    takes_numbers: bool

    def publish_sense(self, agent: int, payload: bytes, numbers: Optional[tuple] = None) -> None:
        """`numbers`: None, or (seq, t, ids, flat) of the same measurement: its neighbours
        in order and their [dx_1, dy_1, dx_2, ...], as the JSON `payload` has them."""

    def publish_tick(self, payload: bytes, numbers: Optional[tuple] = None) -> None:
        """`numbers`: None, or (tick, t) of the same tick."""

    def publish_state(self, payload: bytes, numbers: Optional[tuple] = None) -> None:
        """`numbers`: None, or (t, flat) of the same `/state`: [x_1, y_1, ...] in id order."""

    def take_cmds(self) -> list[tuple[int, bytes]]:
        """(agent, its command): the JSON as received, or, from a bus that `takes_numbers`,
        a `Command` it decoded itself (`Bridge.decode_cmd` takes both)."""

    def wait_cmds(self, count: int, timeout: float) -> list[tuple[int, bytes]]:
        """Lockstep: the first `count` commands waiting, as soon as that many have arrived,
        else after `timeout` s whatever did (perhaps none); the others stay waiting."""

    def take_statuses(self) -> list[tuple[int, bytes]]: ...
    def take_liveliness(self) -> list[tuple[int, bool]]: ...
    def close(self) -> None: ...


class Command(NamedTuple):
    """A command a bus decoded from its own wire (the ROS 2 face's Twist): the numbers of
    the JSON `Cmd` it stands for, already checked as that Cmd's decoder checks them, so the
    bridge neither writes its JSON nor parses it again (it writes it only to record it)."""

    seq: int
    t: float
    u: tuple[float, float]
    sense_seq: Optional[int]


class Senders:
    """Which of the formation's agents a message came from, by its key expression; the
    others (ids outside the formation, keys without an id) are counted `foreign`."""

    def __init__(self, keys: Keys, agents: Iterable[int]):
        self.keys = keys
        self.agents = set(agents)
        self.foreign = 0
        self._agent_of_key: dict[str, int] = {}  # key expression -> agent, parsed once per key

    def of(self, key: str) -> Optional[int]:
        agent = self._agent_of_key.get(key)
        if agent is None:
            agent = self.keys.agent_of(key)
            if agent not in self.agents:
                self.foreign += 1
                return None
            self._agent_of_key[key] = agent  # only our agents' keys: the cache stays bounded
        return agent


class Arrivals:
    """Lockstep commands in arrival order, filled on a zenoh thread (`add`), taken by the
    bridge loop (`take`, `wait`): the loop wakes once per wait, when as many have arrived
    as it waits for, not once per command. The ROS 2 face's (sim_bridge/ros2_bus.py),
    which decodes each command on that thread; the JSON bus waits on zenoh's FIFO."""

    def __init__(self):
        self._items: list = []
        self._lock = threading.Lock()
        self._wanted = math.inf
        # not a queue.SimpleQueue, whose timed get can outlive its timeout once a signal
        # handler ran in it (runtime/wake_queue.py)
        self._wake: WakeQueue[bool] = WakeQueue()

    def add(self, item) -> None:
        with self._lock:
            self._items.append(item)
            if len(self._items) < self._wanted:
                return
            self._wanted = math.inf  # one wake-up per wait
        self._wake.put(True)

    def take(self) -> list:
        with self._lock:
            out, self._items = self._items, []
        return out

    def wait(self, count: int, timeout: float) -> list:
        """The first `count` waiting, as soon as that many have arrived, else after
        `timeout` s whatever did (perhaps none); the others stay waiting."""
        with self._lock:
            waiting = len(self._items) < count
            if waiting:
                self._wanted = count
        if waiting:
            try:
                self._wake.get(timeout=timeout)
            except queue.Empty:
                pass
        with self._lock:
            self._wanted = math.inf
            out, self._items = self._items[:count], self._items[count:]
        while True:  # a wake-up that came as the wait timed out is not for the next wait
            try:
                self._wake.get_nowait()
            except queue.Empty:
                return out


class WaitAlarm:
    """Wakes a bridge loop blocked on its command FIFO once its wait's deadline has passed:
    a thread that looks every `ALARM_POLL_S` (or at the deadline, if sooner) and then puts
    one sample on a key only this session hears (`publisher`, session-local), which the
    FIFO hands the loop like a command. The loop sets a deadline before it blocks and
    clears it after (`set`); nothing else passes between them, so a tick costs the alarm
    nothing: it wakes about twenty times a second, whatever the tick rate."""

    def __init__(self, publisher):
        self._publisher = publisher
        # what it puts: anyone else's sample on that key (a rogue publisher's) is no alarm,
        # and is counted foreign as before
        self._word = os.urandom(8)
        self._deadline: Optional[tuple[int, float]] = None  # (wait number, monotonic s)
        self._waits = 0
        self._closed = threading.Event()
        self._thread: Optional[threading.Thread] = None

    def set(self, deadline: Optional[float]) -> None:
        """The current wait's deadline (None: no wait)."""
        if deadline is None:
            self._deadline = None
            return
        self._waits += 1
        self._deadline = (self._waits, deadline)  # one assignment: the thread sees both or neither
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="wait-alarm", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        rung = 0  # the wait last woken: each at most once
        pause = ALARM_POLL_S
        while not self._closed.wait(pause):
            pause = ALARM_POLL_S
            current = self._deadline
            if current is None or current[0] == rung:
                continue
            left = current[1] - time.monotonic()
            if left > 0:
                pause = min(left, ALARM_POLL_S)
                continue
            rung = current[0]
            try:
                self._publisher.put(self._word)
            except Exception:  # closing: the loop is gone or going
                return

    def rang(self, sample) -> bool:
        """Whether `sample` (on the alarm's key) is this alarm's."""
        return sample.payload.to_bytes() == self._word

    def close(self) -> None:
        self._closed.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        try:
            self._publisher.undeclare()
        except Exception:  # already undeclared with its session
            pass


def drain(items: queue.SimpleQueue) -> list:
    """Everything waiting in `items`, without blocking."""
    if items.empty():  # the usual case, a few times every plant step
        return []
    out = []
    while True:
        try:
            out.append(items.get_nowait())
        except queue.Empty:
            return out


def undeclare_all(entities, zerror) -> None:
    for entity in entities:
        try:
            entity.undeclare()
        except zerror:
            pass


class ZenohBridgeBus:
    takes_numbers = False

    def __init__(self, session, keys: Keys, agents: Iterable[int], lockstep: bool):
        import zenoh

        self._zerror = zenoh.ZError
        self.keys = keys
        self.lockstep = lockstep
        self._senders = Senders(keys, agents)
        congestion = zenoh.CongestionControl.BLOCK if lockstep else zenoh.CongestionControl.DROP
        # Measurements are not express: the bridge publishes one per agent back to back, and
        # an express put is one socket write each, many times the CPU of a batched one.
        # Nothing waits: zenoh sends a batch as soon as its link is free,
        # and the express tick of lockstep mode flushes them ahead of itself.
        batched = dict(
            express=False, congestion_control=congestion, priority=zenoh.Priority.REAL_TIME
        )
        self._sense = {
            a: session.declare_publisher(self._sense_key(keys, a), **batched)
            for a in self._senders.agents
        }
        self._clock = session.declare_publisher(
            keys.clock,
            express=True,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
        )
        self._state = session.declare_publisher(
            keys.state, congestion_control=zenoh.CongestionControl.DROP
        )

        # Commands wait in a FIFO that zenoh's receive thread fills with no Python on it. In
        # lockstep the bridge loop itself blocks on it (`wait_cmds`): each command wakes the
        # loop directly, with no Python thread between them (a callback's thread took the GIL
        # once per command and then had to wake the loop: one more thread hop on every
        # tick's critical path). A local alarm wakes the loop when a wait's time is up.
        self._cmds = session.declare_subscriber(
            keys.every_cmd, zenoh.handlers.FifoChannel(CMD_QUEUE)
        )
        self._alarm = None
        if lockstep:
            self._alarm = WaitAlarm(
                session.declare_publisher(
                    keys.cmd(BRIDGE), allowed_destination=zenoh.Locality.SESSION_LOCAL
                )
            )
            self._alarm_key = keys.cmd(BRIDGE)
        self._statuses = session.declare_subscriber(
            keys.every_status, zenoh.handlers.FifoChannel(STATUS_QUEUE)
        )
        self._live_queue: queue.SimpleQueue[tuple[int, bool]] = queue.SimpleQueue()
        self._put = zenoh.SampleKind.PUT
        self._liveliness = session.liveliness().declare_subscriber(
            keys.every_alive, self._on_liveliness, history=True
        )
        self._token = session.liveliness().declare_token(keys.alive(BRIDGE))

    @staticmethod
    def _sense_key(keys: Keys, agent: int) -> str:
        return keys.sense(agent)  # peer mode: the localisation's (sim_bridge/peer_channel.py)

    # ---- zenoh threads --------------------------------------------------------------------

    @property
    def foreign(self) -> int:
        return self._senders.foreign

    def _agent(self, sample) -> Optional[int]:
        return self._senders.of(str(sample.key_expr))

    def _on_liveliness(self, sample) -> None:
        key = str(sample.key_expr)
        if key.endswith("/" + BRIDGE):
            return
        agent = self._agent(sample)
        if agent is not None:
            self._live_queue.put((agent, sample.kind == self._put))

    # ---- bridge loop ----------------------------------------------------------------------

    def publish_sense(self, agent: int, payload: bytes, numbers=None) -> None:
        try:
            self._sense[agent].put(payload)
        except self._zerror:
            pass  # a put that fails is a lost message; the receiver already copes with loss

    def publish_tick(self, payload: bytes, numbers=None) -> None:
        try:
            self._clock.put(payload)
        except self._zerror:
            pass  # a put that fails is a lost message; the receiver already copes with loss

    def publish_state(self, payload: bytes, numbers=None) -> None:
        try:
            self._state.put(payload)
        except self._zerror:
            pass  # a put that fails is a lost message; the receiver already copes with loss

    def _drain(self, subscriber) -> list[tuple[int, bytes]]:
        out = []
        while True:
            sample = subscriber.try_recv()
            if sample is None:
                return out
            agent = self._agent(sample)
            if agent is not None:
                out.append((agent, received(sample.payload)))

    def take_cmds(self) -> list[tuple[int, bytes]]:
        if not self.lockstep:
            return self._drain(self._cmds)
        out = []
        while True:
            sample = self._cmds.try_recv()
            if sample is None:
                return out
            command = self._command(sample)
            if command is not None:
                out.append(command)

    def _command(self, sample) -> Optional[tuple[int, bytes]]:
        """Lockstep: (agent, its command) of a sample on the command FIFO; None for an alarm
        (this wait's or an old one's) and for a sample on no agent's key (counted foreign)."""
        key = str(sample.key_expr)
        if key == self._alarm_key and self._alarm.rang(sample):
            return None
        agent = self._senders.of(key)
        return None if agent is None else (agent, received(sample.payload))

    def wait_cmds(self, count: int, timeout: float) -> list[tuple[int, bytes]]:
        """As `BridgeBus.wait_cmds`; a wait with too few ends on its alarm, up to
        `ALARM_POLL_S` after `timeout`."""
        if not self.lockstep:
            raise RuntimeError("wait_cmds is for lockstep mode")
        cmds, command_of, alarm = self._cmds, self._command, self._alarm
        out: list[tuple[int, bytes]] = []
        deadline = time.monotonic() + timeout
        armed = False
        while len(out) < count:
            sample = cmds.try_recv()
            if sample is None:
                if not armed:
                    armed = True
                    alarm.set(deadline)
                sample = cmds.recv()  # until a command or the alarm comes
            command = command_of(sample)
            if command is not None:
                out.append(command)
                continue
            # nothing the tick waits for: a flood of foreign samples ends the wait on time too
            if time.monotonic() >= deadline:
                break
        if armed:
            alarm.set(None)
        return out

    def take_statuses(self) -> list[tuple[int, bytes]]:
        return self._drain(self._statuses)

    def take_liveliness(self) -> list[tuple[int, bool]]:
        return drain(self._live_queue)

    def close(self) -> None:
        if self._alarm is not None:
            self._alarm.close()
        entities = [
            self._token,
            self._liveliness,
            self._cmds,
            self._statuses,
            self._clock,
            self._state,
            *self._sense.values(),
        ]
        undeclare_all(entities, self._zerror)
