"""`ros2_codec_us`: one agent's measurement and command through the ROS 2 face's CDR
(runtime/cdr.py), against the JSON encoders of the same messages, in the same run.

Per round, each path encodes and decodes a triangle agent's measurement (two
neighbours) and its command: CDR as the face's buses do (`NeighborsEncoder.encode`,
`decode_neighbors`, `encode_twist`, `decode_twist`), JSON as the JSON buses and agents do
(`SenseEncoder.encode`, `decode_sense`, `encode_cmd`, `decode_cmd`). The two paths
alternate in blocks, so a change of the machine's load hits both; the figure is the
median block's time per round, in microseconds.

    python -m swarm.tools.bench.ros2_codec
"""

from __future__ import annotations

import json
import statistics
import time

ROUNDS = 2_000
BLOCKS = 15


def _cdr_round(encoder, rel, flat):
    from swarm.runtime import cdr

    def one(seq: int) -> None:
        cdr.decode_neighbors(encoder.encode(seq, seq * 0.02, rel))
        cdr.decode_twist(cdr.encode_twist(flat[0], flat[1]))

    return one


def _json_round(encoder, flat):
    from swarm.runtime.messages import decode_cmd, decode_sense, encode_cmd

    def one(seq: int) -> None:
        decode_sense(encoder.encode(seq, seq * 0.02, flat))
        decode_cmd(encode_cmd(seq, seq * 0.02, flat[0], flat[1], seq))

    return one


def _block(one, rounds: int) -> float:
    began = time.perf_counter()
    for seq in range(rounds):
        one(seq)
    return (time.perf_counter() - began) / rounds * 1e6


def run(rounds: int = ROUNDS, blocks: int = BLOCKS) -> dict:
    from swarm.runtime import cdr
    from swarm.runtime.messages import SenseEncoder

    rel = {1: (0.7071067811865476, -0.123456789), 2: (-1.25, 0.3333333333333333)}
    flat = [v for pair in rel.values() for v in pair]
    paths = {
        "cdr": _cdr_round(cdr.NeighborsEncoder(3), rel, flat),
        "json": _json_round(SenseEncoder(tuple(rel)), flat),
    }
    times: dict[str, list[float]] = {name: [] for name in paths}
    for one in paths.values():  # warm up
        _block(one, rounds // 10)
    for _ in range(blocks):
        for name, one in paths.items():
            times[name].append(_block(one, rounds))
    cdr_us, json_us = (statistics.median(times[name]) for name in ("cdr", "json"))
    return {
        "ros2_codec_us": {
            "cdr": round(cdr_us, 2),
            "json": round(json_us, 2),
            "ratio_cdr_to_json": round(cdr_us / json_us, 3),
            "what": "encode + decode of one triangle agent's measurement and its command",
            "rounds": rounds * blocks,
        }
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
