"""`sweep_cluster_runs_per_min`: `swarm sweep --cluster local:N --pool` against today's
local `--pool` sweep, and the cluster's overhead per run (docs/sweeps.md#on-a-cluster).

Each side runs `swarm sweep configs/triangle.yaml --delay-ms 0,10,20,30 --drop 0,0.1
--repeats 2 --lockstep --duration 5 --pool` (16 runs) into a new directory: locally with
`--jobs 1` and `--jobs 2`, and on a local Dask cluster of 1 and of 2 worker processes. A
side's figure is the runs over the whole command's wall time, per minute (the cluster's
start and the pools' start-up included, as a user waits for them).

`overhead_ms` is what the cluster adds to one run: on a cluster of one worker, runs are
handed over one at a time (nothing queues), and each run's wall time as the client sees
it (submit to result written) less the worker's own time for it; the median over
OVERHEAD_RUNS lockstep runs of 1 s. It covers the task's trip through the scheduler both
ways, the worker's setup of the run and the recording's bytes coming back.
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
GRID = ("--delay-ms", "0,10,20,30", "--drop", "0,0.1")
RUNS = 16  # 8 cells, 2 repeats
LONG_RUNS = 48  # `long`: 6 repeats, local `--jobs 2` against 2 workers (0: none)
OVERHEAD_RUNS = 12
SIDES = {
    "local_pool_jobs1": ("--jobs", "1"),
    "local_pool_jobs2": ("--jobs", "2"),
    "cluster_1_worker": ("--cluster", "local:1"),
    "cluster_2_workers": ("--cluster", "local:2"),
}


class ClusterBenchError(ToolError, RuntimeError):
    pass


def _sweep(out: Path, more: tuple[str, ...], runs: int = RUNS) -> tuple[float, float]:
    """(wall s of the whole `swarm sweep`, the median of the runs' own wall s)."""
    from swarm.tools.processes import swarm_command

    args = [
        *swarm_command(), "sweep", str(CONFIG), *GRID, "--repeats", str(runs // 8), "--lockstep",
        "--duration", f"{DURATION:g}", "--out", str(out), "--no-progress", "--pool", *more,
    ]  # fmt: skip
    began = time.monotonic()
    result = subprocess.run(
        args, capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL
    )
    wall = time.monotonic() - began
    if result.returncode != 0:
        last = (result.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise ClusterBenchError(f"swarm sweep {' '.join(more)}: status {result.returncode}: {last}")
    outcomes = [json.loads(path.read_text()) for path in out.glob("runs/*/r*.json")]
    if len(outcomes) != runs or any(o["verdict"] is None for o in outcomes):
        raise ClusterBenchError(f"{out}: expected {runs} runs with verdicts")
    return wall, statistics.median(o["wall_s"] for o in outcomes)


def overhead_ms(runs: int = OVERHEAD_RUNS) -> dict:
    """The median (and p90) of client wall less worker wall per run, one run at a time."""
    from swarm.runtime.run_config import load_config
    from swarm.tools.sweep import grid
    from swarm.tools.sweep.cluster import Cluster, ClusterSweep, Where

    with tempfile.TemporaryDirectory(prefix="bench-cluster-overhead-") as tmp:
        settings = grid.Settings(
            config=load_config(CONFIG).model_dump(mode="json"), duration=1.0, lockstep=True
        )
        job = grid.Sweep(Path(tmp), settings, grid.grid([20], [0], [0]), runs, None)
        job.prepare()
        cluster = Cluster(Where(local_workers=1)).open()
        try:
            runner = ClusterSweep(cluster, job, timeout_s=120)
            try:
                for spec in job.specs():
                    outcome = runner(spec)
                    if not outcome.ok:
                        raise ClusterBenchError(f"a run on the cluster failed: {outcome.error}")
            finally:
                runner.finish()
            values = sorted(runner.report.overhead_ms[1:])  # the first run warms the worker
        finally:
            cluster.close()
    return {
        "runs": len(values),
        "median": statistics.median(values),
        "p90": values[min(len(values) - 1, int(0.9 * len(values)))],
        "what": "lockstep triangle, 1 s of plant time, fresh `swarm up` on a 1-worker cluster",
    }


def run(long_runs: int = LONG_RUNS) -> dict:
    load_before = os.getloadavg()
    figures, run_walls, long = {}, {}, {}
    with tempfile.TemporaryDirectory(prefix="bench-sweep-cluster-") as tmp:
        for name, more in SIDES.items():
            wall, run_walls[name] = _sweep(Path(tmp) / name, more)
            figures[name] = RUNS / wall * 60.0
        if long_runs:
            for name in ("local_pool_jobs2", "cluster_2_workers"):
                wall, _ = _sweep(Path(tmp) / f"{name}-long", SIDES[name], long_runs)
                long[name] = long_runs / wall * 60.0
    overhead = overhead_ms()
    load_after = os.getloadavg()
    base = figures["local_pool_jobs1"]
    return {
        "sweep_cluster_runs_per_min": {
            "what": f"{CONFIG.name}, lockstep, {DURATION:g} s of plant time per run, "
            f"{RUNS} runs per `swarm sweep --pool`",
            **figures,
            "ratio_1_worker": figures["cluster_1_worker"] / base,
            "ratio_2_workers": figures["cluster_2_workers"] / base,
            "run_wall_s_median": run_walls,
            **({"long": {"runs": long_runs, **long}} if long else {}),
            "overhead_ms": overhead,
            "cores": os.cpu_count(),
            "load_average_before": round(load_before[0], 2),
            "load_average_after": round(load_after[0], 2),
        }
    }
