"""Benchmark `mcap_us_per_msg`: the recorder's cost per recorded message.

The workload is one run of the paper's formation (10 agents) at its configured
rates, as the bridge records it: per control tick (50 Hz) a `/state` and a
sense and a cmd per agent, a status per agent per second, the scene at 10 Hz,
and `maybe_flush` after every `/state`. `value` records sense and cmd from their wire
bytes (`sense_raw`/`cmd_raw`, as the bridge does); `with_dict_sense_cmd_us_per_msg`
through `sense`/`cmd` with dicts. The records are built before
the clock starts, so only the recorder is timed: JSON encoding, framing, chunk
compression and writing.

Times are CPU time of this process, best of 7. Baselines measured in the same
run, on the same records:
- `json_dumps_us_per_msg`: `json.dumps` alone, the floor for any JSON recording;
- `mcap_writer_us_per_msg`: the `mcap` package's own `Writer` storing the same
  bytes (framing only), against ours (`framing_us_per_msg`).

    swarm bench --only mcap        (or: python -m swarm.tools.bench.mcap [--quick])
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from swarm.runtime.messages import VERSION

# The goal is the ratio to `json.dumps` of the same records, measured in the same run: the
# absolute figure moves with the machine (5 µs held on the developers' machine and missed on
# the 2-core one of issue 30 while the ratio held on both), the ratio much less.
GOAL_VS_JSON_DUMPS = 1.0
GOAL_US = 5.0  # the developers' machine's figure, reported beside the ratio

# CPU time of this process: what recording costs the bridge, whatever else the
# (shared) machine is doing; wall time under load says more about the neighbours.
_clock = time.process_time


def _workload(seconds: float, seed: int = 0):
    """[(kind, args)] in recording order, for `seconds` of plant time."""
    from swarm.formation.config import load_config
    from swarm.formation.graph import Formation
    from swarm.formation.law import LayeredLaw

    root = Path(__file__).resolve().parents[2]
    config = load_config(root / "configs" / "paper-fig1.yaml")
    formation = Formation(config)
    law = LayeredLaw(formation)
    rng = np.random.default_rng(seed)
    dt = 1.0 / config.plant_hz
    per_tick = int(round(config.plant_hz / config.rate_hz))
    p = formation.initial_positions()[0]
    work = []
    for step in range(int(round(seconds * config.plant_hz))):
        t = step * dt
        if step % per_tick == 0:  # the bridge samples /state (and offers a scene) per control tick
            work.append(("state", (t, p.copy())))
            work.append(("scene", (t, p.copy())))
            seq = step // per_tick
            for agent in formation.ids:
                rel = {
                    str(b): (p[b - 1] - p[agent - 1] + rng.normal(0, 1e-3, 2)).tolist()
                    for b in formation.sensed_neighbours(agent)
                }
                delivered = t + float(rng.uniform(1e-4, 5e-4))
                work.append(
                    (
                        "sense",
                        (
                            agent,
                            {
                                "v": VERSION,
                                "seq": seq,
                                "t": t,
                                "rel": rel,
                                "sent_at": t,
                                "delivered_at": delivered,
                                "age": delivered - t,
                                "fault": None,
                            },
                            t,
                        ),
                    )
                )
                u = rng.normal(0, 0.3, 2).tolist()
                work.append(
                    (
                        "cmd",
                        (
                            agent,
                            {
                                "v": VERSION,
                                "seq": seq,
                                "t": t,
                                "u": u,
                                "sense_seq": seq,
                                "sent_at": delivered,
                                "delivered_at": delivered + 2e-4,
                                "age": 2e-4,
                                "fault": None,
                            },
                            delivered + 2e-4,
                        ),
                    )
                )
        if step % int(config.plant_hz) == 0:
            for agent in formation.ids:
                work.append(
                    (
                        "status",
                        (
                            {
                                "v": VERSION,
                                "id": agent,
                                "ticks": step // per_tick,
                                "overruns": 0,
                                "max_lateness_us": float(rng.uniform(50, 900)),
                                "stale_ticks": 0,
                                "malformed": 0,
                            },
                            t,
                        ),
                    )
                )
        p = p + dt * law(p)
    return formation, work


_DELIVERY_KEYS = ("sent_at", "delivered_at", "age", "fault")


def _as_raw(work):
    """The workload with each sense/cmd as (wire JSON bytes, delivery keywords), for sense_raw/cmd_raw."""
    out = []
    for kind, args in work:
        if kind in ("sense", "cmd"):
            agent, record, t = args
            wire = {k: v for k, v in record.items() if k not in _DELIVERY_KEYS}
            delivery = {k: record[k] for k in _DELIVERY_KEYS}
            out.append(
                (
                    kind + "_raw",
                    (agent, json.dumps(wire, separators=(",", ":")).encode(), t),
                    delivery,
                )
            )
        else:
            out.append((kind, args))
    return out


def _record(formation, work, path: Path, only: str | None = None) -> tuple[float, float, int]:
    """Record the workload (or only its `only` kind).

    Returns (seconds recording messages, the same plus closing the file, messages).
    """
    from swarm.sim_bridge.recorder import Recorder

    rec = Recorder(path, {"run": "bench", "mode": "lockstep"}, formation)
    calls = {
        "state": rec.state,
        "scene": rec.scene,
        "sense": rec.sense,
        "cmd": rec.cmd,
        "status": rec.status,
        "sense_raw": rec.sense_raw,
        "cmd_raw": rec.cmd_raw,
    }
    # (call, args, keywords): the raw kinds take their delivery fields as keywords, as in the bridge
    chosen = [
        (calls[item[0]], item[0] == "state", item[1], item[2] if len(item) > 2 else {})
        for item in work
        if only in (None, item[0])
    ]
    monotonic = time.monotonic
    start = _clock()  # registering channels at start is not per message
    for call, flush_after, args, keywords in chosen:
        call(*args, **keywords)
        if flush_after:  # the bridge offers a flush at least once per control tick
            rec.maybe_flush(monotonic())
    recording = _clock() - start
    rec.close({"converged": False})
    return recording, _clock() - start, rec.message_count


def _encoded(work) -> list[tuple[int, bytes]]:
    """Each workload message as JSON bytes with a channel number, for the framing baselines."""
    from swarm.runtime.messages import StateEncoder

    channels = {"state": 1, "sense": 2, "cmd": 3, "status": 4}
    out = []
    last_scene = -1.0
    state = None
    for kind, args in work:
        if kind == "state":
            t, p = args
            state = state or StateEncoder(range(1, len(p) + 1))
            out.append((channels[kind], state.encode(t, p.ravel().tolist())))
            continue
        if kind == "scene":
            if args[0] - last_scene < 0.0999:
                continue
            last_scene = args[0]
            continue  # scenes are encoded by the recorder itself; framing cost is per byte anyway
        elif kind in ("sense", "cmd"):
            body = args[1]
        else:
            body = args[0]
        out.append((channels[kind], json.dumps(body, separators=(",", ":")).encode()))
    return out


def _framing_ours(encoded, path: Path, compression: str, chunk_size: int) -> float:
    from swarm.sim_bridge.mcap_writer import ChunkedMcapWriter

    start = _clock()
    writer = ChunkedMcapWriter(path, chunk_size=chunk_size, compression=compression)
    schema = writer.register_schema("s", "jsonschema", b"{}")
    for channel in range(1, 5):
        writer.register_channel(f"/{channel}", "json", schema)
    for k, (channel, data) in enumerate(encoded):
        writer.add_message(channel, k * 1000, data, k)
    writer.finish()
    return _clock() - start


def _framing_mcap_library(encoded, path: Path, chunk_size: int) -> float:
    from mcap.writer import CompressionType, Writer

    start = _clock()
    with open(path, "wb") as handle:
        writer = Writer(handle, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start()
        schema = writer.register_schema("s", "jsonschema", b"{}")
        for channel in range(1, 5):
            writer.register_channel(f"/{channel}", "json", schema)
        for k, (channel, data) in enumerate(encoded):
            writer.add_message(channel, k * 1000, data, k)
        writer.finish()
    return _clock() - start


def _json_dumps(work) -> tuple[float, int]:
    bodies = [
        args[1] if kind in ("sense", "cmd") else args[0]
        for kind, args in work
        if kind in ("sense", "cmd", "status")
    ]
    states = [args for kind, args in work if kind == "state"]
    start = _clock()
    for t, p in states:
        json.dumps({"t": t, "positions": {str(a): xy for a, xy in enumerate(p.tolist(), 1)}})
    for body in bodies:
        json.dumps(body)
    return _clock() - start, len(bodies) + len(states)


def run(quick: bool = False) -> dict:
    return {"mcap_us_per_msg": measure(quick)}


def measure(quick: bool = False) -> dict:
    from swarm.sim_bridge.recorder import DEFAULT_CHUNK_SIZE, DEFAULT_COMPRESSION

    seconds = 2.0 if quick else 10.0
    repeats = 1 if quick else 7  # each figure is the fastest of its repeats: noise only adds time

    def best(measure) -> float:
        return min(measure() for _ in range(repeats))

    formation, work = _workload(seconds)
    raw_work = _as_raw(work)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        run_file = tmp / "run.mcap"
        messages = _record(formation, work, run_file)[2]
        size = run_file.stat().st_size
        total = best(lambda: _record(formation, work, run_file)[1])
        raw_total = best(lambda: _record(formation, raw_work, tmp / "raw.mcap")[1])
        per_topic = {}
        for kind in ("state", "sense", "cmd", "status", "scene", "sense_raw", "cmd_raw"):
            chosen = raw_work if kind.endswith("_raw") else work
            count = _record(formation, chosen, tmp / "one.mcap", kind)[2]
            per_topic[kind] = round(
                1e6
                * best(
                    lambda chosen=chosen, kind=kind: _record(
                        formation, chosen, tmp / "one.mcap", kind
                    )[0]
                )
                / count,
                3,
            )
        dumps_messages = _json_dumps(work)[1]
        dumps = best(lambda: _json_dumps(work)[0])
        encoded = _encoded(work)
        by_compression = {}
        for name in ("", "lz4", "zstd"):
            path = tmp / f"framing-{name or 'none'}.mcap"
            spent = best(
                lambda path=path, name=name: _framing_ours(encoded, path, name, DEFAULT_CHUNK_SIZE)
            )
            by_compression[name or "none"] = {
                "framing_us_per_msg": round(1e6 * spent / len(encoded), 3),
                "bytes_per_msg": round(path.stat().st_size / len(encoded), 1),
            }
        library = best(
            lambda: _framing_mcap_library(encoded, tmp / "library.mcap", DEFAULT_CHUNK_SIZE)
        )

    mean = 1e6 * raw_total / messages  # the bridge records sense/cmd from their wire bytes
    ratio = mean / (1e6 * dumps / dumps_messages)
    return {
        "value": round(mean, 3),
        "unit": "us/msg",
        "goal": GOAL_VS_JSON_DUMPS,
        "goal_of": "vs_json_dumps",
        "meets_goal": ratio <= GOAL_VS_JSON_DUMPS,
        "goal_us": GOAL_US,
        "meets_goal_us": mean <= GOAL_US,
        "workload": f"paper-fig1, {seconds:g} s of plant time at its config rates, {messages} messages",
        "per_topic_us_per_msg": per_topic,
        "with_dict_sense_cmd_us_per_msg": round(1e6 * total / messages, 3),
        "recorder_cpu_share_of_realtime": round(raw_total / seconds, 5),
        "bytes_per_msg": round(size / messages, 1),
        "compression": DEFAULT_COMPRESSION,
        "chunk_size": DEFAULT_CHUNK_SIZE,
        "clock": "process CPU time, best of %d" % repeats,
        "vs_json_dumps": round(ratio, 3),
        "baseline": {
            "json_dumps_us_per_msg": round(1e6 * dumps / dumps_messages, 3),
            "framing_us_per_msg": by_compression[DEFAULT_COMPRESSION or "none"][
                "framing_us_per_msg"
            ],
            "mcap_writer_us_per_msg": round(1e6 * library / len(encoded), 3),
            "by_compression": by_compression,
        },
    }


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv[1:]), indent=2))
