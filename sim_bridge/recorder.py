"""The run's MCAP recording (docs/recordings.md; topics in `record_schemas`).

    rec = Recorder(path, run_info, formation)
    rec.state(t, positions); rec.sense(agent, record, t); rec.cmd(agent, record, t)
    rec.status(record, t); rec.fault(record, t); rec.event(record, t); rec.scene(t, positions)
    rec.maybe_flush(wall_now)      # call often; writes the open chunk every flush_interval
    rec.close(verdict)             # `verdict` metadata, summary section, footer

Times: `t` is plant time in seconds and becomes the message log_time (ns); the
publish_time is the wall clock (ns). The recorder is thread-safe (zenoh callbacks
may record while the bridge loop does), and after `close` it ignores late calls.
A record that JSON cannot hold as is (NaN, inf, numpy scalars) is written with
null in place of non-finite numbers, never dropped and never raised.
"""

from __future__ import annotations

import functools
import json
import math
import threading
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

from swarm.formation.graph import Formation
from swarm.runtime.messages import StateEncoder
from swarm.sim_bridge import record_schemas as topics
from swarm.sim_bridge.foxglove_scene import SCENE_UPDATE_SCHEMA, SCHEMA_NAME, SceneEncoder
from swarm.sim_bridge.mcap_writer import ChunkedMcapWriter

DEFAULT_FLUSH_INTERVAL = 0.5  # s; kill -9 loses at most this much plus one bridge step
DEFAULT_CHUNK_SIZE = 64 * 1024
DEFAULT_COMPRESSION = "zstd"


@functools.cache
def software_version() -> str:
    """The installed package's version, looked up once a process: its code does not change
    while it runs, and a warm pool's bridge asked importlib.metadata (~0.5 ms) every run."""
    try:
        return version("swarm-formation")
    except PackageNotFoundError:
        return "unknown"


def _builtin(value):
    """json's fallback for numpy values."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot record a {type(value).__name__}")


def sanitised(value):
    """A JSON-safe copy: non-finite floats become null, numpy becomes Python, others str."""
    if isinstance(value, dict):
        return {str(k): sanitised(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [sanitised(v) for v in value]
    if isinstance(value, np.ndarray):
        return sanitised(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, (bool, int, str)):
        return value
    return str(value)


_encode = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_builtin).encode


def _number(value) -> str:
    if value is None:
        return "null"
    value = float(value)
    return "%.17g" % value if math.isfinite(value) else "null"


# the usual case: a non-empty wire object (its closing brace dropped), delivered, all finite
_DELIVERED = b'%b,"sent_at":%.17g,"delivered_at":%.17g,"age":%.17g,"fault":null}'


def with_delivery(
    message: bytes,
    sent_at: float,
    delivered_at: float | None,
    age: float | None,
    fault: str | None,
    extra: bytes | None = None,
) -> bytes:
    """`{...}` + sent_at, delivered_at, age, fault -> `{..., "sent_at": ..., ...}`.

    `extra`, a JSON fragment `"key":value`, goes in before the delivery fields.
    """
    if extra:
        message = bytes(message).rstrip()[:-1] + b"," + extra + b"}"
    if fault is None and type(message) is bytes and message[-1:] == b"}" and message[1:2] == b'"':
        try:
            total = sent_at + delivered_at + age
        except TypeError:  # a None among them
            total = math.nan
        if total - total == 0.0:
            return _DELIVERED % (message[:-1], sent_at, delivered_at, age)
    body = bytes(message).strip()
    if body[:1] != b"{" or body[-1:] != b"}":
        raise ValueError("recorder: a raw message must be one JSON object")
    comma = "," if body[1:-1].strip() else ""
    tail = (
        f'{comma}"sent_at":{_number(sent_at)},"delivered_at":{_number(delivered_at)},'
        f'"age":{_number(age)},"fault":{_encode(fault)}}}'
    )
    return body[:-1] + tail.encode()


def run_metadata(run_info: dict, formation: Formation) -> dict[str, str]:
    """The `run` metadata record: every value a string, `config` the config as JSON."""
    info = dict(run_info)
    info.setdefault("config", formation.config.model_dump(mode="json"))
    info.setdefault("seed", formation.config.seed)
    info.setdefault("version", software_version())
    info["format"] = topics.FORMAT
    return {str(k): v if isinstance(v, str) else json.dumps(sanitised(v)) for k, v in info.items()}


class Recorder:
    active = True  # what it is handed is kept (sim_bridge/sink.py)
    deferrable = True  # its calls only write the file: they may be made later (sink.py)

    def __init__(
        self,
        path,
        run_info: dict,
        formation: Formation,
        *,
        flush_interval: float = DEFAULT_FLUSH_INTERVAL,
        scene_hz: float = 10.0,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = DEFAULT_COMPRESSION,
    ):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.formation = formation
        self.flush_interval = flush_interval
        self.scene_period = 1.0 / scene_hz if scene_hz > 0 else math.inf
        self._sanitised = 0  # records other than /state written with null (see `sanitised`)
        self._ros2_schemas: dict[str, int] = {}  # ROS 2 type -> its ros2msg schema
        self.ignored_after_close = 0
        self._lock = threading.Lock()
        self._closed = False
        self._last_flush: float | None = None
        self._last_scene_t = -math.inf
        self._n = formation.n
        self._scene = SceneEncoder(formation)
        self._state = StateEncoder(formation.ids)

        self._writer = writer = ChunkedMcapWriter(
            self.path, chunk_size=chunk_size, compression=compression
        )

        def channel(topic: str, schema_id: int) -> int:
            return writer.register_channel(topic, "json", schema_id)

        def schema(document: dict) -> int:
            return writer.register_schema(
                document["title"], "jsonschema", json.dumps(document).encode()
            )

        sense_schema, cmd_schema = schema(topics.SENSE_SCHEMA), schema(topics.CMD_SCHEMA)
        self._state_channel = channel(topics.STATE, schema(topics.STATE_SCHEMA))
        self._scene_channel = writer.register_channel(
            topics.SCENE,
            "json",
            writer.register_schema(
                SCHEMA_NAME, "jsonschema", json.dumps(SCENE_UPDATE_SCHEMA).encode()
            ),
        )
        self._status_channel = channel(topics.STATUS, schema(topics.STATUS_SCHEMA))
        self._fault_channel = channel(topics.FAULTS, schema(topics.FAULT_SCHEMA))
        self._event_channel = channel(topics.EVENTS, schema(topics.EVENT_SCHEMA))
        from swarm.sim_bridge.realism import needs_plant_topic

        self._plant_channel = None
        if needs_plant_topic(formation.config):
            self._plant_channel = channel(topics.PLANT, schema(topics.plant_schema()))
        if formation.config.exchange == "peer":  # the localisation in the sensor's place
            loc_schema = schema(topics.LOC_SCHEMA)
            self._sense_channels = {
                a: channel(topics.loc_topic(a), loc_schema) for a in formation.ids
            }
            self._peer_channel = channel(topics.PEER, schema(topics.PEER_SCHEMA))
        else:
            self._sense_channels = {
                a: channel(topics.sense_topic(a), sense_schema) for a in formation.ids
            }
        self._cmd_channels = {a: channel(topics.cmd_topic(a), cmd_schema) for a in formation.ids}
        writer.add_metadata(topics.RUN_METADATA, run_metadata(run_info, formation))

    # ---- messages ---------------------------------------------------------------------------

    def _add(self, channel: int, t: float, data: bytes) -> None:
        log_time = int(t * 1e9 + 0.5)
        with self._lock:
            if self._closed:
                self.ignored_after_close += 1
                return
            self._writer.add_message(channel, log_time if log_time > 0 else 0, data, time.time_ns())

    def _record(self, channel: int, record: dict, t: float) -> None:
        try:
            data = _encode(record)
        except (ValueError, TypeError, RecursionError):
            data = json.dumps(sanitised(record), separators=(",", ":"))
            self._sanitised += 1
        self._add(channel, t, data.encode())

    def state(self, t: float, positions: np.ndarray) -> None:
        """`/state` = {"t": t, "positions": {"<id>": [x, y]}}; positions (n, 2), ids 1..n."""
        flat = np.asarray(positions, dtype=float).ravel().tolist()
        if len(flat) != 2 * self._n:
            raise ValueError(
                f"/state: expected positions of shape ({self._n}, 2), got {np.shape(positions)}"
            )
        self._add(self._state_channel, t, self._state.encode(t, flat))

    def sense(self, agent: int, record: dict, t: float) -> None:
        """`/agent/<id>/sense`: the sense message plus sent_at, delivered_at, age, fault."""
        self._record(self._agent_channel(self._sense_channels, agent), record, t)

    def cmd(self, agent: int, record: dict, t: float) -> None:
        """`/agent/<id>/cmd`: the cmd message plus sent_at, delivered_at, age, fault."""
        self._record(self._agent_channel(self._cmd_channels, agent), record, t)

    def sense_raw(
        self,
        agent: int,
        message: bytes,
        t: float,
        *,
        sent_at: float,
        delivered_at: float | None,
        age: float | None,
        fault: str | None = None,
        extra: bytes | None = None,
    ) -> None:
        """Like `sense`, from the JSON bytes as sent; cheaper (nothing is encoded twice).

        `message` must be one JSON object (the validated wire message); the delivery
        fields (and `extra`, e.g. the `true_rel` of a sensor model) are appended to it.
        """
        self._add(
            self._agent_channel(self._sense_channels, agent),
            t,
            with_delivery(message, sent_at, delivered_at, age, fault, extra),
        )

    def cmd_raw(
        self,
        agent: int,
        message: bytes,
        t: float,
        *,
        sent_at: float,
        delivered_at: float | None,
        age: float | None,
        fault: str | None = None,
    ) -> None:
        """Like `cmd`, from the JSON bytes as received (see `sense_raw`)."""
        self._add(
            self._agent_channel(self._cmd_channels, agent),
            t,
            with_delivery(message, sent_at, delivered_at, age, fault),
        )

    def peer_raw(
        self,
        message: bytes,
        t: float,
        *,
        receiver: int,
        sent_at: float,
        delivered_at: float | None,
        fault: str | None = None,
        distance: float | None = None,
    ) -> None:
        """`/peer`: one copy of a broadcast on the link to `receiver`, with its delivery
        (peer mode); `distance`: the link's true length when it was sent."""
        age = None if delivered_at is None else delivered_at - sent_at
        extra = b'"to":%d,"distance":%s' % (receiver, _number(distance).encode())
        self._add(
            self._peer_channel,
            t,
            with_delivery(message, sent_at, delivered_at, age, fault, extra),
        )

    def ros2_channel(self, topic: str, rtype) -> int:
        """A channel of CDR messages of a ROS 2 type (`runtime.ros2_types.RosType`), with its
        `ros2msg` schema, as rosbag2 writes them (the ROS 2 face, docs/ros2.md)."""
        with self._lock:
            schemas = self._ros2_schemas
            schema = schemas.get(rtype.name)
            if schema is None:
                schema = schemas[rtype.name] = self._writer.register_schema(
                    rtype.name, "ros2msg", rtype.schema_text().encode()
                )
            return self._writer.register_channel(topic, "cdr", schema)

    def ros2_message(self, channel: int, t: float, data: bytes) -> None:
        self._add(channel, t, data)

    def status(self, record: dict, t: float) -> None:
        self._record(self._status_channel, record, t)

    def fault(self, record: dict, t: float) -> None:
        self._record(self._fault_channel, record, t)

    def event(self, record: dict, t: float) -> None:
        self._record(self._event_channel, record, t)

    def plant(self, t: float, record: dict) -> None:
        """`/plant`: the robots' extra state (headings, velocities, disturbances)."""
        if self._plant_channel is not None:
            self._record(self._plant_channel, record, t)

    def scene(self, t: float, positions: np.ndarray, headings=None, links=None) -> bool:
        """Record a `foxglove.SceneUpdate` at most `scene_hz` times per plant second.

        Returns whether this call recorded one (never for non-finite positions).
        """
        if t - self._last_scene_t < self.scene_period * 0.999:
            return False
        if links is not None:  # peer mode (foxglove_scene.SceneEncoder)
            text = self._scene(t, positions, headings, links)
        elif headings is None:
            text = self._scene(t, positions)
        else:
            text = self._scene(t, positions, headings)
        if text is None:
            return False
        self._last_scene_t = t
        self._add(self._scene_channel, t, text.encode())
        return True

    @staticmethod
    def _agent_channel(channels: dict[int, int], agent: int) -> int:
        try:
            return channels[agent]
        except KeyError:
            raise ValueError(f"recorder: agent {agent} is not in the formation") from None

    # ---- durability -------------------------------------------------------------------------

    def maybe_flush(self, wall_now: float) -> bool:
        """Write the open chunk if `flush_interval` s passed since the last flush.

        `wall_now` is any clock in seconds (the same one on every call). Returns
        whether it flushed.
        """
        if self._last_flush is not None and wall_now - self._last_flush < self.flush_interval:
            return False
        self._last_flush = wall_now
        self.flush()
        return True

    def flush(self) -> None:
        with self._lock:
            if not self._closed:
                self._writer.flush()

    def close(self, verdict: dict | None = None) -> None:
        """Write the `verdict` metadata (if given) and the summary section. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                if verdict is not None:
                    self._writer.add_metadata(
                        topics.VERDICT_METADATA,
                        {"verdict": json.dumps(sanitised(verdict), sort_keys=False)},
                    )
            finally:
                self._writer.finish()

    @property
    def sanitised(self) -> int:
        """Records written with null in place of what JSON cannot hold."""
        return self._sanitised + self._state.with_null

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_count(self) -> int:
        return self._writer.message_count

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
