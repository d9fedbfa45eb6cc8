"""`sweep_twin_speedup`: the paper's 120-run robustness map through the twin, against the
same map through real processes (docs/twin.md).

The map: `swarm sweep configs/paper-fig1.yaml --K 2,20 --delay-ms 0,25,50,100,200
--drop 0,0.1,0.3,0.5 --repeats 3 --duration 30 --lockstep`. The twin runs all of it
(one worker, `--jobs 1`); the process side runs `PROCESS_RUNS` of its runs (spread over
the grid) one at a time in the same bench run, and its wall time for the whole map is
their mean times 120. Both wall and CPU seconds are reported, with the load average:
on a shared machine the wall ratio moves with the load. The runs both engines made
must have identical verdicts.
"""

from __future__ import annotations

import os
import resource
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "paper-fig1.yaml"
GAINS, DELAYS, DROPS, REPEATS, DURATION = (
    (2.0, 20.0),
    (0, 25, 50, 100, 200),
    (0, 0.1, 0.3, 0.5),
    3,
    30.0,
)
PROCESS_RUNS = 4


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run(process_runs: int = PROCESS_RUNS) -> dict:
    from swarm.formation.config import load_config
    from swarm.tools.sweep import grid as sweeps
    from swarm.tools.sweep import twin_engine as sweep_twin

    base = load_config(CONFIG)
    settings = sweeps.Settings(
        config=base.model_dump(mode="json"), duration=DURATION, lockstep=True
    )
    cells = sweeps.grid(GAINS, DELAYS, DROPS)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-sweep-twin-") as tmp:
        job = sweeps.Sweep(Path(tmp) / "twin", settings, cells, REPEATS, None)
        cpu, wall = time.process_time(), time.monotonic()
        sweep_twin.run_sweep(job, jobs=1)
        twin_wall, twin_cpu = time.monotonic() - wall, time.process_time() - cpu
        specs = job.specs()
        picked = [specs[i * len(specs) // process_runs] for i in range(process_runs)]
        runner = sweeps.SwarmUpRunner(timeout_s=3 * DURATION + 120)
        agree, process_wall, process_cpu = True, [], []
        for spec in picked:
            cpu, wall = _children_cpu(), time.monotonic()
            outcome = runner(spec)
            process_wall.append(time.monotonic() - wall)
            process_cpu.append(_children_cpu() - cpu)
            twin = sweeps.load_outcome(spec.result_path)
            agree &= sweep_twin.compare(spec, twin, outcome).agree
    runs = len(specs)
    map_wall = sum(process_wall) / len(process_wall) * runs
    map_cpu = sum(process_cpu) / len(process_cpu) * runs
    return {
        "sweep_twin_speedup": {
            "map": f"{CONFIG.name}, {runs} runs of {DURATION:g} s (lockstep)",
            "twin_wall_s": twin_wall,
            "twin_cpu_s": twin_cpu,
            "process_runs_timed": len(picked),
            "process_map_wall_s": map_wall,
            "process_map_cpu_s": map_cpu,
            "speedup_wall": map_wall / twin_wall,
            "speedup_cpu": map_cpu / twin_cpu,
            "verdicts_identical": bool(agree),
            "load_average_before": round(load_before[0], 2),
            "load_average_after": round(os.getloadavg()[0], 2),
        }
    }
