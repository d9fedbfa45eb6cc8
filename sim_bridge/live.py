"""The run served live to Foxglove over its WebSocket protocol (docs/live.md).

`LiveServer` starts a `foxglove-sdk` WebSocket server (loopback by default) with the
recording's topics and schemas: `/scene` (`foxglove.SceneUpdate`, JSON), `/state`,
`/status`, `/events`, `/faults` and `/agent/<id>/sense`, `/agent/<id>/cmd`. It takes
the same calls as the recorder (`Tee` hands each call to both), so the bridge needs
to know nothing about it.

A slow or absent viewer must never slow the plant. So the bridge's thread does no
more than put a reference into a slot or a bounded queue: positions are kept as
the latest copy only (the viewer wants the newest picture, not every one), and
other messages go into a queue that drops the oldest when full. A publisher
thread encodes and hands them to the SDK, whose server keeps a bounded backlog per
client and drops what a stalled client cannot take. Nothing is encoded for a topic
nobody subscribes to, and of each agent's sense and cmd messages only the newest per
wake of the publisher (every 1 / (2 PICTURE_HZ) s) is sent: a viewer is not a
recording, and encoding every one would take the plant's CPU.
"""

from __future__ import annotations

import collections
import json
import math
import threading
import time
from typing import TYPE_CHECKING, Optional

import numpy as np

from swarm.runtime.messages import StateEncoder
from swarm.sim_bridge.errors import BridgeError

if TYPE_CHECKING:
    from swarm.formation.graph import Formation

DEFAULT_PORT = 8765  # Foxglove's own default
DEFAULT_HOST = "127.0.0.1"
PICTURE_HZ = 10.0  # wall-clock rate of /scene and /state to the viewer
QUEUE_LIMIT = 10_000  # other messages waiting for the publisher; the oldest go first
STOP_WAIT = 1.0  # s to wait for the server to stop at the end
BACKLOG = 256  # messages the SDK keeps per client before it drops for a stalled one


class LiveError(BridgeError):
    """The live server could not start (the port is taken, no foxglove-sdk, ...)."""


def _ns(t: float) -> int:
    return max(0, int(round(t * 1e9)))


def link_ratios(drawn: dict, totals) -> list[tuple[int, int, Optional[float]]]:
    """Each link's delivery ratio since `drawn` (updated to `totals`): None if it sent
    nothing since, as the recording's scene has it (`sim_bridge.peer_channel.SceneLinks`)."""
    out = []
    for sender, receiver, sent, delivered in totals:
        sent0, delivered0 = drawn.get((sender, receiver), (0, 0))
        drawn[(sender, receiver)] = (sent, delivered)
        count = sent - sent0
        out.append(
            (sender, receiver, min(1.0, (delivered - delivered0) / count) if count else None)
        )
    return out


class LiveServer:
    active = True  # a viewer is shown what it is handed (sim_bridge/sink.py)

    def __init__(
        self,
        formation: Formation,
        *,
        port: int = DEFAULT_PORT,
        host: str = DEFAULT_HOST,
        name: str = "swarm",
        picture_hz: float = PICTURE_HZ,
    ):
        try:
            import foxglove
        except ImportError as error:  # pragma: no cover - a dependency of the project
            raise LiveError(f"--live needs the foxglove-sdk package ({error})") from error
        # here, not at the top: every bridge imports this module for LiveError
        from swarm.sim_bridge import record_schemas as topics
        from swarm.sim_bridge.foxglove_scene import SCENE_UPDATE_SCHEMA, SCHEMA_NAME, SceneEncoder

        self.formation = formation
        self.ids = formation.ids
        self._encoder = SceneEncoder(formation)
        self._marks = None  # a scenario's events beside their agents (sim_bridge/scene_events.py)
        if getattr(formation.config, "scenario", None):
            from swarm.sim_bridge.scene_events import EventMarks

            self._marks = EventMarks(formation)
        self._state_encoder = StateEncoder(formation.ids)
        self._period = 1.0 / picture_hz
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name=name, host=host, port=port, context=self._context, message_backlog_size=BACKLOG
            )
        except Exception as error:  # the SDK raises its own error types
            raise LiveError(f"--live: cannot serve on {host}:{port} ({error})") from error
        self.host = host
        self.port = int(self._server.port)

        def channel(topic: str, schema: dict, name: Optional[str] = None):
            data = json.dumps(schema).encode()
            return foxglove.Channel(
                topic,
                message_encoding="json",
                context=self._context,
                schema=foxglove.Schema(
                    name=name or schema.get("title", topic), encoding="jsonschema", data=data
                ),
            )

        self._scene = channel(topics.SCENE, SCENE_UPDATE_SCHEMA, SCHEMA_NAME)
        self._state = channel(topics.STATE, topics.STATE_SCHEMA)
        self._status = channel(topics.STATUS, topics.STATUS_SCHEMA)
        self._events = channel(topics.EVENTS, topics.EVENT_SCHEMA)
        self._faults = channel(topics.FAULTS, topics.FAULT_SCHEMA)
        self._sense = {a: channel(topics.sense_topic(a), topics.SENSE_SCHEMA) for a in self.ids}
        self._cmd = {a: channel(topics.cmd_topic(a), topics.CMD_SCHEMA) for a in self.ids}
        self._wanted: set = set()  # channels someone subscribes to, refreshed by the publisher

        self._picture: Optional[tuple[float, np.ndarray]] = None  # the newest positions
        self._links: Optional[list] = None  # peer links' (s, r, sent, delivered), the newest
        self._links_at = -math.inf
        self._links_drawn: dict = {}  # link -> (sent, delivered) when last drawn
        self._sent_picture_at = -1.0
        self._queue: collections.deque = collections.deque(maxlen=QUEUE_LIMIT)
        self._wake = threading.Event()
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._publish_loop, name="live", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    # ---- the recorder's calls, from the bridge's thread: never block, never encode ---------

    def state(self, t: float, positions: np.ndarray) -> None:
        self._picture = (t, positions)  # the bridge's own copy of this tick, never changed

    def scene(self, t: float, positions: np.ndarray, headings=None, links=None) -> bool:
        # drawn from the newest `state`, at the viewer's rate (no headings yet). Peer mode:
        # the links' running totals, taken here on the bridge's thread at the viewer's rate
        # at most (`links` itself, which counts since its last call, is the recording's)
        totals = getattr(links, "totals", None)
        if totals is not None and time.monotonic() - self._links_at >= self._period:
            self._links_at = time.monotonic()
            self._links = totals()
        return True

    def plant(self, t: float, record: dict) -> None:
        """`/plant` is in the recording only; the live view does not serve it yet."""

    def sense_raw(
        self,
        agent: int,
        message: bytes,
        t: float,
        *,
        sent_at,
        delivered_at,
        age,
        fault,
        extra=None,
    ) -> None:  # `extra` (a sensor model's true_rel) is in the recording only
        channel = self._sense.get(agent)
        if channel in self._wanted:
            self._queue.append((channel, (message, sent_at, delivered_at, age, fault), t))

    def cmd_raw(
        self, agent: int, message: bytes, t: float, *, sent_at, delivered_at, age, fault
    ) -> None:
        channel = self._cmd.get(agent)
        if channel in self._wanted:
            self._queue.append((channel, (message, sent_at, delivered_at, age, fault), t))

    def sense(self, agent: int, record: dict, t: float) -> None:
        channel = self._sense.get(agent)
        if channel in self._wanted:
            self._queue.append((channel, record, t))

    def cmd(self, agent: int, record: dict, t: float) -> None:
        channel = self._cmd.get(agent)
        if channel in self._wanted:
            self._queue.append((channel, record, t))

    def peer_raw(
        self,
        message: bytes,
        t: float,
        *,
        receiver: int,
        sent_at: float,
        delivered_at: Optional[float],
        fault: Optional[str] = None,
        distance: Optional[float] = None,
    ) -> None:
        pass  # the copies are in the recording; the live /scene draws the links (`scene`)

    def status(self, record: dict, t: float) -> None:
        self._queue.append((self._status, record, t))

    def fault(self, record: dict, t: float) -> None:
        self._queue.append((self._faults, record, t))

    def event(self, record: dict, t: float) -> None:
        self._queue.append((self._events, record, t))
        if self._marks is not None:
            self._marks.note(record)  # the scenario's events, written in /scene
        self._wake.set()

    def maybe_flush(self, wall_now: float) -> bool:
        return False

    def close(self, verdict: dict | None = None) -> None:
        if self._closing.is_set():
            return
        self._closing.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        # The SDK's stop waits for every client to take its close, which a stalled client
        # never does: stop on a helper thread and give it STOP_WAIT, then go on.
        stopped = threading.Thread(target=self._stop_server, name="live-stop", daemon=True)
        stopped.start()
        stopped.join(STOP_WAIT)

    def _stop_server(self) -> None:
        try:
            self._server.stop()
        except Exception:  # stopping is best effort; the process is ending
            pass

    # ---- the publisher thread -------------------------------------------------------------

    def _publish_loop(self) -> None:
        from swarm.sim_bridge.recorder import sanitised, with_delivery

        per_agent = {*self._sense.values(), *self._cmd.values()}
        every = [self._scene, self._state, self._status, self._events, self._faults, *per_agent]
        while not self._closing.is_set():
            self._wake.wait(self._period / 2)
            self._wake.clear()
            self._wanted = {channel for channel in every if channel.has_sinks()}
            self._send_picture()
            newest = {}  # per-agent channel -> its newest message of this wake
            taken = []
            for _ in range(len(self._queue)):
                try:
                    item = self._queue.popleft()
                except IndexError:
                    break
                if item[0] not in self._wanted:
                    continue
                if item[0] in per_agent:
                    newest[item[0]] = item
                else:
                    taken.append(item)
            for channel, body, t in [*taken, *newest.values()]:
                if isinstance(body, tuple):
                    message, sent_at, delivered_at, age, fault = body
                    data = with_delivery(message, sent_at, delivered_at, age, fault)
                else:
                    data = json.dumps(sanitised(body), separators=(",", ":")).encode()
                self._log(channel, data, t)

    def _send_picture(self) -> None:
        picture = self._picture
        now = time.monotonic()
        if picture is None or now - self._sent_picture_at < self._period:
            return
        t, p = picture
        if self._picture is picture:
            self._picture = None  # sent; the next one is the plant's next
        self._sent_picture_at = now
        if self._state in self._wanted:
            self._log(self._state, self._state_encoder.encode(t, p.ravel().tolist()), t)
        if self._scene in self._wanted:
            links = self._links
            if links is None:
                text = self._encoder(t, p, marks=self._marks)
            else:  # each peer link coloured by its delivery ratio since it was last drawn
                ratios = link_ratios(self._links_drawn, links)
                text = self._encoder(t, p, links=lambda: ratios, marks=self._marks)
            if text is not None:
                self._log(self._scene, text.encode(), t)

    def _log(self, channel, data: bytes, t: float) -> None:
        try:
            channel.log(data, log_time=_ns(t))
        except Exception:  # a viewer's trouble is never the run's
            pass


class Tee:
    """The recorder's calls, handed to each of several sinks (a recorder, a live server).

    The first sink is the recording when there is one: its answers are the ones returned.
    """

    CALLS = (
        "state",
        "scene",
        "plant",
        "sense",
        "cmd",
        "sense_raw",
        "cmd_raw",
        "peer_raw",
        "status",
        "fault",
        "event",
        "maybe_flush",
        "close",
    )

    def __init__(self, *sinks):
        self.sinks = [sink for sink in sinks if sink is not None]
        self.active = any(sink.active for sink in self.sinks)
        for name in self.CALLS:
            setattr(self, name, self._fan_out([getattr(sink, name) for sink in self.sinks]))

    @staticmethod
    def _fan_out(methods):
        if len(methods) == 1:
            return methods[0]
        first, *rest = methods

        def call(*args, **kwargs):
            result = first(*args, **kwargs)
            for method in rest:
                method(*args, **kwargs)
            return result

        return call
