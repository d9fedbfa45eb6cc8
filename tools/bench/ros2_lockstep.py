"""`ros2_lockstep_ratio`: a lockstep run of the paper formation over the ROS 2 face
(`--ros2`, docs/ros2.md) against the same run over the JSON protocol, in ticks per wall
second; the goal is at least 0.8 (issue 23).

Each run is a real bridge and ten real agent processes, as `swarm up` starts them, timed
from the bridge's "start" event to its "finished" (tools/bench/runtime.py,
`_lockstep_run`), so neither start-up nor shutdown counts. The two faces alternate in
`rounds`, the JSON run first in one round and last in the next, so that a change of the
machine's load hits both; the ratio is of the ticks per second pooled over the rounds
(total ticks over total wall time), each round's own ratio is kept beside it.

    python -m swarm.tools.bench.ros2_lockstep [--record]
"""

from __future__ import annotations

import json
import sys


def run(seconds: float = 20.0, rounds: int = 3, record: bool = False) -> dict:
    from swarm.tools.bench.load import load_record, snapshot
    from swarm.tools.bench.runtime import _lockstep_run
    from swarm.tools.bench.settings import paper_config

    config = paper_config()
    runs: dict[str, list[dict]] = {"json": [], "ros2": []}
    per_round = []
    for index in range(max(1, rounds)):
        before = snapshot()
        faces = ["json", "ros2"] if index % 2 == 0 else ["ros2", "json"]
        for face in faces:
            runs[face].append(_lockstep_run(config, seconds, record=record, ros2=face == "ros2"))
        json_run, ros2_run = runs["json"][-1], runs["ros2"][-1]
        per_round.append(
            {
                "json_ticks_per_s": _ticks_per_s([json_run], config.rate_hz),
                "ros2_ticks_per_s": _ticks_per_s([ros2_run], config.rate_hz),
                "ratio": round(
                    _ticks_per_s([ros2_run], config.rate_hz)
                    / _ticks_per_s([json_run], config.rate_hz),
                    3,
                ),
                "converged": [json_run["converged"], ros2_run["converged"]],
                **load_record(before, snapshot()),
            }
        )
    json_rate = _ticks_per_s(runs["json"], config.rate_hz)
    ros2_rate = _ticks_per_s(runs["ros2"], config.rate_hz)
    return {
        "ros2_lockstep_ratio": {
            "ratio": round(ros2_rate / json_rate, 3),
            "goal": 0.8,
            "json_ticks_per_s": json_rate,
            "ros2_ticks_per_s": ros2_rate,
            "seconds": seconds,
            "rate_hz": config.rate_hz,
            "agents": len(config.triangles) + 2,
            "recording": record,
            "rounds": per_round,
        }
    }


def _ticks_per_s(runs: list[dict], rate_hz: float) -> float:
    ticks = sum(r["plant_s"] for r in runs) * rate_hz
    return round(ticks / sum(r["wall_s"] for r in runs), 1)


if __name__ == "__main__":
    print(json.dumps(run(record="--record" in sys.argv[1:]), indent=2))
