"""`swarm sweep --engine twin`: the robustness map through the offline twin (docs/twin.md).

The grid, the sweep directory, resume and the results (results.json, results.csv,
heatmaps) are `tools.sweep`'s; only the runs differ. Each run is the lockstep run
`swarm up` would make of its config (`formation.twin.run_twin`), and a cell's runs
are computed together: pending runs are packed, whole cells at a time, into batches
of about `BATCH_RUNS`, and `--jobs` batches run at once in worker processes.

`--check N` then runs N randomly chosen runs (one per cell) through real processes in
lockstep and compares their verdicts with the twin's (`check`).
"""

from __future__ import annotations

import math
import random
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from typing import Callable, Optional

from swarm.tools.sweep.grid import RunOutcome, RunSpec, Sweep, load_outcome, save_outcome

BATCH_RUNS = 256  # runs per twin batch at most: numpy's per-call cost is shared by the batch
EDGE_ERROR_TOL = 1e-12  # |twin - processes| of the final relative edge error for "agree"
CHECK_SEED = 0  # which cells --check picks: the same ones each time


def run_config(spec: RunSpec, loaded: Optional[dict] = None):
    """The config of one run as `swarm up` builds it from the sweep's command line.
    `loaded`: config files already read in this batch, by path (a sweep's cells share
    one file per gain and repeat)."""
    from swarm.runtime.run_config import load_config
    from swarm.tools.flags.overlay import faults_from_flags

    loaded = {} if loaded is None else loaded
    if spec.config_path not in loaded:
        loaded[spec.config_path] = load_config(spec.config_path)
    config = loaded[spec.config_path]
    settings = spec.settings
    # `swarm sweep` passes each value formatted with :g; use the same numbers
    faults = faults_from_flags(
        config.faults,
        delay_ms=float(f"{spec.cell.delay_ms:g}"),
        jitter_ms=float(f"{settings.jitter_ms:g}") if settings.jitter_ms else None,
        drop=float(f"{spec.cell.drop:g}"),
        peer=config.exchange == "peer",  # the flags' faults go on the agent-to-agent links
    )
    return config.model_copy(update={"faults": faults})


def twin_batch(specs: list[RunSpec]) -> list[RunOutcome]:
    """The outcome of each run of `specs` (one settings), computed as one twin batch."""
    from swarm.formation.twin import run_twin

    settings = specs[0].settings
    loaded: dict = {}
    configs = [run_config(spec, loaded) for spec in specs]
    batch = run_twin(configs, settings.duration, until_converged=settings.until_converged)
    outcomes = []
    for b, config in enumerate(configs):
        verdict = batch.verdict(b)
        stopped_by = "converged" if batch.ends[b] < len(batch.times) else "duration"
        verdict.update(
            {
                "engine": "twin",
                "mode": "lockstep",
                "seed": config.seed,
                "stopped_by": stopped_by,
                "agents": batch.formations[b].n,
                "exit_status": 0 if verdict["converged"] else 3,
            }
        )
        outcomes.append(RunOutcome(exit_code=verdict["exit_status"], verdict=verdict))
    return outcomes


def _timed_batch(specs: list[RunSpec]) -> list[RunOutcome]:
    import time

    start = time.monotonic()
    try:
        outcomes = twin_batch(specs)
    except Exception as error:  # a broken batch is recorded, not fatal to the sweep
        outcomes = [
            RunOutcome(exit_code=1, error=f"{type(error).__name__}: {error}") for _ in specs
        ]
    share = (time.monotonic() - start) / len(specs)
    for outcome in outcomes:
        outcome.wall_s = share
    return outcomes


def batches(specs: list[RunSpec], size: int = BATCH_RUNS) -> list[list[RunSpec]]:
    """Consecutive runs in batches of about `size`, never splitting a cell."""
    out: list[list[RunSpec]] = []
    for spec in specs:
        if out and (len(out[-1]) < size or out[-1][-1].cell == spec.cell):
            out[-1].append(spec)
        else:
            out.append([spec])
    return out


def run_sweep(
    job: Sweep,
    jobs: int = 1,
    progress: Optional[Callable[[RunSpec, RunOutcome], None]] = None,
    size: int = BATCH_RUNS,
) -> list[dict]:
    """Every pending run of `job` through the twin; then `job.summarize()`."""
    job.prepare()
    pending = job.pending()
    todo = batches(pending, min(size, max(1, math.ceil(len(pending) / max(1, jobs)))))

    def done(specs, outcomes):
        for spec, outcome in zip(specs, outcomes):
            save_outcome(spec.result_path, outcome)
            if progress is not None:
                progress(spec, outcome)

    if jobs <= 1 or len(todo) <= 1:
        for specs in todo:
            done(specs, _timed_batch(specs))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(_timed_batch, specs): specs for specs in todo}
            try:
                for future in as_completed(futures):
                    done(futures[future], future.result())
            except BaseException:
                for future in futures:
                    future.cancel()
                raise
    return job.summarize()


# -- --check: a sample of runs through real processes --------------------------


@dataclass
class CheckResult:
    spec: RunSpec
    twin: Optional[RunOutcome]
    processes: RunOutcome
    agree: bool
    line: str


def check_specs(job: Sweep, n: int) -> list[RunSpec]:
    """`n` runs of different cells, picked at random (seeded), each in its own directory."""
    rng = random.Random(CHECK_SEED)
    cells = rng.sample(job.cells, min(n, len(job.cells)))
    picked = []
    for cell in cells:
        repeat = rng.randrange(job.repeats)
        spec = next(s for s in job.specs() if s.cell == cell and s.repeat == repeat)
        where = job.out / "check" / cell.key
        picked.append(
            replace(
                spec, record_path=where / f"r{repeat}.mcap", result_path=where / f"r{repeat}.json"
            )
        )
    return picked


def compare(spec: RunSpec, twin: Optional[RunOutcome], processes: RunOutcome) -> CheckResult:
    name = f"{spec.cell.key} r{spec.repeat}"
    if twin is None or not twin.ok:
        return CheckResult(spec, twin, processes, False, f"{name}: the twin has no outcome")
    if not processes.ok:
        return CheckResult(
            spec, twin, processes, False, f"{name}: the process run failed: {processes.error}"
        )
    a, b = twin.verdict, processes.verdict
    problems = []
    if a["converged"] != b["converged"]:
        problems.append(
            f"twin {'converged' if a['converged'] else 'did not converge'}, "
            f"processes {'converged' if b['converged'] else 'did not'}"
        )
    if a.get("convergence_time") != b.get("convergence_time"):
        problems.append(
            f"convergence time {a.get('convergence_time')} vs {b.get('convergence_time')}"
        )
    ea, eb = a.get("final_max_edge_error"), b.get("final_max_edge_error")
    gap = math.inf if (ea is None) != (eb is None) else (0.0 if ea is None else abs(ea - eb))
    if not gap <= EDGE_ERROR_TOL:
        problems.append(f"final edge error {ea} vs {eb}")
    verdict = "converged" if a["converged"] else "not converged"
    if problems:
        return CheckResult(
            spec, twin, processes, False, f"{name}: DISAGREE: " + "; ".join(problems)
        )
    return CheckResult(
        spec,
        twin,
        processes,
        True,
        f"{name}: agree ({verdict}, final edge errors differ by {gap:.3g})",
    )


def check(
    job: Sweep, n: int, runner: Callable[[RunSpec], RunOutcome], jobs: int = 1
) -> list[CheckResult]:
    """Run `n` sampled runs through `runner` (real processes, lockstep) and compare each
    with the twin's outcome already on disk."""
    from concurrent.futures import ThreadPoolExecutor

    specs = check_specs(job, n)
    twins = [
        load_outcome(job.out / "runs" / spec.cell.key / f"r{spec.repeat}.json") for spec in specs
    ]
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        outcomes = list(pool.map(runner, specs))
    results = []
    for spec, twin, outcome in zip(specs, twins, outcomes):
        save_outcome(spec.result_path, outcome)
        results.append(compare(spec, twin, outcome))
    return results
