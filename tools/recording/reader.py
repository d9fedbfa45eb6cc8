"""Reading a run's MCAP recording back, robustly (docs/recordings.md).

`read_run(path)` walks the file from the start, record by record, so it needs
neither the summary section nor the footer: a recording cut short by a crash is
read up to its last complete chunk, and `Run.truncated` / `Run.reason` say what
was wrong. Chunks are checked against their CRC; a damaged one is skipped and
reported. A file that is not a recording at all raises `RecordingError` with
one line.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from swarm.runtime.messages import DecodeError, decode_state
from swarm.sim_bridge import record_schemas as topics
from swarm.tools.errors import ToolError

MAGIC = b"\x89MCAP0\r\n"


class RecordingError(ToolError):
    """The file cannot be read as a run's recording (one line, also as `lines`).

    A tools-layer error, not a CLI one: a reader is not always a verb (tests and scripts
    read recordings too); the CLI reports it like every layer's error (tools/cli/main.py)."""

    @property
    def lines(self) -> list[str]:
        return [str(self)]


@dataclass
class Run:
    path: Path
    info: dict[str, str]  # the `run` metadata record, as written
    config: object  # runtime.run_config.RunConfig
    times: np.ndarray  # (T,) plant time of each /state sample
    positions: np.ndarray  # (T, n, 2) world frame, ids 1..n
    status: list[dict] = field(default_factory=list)
    faults: list[dict] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    sense: dict[int, list[dict]] = field(default_factory=dict)  # only with agent_messages=True
    cmd: dict[int, list[dict]] = field(default_factory=dict)
    message_counts: dict[str, int] = field(default_factory=dict)  # per topic, all read messages
    verdict: dict | None = None  # the verdict the run recorded at its clean close
    truncated: bool = False  # the file ends early or has unreadable parts
    reason: str = ""  # what was wrong, one line; "" for a complete file
    undecodable: int = 0  # messages whose JSON could not be read (skipped)

    @cached_property
    def formation(self):
        from swarm.formation.graph import Formation

        return Formation(self.config)

    @property
    def run_id(self) -> str:
        return self.info.get("run", "?")


def read_run(path, *, agent_messages: bool = False) -> Run:
    """Read a recording; raise RecordingError if it is not one (or has no `run` record)."""
    return _RunReader(Path(path), agent_messages).read()


class _RunReader:
    def __init__(self, path: Path, agent_messages: bool):
        self.path = path
        self.agent_messages = agent_messages
        self.problems: list[str] = []
        self.channels: dict[int, str] = {}  # channel id -> topic
        self.metadata: dict[str, dict[str, str]] = {}
        self.times: list[float] = []
        self.samples: list[dict] = []  # each /state's agent id -> (x, y), None if not finite
        self.lists: dict[str, list[dict]] = {
            topics.STATUS: [],
            topics.FAULTS: [],
            topics.EVENTS: [],
        }
        self.sense: dict[int, list[dict]] = {}
        self.cmd: dict[int, list[dict]] = {}
        self.counts: dict[str, int] = {}
        self.undecodable = 0
        # the ROS 2 face's CDR copies (docs/ros2.md): read by their `ros2msg` schemas (ros2
        # bag, Foxglove), counted here but not decoded, as the run is read from its JSON
        self.cdr_channels: set[int] = set()

    def fail(self, problem: str):
        raise RecordingError(f"{self.path}: {problem}")

    def read(self) -> Run:
        try:
            handle = open(self.path, "rb")
        except IsADirectoryError:
            self.fail("is a directory, not a recording")
        except OSError as error:
            self.fail(f"cannot read ({error.strerror or error})")
        with handle:
            size = self.path.stat().st_size
            head = handle.read(len(MAGIC))
            if not head:
                self.fail("empty file, not an MCAP recording")
            if head != MAGIC:
                if len(head) < len(MAGIC) and MAGIC.startswith(head):
                    self.fail(f"truncated after {len(head)} bytes, inside the MCAP magic")
                self.fail("not an MCAP file (it does not start with the MCAP magic bytes)")
            handle.seek(0)
            self._walk(handle, size)
        return self._run()

    def _walk(self, handle, size: int) -> None:
        from mcap.exceptions import EndOfFile, McapError
        from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata
        from mcap.stream_reader import CRCValidationError, StreamReader

        # validate_crcs checks the data section's CRC at its end record; chunks are checked
        # one by one in _chunk_records, so that a damaged chunk costs only itself.
        reader = StreamReader(handle, emit_chunks=True, validate_crcs=True, record_size_limit=size)
        records = reader.records
        footer = data_end = False
        chunks = 0
        while True:
            start = handle.tell()
            try:
                record = next(records)
            except StopIteration:
                break
            except CRCValidationError:
                self.problems.append(
                    "the data section's CRC does not match its bytes (the file was altered)"
                )
                break
            except (
                McapError,
                struct.error,
                ValueError,
                UnicodeDecodeError,
                OverflowError,
                MemoryError,
            ) as error:
                at_end = isinstance(error, EndOfFile) or handle.tell() >= size
                if footer:
                    self.problems.append(
                        "the trailing magic after the footer is "
                        + ("cut off" if at_end else f"damaged ({_short(error)})")
                    )
                elif at_end and start >= size:
                    self.problems.append(
                        f"no footer: the recorder did not close (crash or kill); "
                        f"read {chunks} complete chunks"
                    )
                elif at_end:
                    self.problems.append(
                        f"cut off inside the record at byte {start} of {size} "
                        f"(no footer; read {chunks} complete chunks)"
                    )
                else:
                    self.problems.append(
                        f"unreadable record at byte {start} of {size} ({_short(error)}); "
                        f"read {chunks} chunks before it"
                    )
                break
            if isinstance(record, Chunk):
                inner = self._chunk_records(record, start)
                if inner is None:
                    continue
                chunks += 1
                for item in inner:
                    if isinstance(item, Channel):
                        self._channel(item)
                    elif isinstance(item, Message):
                        self._message(item)
            elif isinstance(record, Message):
                self._message(record)
            elif isinstance(record, Channel):
                self._channel(record)
            elif isinstance(record, Metadata):
                self.metadata[record.name] = dict(record.metadata)
            elif isinstance(record, DataEnd):
                data_end = True
            elif isinstance(record, Footer):
                footer = True
        if footer and not data_end:
            self.problems.append("the data section has no end record")

    def _chunk_records(self, chunk, start: int):
        from mcap.stream_reader import breakup_chunk

        try:
            return breakup_chunk(chunk, validate_crc=True)
        except Exception as error:  # any decompression or parse failure means a damaged chunk
            span = ""
            # the chunk's header, outside its damaged data, has its messages' time span
            begin = getattr(chunk, "message_start_time", None)
            end = getattr(chunk, "message_end_time", None)
            if isinstance(begin, int) and isinstance(end, int):
                span = f", its messages of plant time {begin / 1e9:.3f}-{end / 1e9:.3f} s"
            self.problems.append(f"skipped a damaged chunk at byte {start} ({_short(error)}{span})")
            return None

    def _channel(self, channel) -> None:
        self.channels[channel.id] = channel.topic
        if channel.message_encoding == "cdr":
            self.cdr_channels.add(channel.id)

    def _message(self, message) -> None:
        topic = self.channels.get(message.channel_id)
        if topic is None:
            self.undecodable += 1
            return
        self.counts[topic] = self.counts.get(topic, 0) + 1
        if message.channel_id in self.cdr_channels:
            return
        if topic.startswith("/agent/") and not self.agent_messages:
            return
        if topic in (topics.SCENE,):
            return
        if topic == topics.STATE:  # the wire's own decoder (runtime.messages, beside its encoder)
            try:
                state = decode_state(message.data)
            except DecodeError:
                self.undecodable += 1
                return
            self.times.append(state.t)
            self.samples.append(state.positions)
            return
        try:
            record = json.loads(message.data)
        except (ValueError, UnicodeDecodeError):
            self.undecodable += 1
            return
        if topic in self.lists:
            self.lists[topic].append(record)
        elif topic.startswith("/agent/"):
            _, _, agent, kind = topic.split("/")
            target = self.sense if kind == "sense" else self.cmd
            target.setdefault(int(agent), []).append(record)

    def _run(self) -> Run:
        from swarm.formation.errors import ConfigError
        from swarm.runtime.run_config import parse_config

        info = self.metadata.get(topics.RUN_METADATA)
        if info is None:
            if self.problems:
                self.fail(f"no `run` metadata before the file breaks off ({self.problems[0]})")
            self.fail("not a swarm recording (it has no `run` metadata record)")
        try:
            config = parse_config(
                json.loads(info["config"]), source="run metadata config", check_law=False
            )
        except KeyError:
            self.fail("the `run` metadata has no config")
        except ValueError as error:
            self.fail(f"the `run` metadata config is not JSON ({_short(error)})")
        except ConfigError as error:
            self.fail(f"the `run` metadata config is invalid ({error.lines[0]})")

        keys = list(config.agent_ids)
        n = len(keys)
        positions = np.full((len(self.samples), n, 2), np.nan)
        malformed = 0
        for row, sample in enumerate(self.samples):
            try:
                positions[row] = [[math.nan if v is None else v for v in sample[k]] for k in keys]
            except KeyError:
                malformed += 1
        if malformed:
            self.problems.append(f"{malformed} /state samples lack some agent's position")
        times = np.array(self.times, dtype=float)

        verdict = None
        if topics.VERDICT_METADATA in self.metadata:
            try:
                verdict = json.loads(self.metadata[topics.VERDICT_METADATA]["verdict"])
            except (KeyError, ValueError):
                self.problems.append("the recorded verdict is unreadable")
        if self.undecodable:
            self.problems.append(
                f"{self.undecodable} messages could not be decoded and were skipped"
            )
        return Run(
            path=self.path,
            info=info,
            config=config,
            times=times,
            positions=positions,
            status=self.lists[topics.STATUS],
            faults=self.lists[topics.FAULTS],
            events=self.lists[topics.EVENTS],
            sense=self.sense,
            cmd=self.cmd,
            message_counts=dict(self.counts),
            verdict=verdict,
            truncated=bool(self.problems),
            reason="; ".join(self.problems),
            undecodable=self.undecodable,
        )


def _short(error: Exception) -> str:
    text = str(error).strip().splitlines()
    return text[0] if text else type(error).__name__
