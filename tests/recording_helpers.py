"""Helpers for recording tests: synthetic recorded runs and damaged copies of them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm.formation.config import load_config
from swarm.formation.graph import Formation
from swarm.formation.law import LayeredLaw
from swarm.formation.verdict import verdict_from_states

ROOT = Path(__file__).resolve().parent.parent
TRIANGLE = ROOT / "configs" / "triangle.yaml"
PAPER = ROOT / "configs" / "paper-fig1.yaml"


def record_synthetic_run(
    path: Path,
    config=TRIANGLE,
    seconds: float = 4.0,
    *,
    close: bool = True,
    plant_hz: float | None = None,
    K: float | None = None,
    **recorder_options,
):
    """Integrate the layered law (Euler, world frame) and record it as the bridge would.

    Returns (times, positions, verdict) of the recorded /state samples.
    """
    from swarm.sim_bridge.recorder import Recorder

    if isinstance(config, (str, Path)):
        config = load_config(config)
    formation = Formation(config)
    law = LayeredLaw(formation, K=K)
    dt = 1.0 / (plant_hz or config.plant_hz)
    p = formation.initial_positions()[0]
    rec = Recorder(path, {"run": "synthetic", "mode": "lockstep"}, formation, **recorder_options)
    rec.event({"t": 0.0, "kind": "start"}, 0.0)
    times, positions = [], []
    steps = int(round(seconds / dt))
    for step in range(steps + 1):
        t = step * dt
        rec.state(t, p)
        rec.scene(t, p)
        times.append(t)
        positions.append(p.copy())
        if step % 4 == 0:
            for agent in formation.ids:
                parents = formation.sensed_neighbours(agent)
                rel = {str(b): (p[b - 1] - p[agent - 1]).tolist() for b in parents}
                rec.sense(
                    agent,
                    {
                        "v": 1,
                        "seq": step,
                        "t": t,
                        "rel": rel,
                        "sent_at": t,
                        "delivered_at": t,
                        "age": 0.0,
                        "fault": None,
                    },
                    t,
                )
                rec.cmd(
                    agent,
                    {
                        "v": 1,
                        "seq": step,
                        "t": t,
                        "u": [0.0, 0.0],
                        "sense_seq": step,
                        "sent_at": t,
                        "delivered_at": t,
                        "age": 0.0,
                        "fault": None,
                    },
                    t,
                )
        p = p + dt * law(p)
    times, positions = np.array(times), np.array(positions)
    verdict = verdict_from_states(formation, times, positions)
    if close:
        rec.event({"t": times[-1], "kind": "stop"}, times[-1])
        rec.close(verdict)
    else:
        rec.flush()  # as if killed right after a flush
    return times, positions, verdict


def chunk_spans(path: Path) -> list[tuple[int, int]]:
    """(offset, length) of every chunk record, from the file's summary."""
    from mcap.reader import make_reader

    with open(path, "rb") as handle:
        summary = make_reader(handle).get_summary()
    return [(index.chunk_start_offset, index.chunk_length) for index in summary.chunk_indexes]


def cut(src: Path, dst: Path, size: int) -> Path:
    """A copy of the first `size` bytes, as a crash mid-write leaves it."""
    dst.write_bytes(src.read_bytes()[:size])
    return dst


def flip_byte(src: Path, dst: Path, offset: int) -> Path:
    data = bytearray(src.read_bytes())
    data[offset] ^= 0xFF
    dst.write_bytes(bytes(data))
    return dst


def with_bad_chunk_crc(src: Path, dst: Path, chunk: int = 0) -> Path:
    """A copy whose `chunk`-th chunk claims a wrong CRC (its bytes are intact)."""
    offset, _ = chunk_spans(src)[chunk]
    data = bytearray(src.read_bytes())
    crc_at = offset + 1 + 8 + 8 + 8 + 8  # opcode, length, start time, end time, uncompressed size
    value = int.from_bytes(data[crc_at : crc_at + 4], "little")
    data[crc_at : crc_at + 4] = ((value + 1) % 2**32).to_bytes(4, "little")
    dst.write_bytes(bytes(data))
    return dst
