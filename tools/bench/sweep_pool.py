"""`sweep_runs_per_min`: lockstep runs of the triangle, 5 s of plant time each, through
real processes, run by `swarm sweep`: fresh processes for every run against the warm pool
(`--pool`, docs/sweeps.md), alternating within one bench call.

Each side runs `swarm sweep configs/triangle.yaml --delay-ms 0 --drop 0 --repeats RUNS
--lockstep --duration 5` into a new directory, `ROUNDS` times, fresh then pool. A side's
figure is RUNS over the whole command's wall time (the pool's start-up included), per
minute, the median over the rounds; `ratio` is pool over fresh. `ratio_per_run` compares
the runs' own median wall times (each run's outcome), without the sweep's fixed costs.
The load average is recorded before and after: on a shared machine both figures move
with it.

A sweep of RUNS runs is short enough that a pool's one-off start and the sweep's own
start and end (heatmaps included) weigh on its figure; `long` repeats the comparison
once with LONG_RUNS runs per sweep (fresh, then pool), closer to a real sweep, where
start-up is paid once against many runs. It is reported beside the figures above, which
keep their meaning.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from swarm.tools.errors import ToolError

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "triangle.yaml"
DURATION = 5.0  # plant s per run
RUNS = 8  # runs per sweep
ROUNDS = 2
LONG_RUNS = 24  # runs per sweep of the `long` comparison (0: none)
GOAL_RATIO = 5.0


class SweepBenchError(ToolError, RuntimeError):
    """The sweep benchmark could not run, or its sweep gave no verdicts (one line)."""


def _sweep(out: Path, runs: int, pool: bool) -> tuple[float, list[float]]:
    """(wall s of the whole `swarm sweep`, each run's own wall s)."""
    from swarm.tools.processes import swarm_command

    args = [
        *swarm_command(),
        "sweep",
        str(CONFIG),
        "--delay-ms",
        "0",
        "--drop",
        "0",
        "--repeats",
        str(runs),
        "--lockstep",
        "--duration",
        f"{DURATION:g}",
        "--out",
        str(out),
        "--no-progress",
        "--pool" if pool else "--no-pool",
    ]
    began = time.monotonic()
    result = subprocess.run(
        args, capture_output=True, text=True, timeout=120 + 60 * runs, stdin=subprocess.DEVNULL
    )
    wall = time.monotonic() - began
    if result.returncode != 0:
        last = (result.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise SweepBenchError(
            f"swarm sweep{' --pool' if pool else ''} exited with status {result.returncode}: {last}"
        )
    outcomes = [json.loads(path.read_text()) for path in sorted(out.glob("runs/*/r*.json"))]
    if len(outcomes) != runs or any(o["verdict"] is None for o in outcomes):
        raise SweepBenchError(f"{out}: expected {runs} runs with verdicts")
    return wall, [o["wall_s"] for o in outcomes]


def run(runs: int = RUNS, rounds: int = ROUNDS, long_runs: int = LONG_RUNS) -> dict:
    load_before = os.getloadavg()
    figures: dict[str, list[float]] = {"fresh": [], "pool": []}
    run_walls: dict[str, list[float]] = {"fresh": [], "pool": []}
    long: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="bench-sweep-pool-") as tmp:
        for index in range(rounds):
            for side in ("fresh", "pool"):
                wall, walls = _sweep(Path(tmp) / f"{side}-{index}", runs, side == "pool")
                figures[side].append(runs / wall * 60.0)
                run_walls[side].extend(walls)
        if long_runs:
            for side in ("fresh", "pool"):
                wall, _ = _sweep(Path(tmp) / f"{side}-long", long_runs, side == "pool")
                long[side] = long_runs / wall * 60.0
    load_after = os.getloadavg()
    fresh, pool = (statistics.median(figures[side]) for side in ("fresh", "pool"))
    cores = os.cpu_count() or 1
    fresh_run, pool_run = (statistics.median(run_walls[side]) for side in ("fresh", "pool"))
    return {
        "sweep_runs_per_min": {
            "what": f"{CONFIG.name}, lockstep, {DURATION:g} s of plant time per run, "
            f"{runs} runs per `swarm sweep`, {rounds} round(s) alternating",
            "fresh": fresh,
            "pool": pool,
            "ratio": pool / fresh,
            "goal_ratio": GOAL_RATIO,
            "fresh_per_round": figures["fresh"],
            "pool_per_round": figures["pool"],
            "fresh_run_wall_s_median": fresh_run,
            "pool_run_wall_s_median": pool_run,
            # one run alone, without the sweep's own start and end or the pool's start-up
            "ratio_per_run": fresh_run / pool_run,
            **(
                {
                    "long": {
                        "runs": long_runs,
                        "fresh": long["fresh"],
                        "pool": long["pool"],
                        "ratio": long["pool"] / long["fresh"],
                    }
                }
                if long
                else {}
            ),
            "load_average_before": round(load_before[0], 2),
            "load_average_after": round(load_after[0], 2),
            "load_above_cores": max(load_before[0], load_after[0]) > cores,
        }
    }
