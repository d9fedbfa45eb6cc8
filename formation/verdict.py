"""The verdict of one run, computed from its sampled trajectory.

The bridge computes it from the `/state` samples it records, and `swarm analyze`
from the same samples read back, so both give the same dict.
"""

from __future__ import annotations

import math

import numpy as np

from swarm.formation import bodies, leader, scenario
from swarm.formation.graph import Formation
from swarm.formation.metrics import EDGE_TOL, convergence_time, edge_errors, flipped


def verdict_from_states(formation: Formation, times, positions, tol: float = EDGE_TOL) -> dict:
    """Summarise a trajectory: times (T,) plant seconds, positions (T, n, 2) world frame.

    - `converged`: every edge within `tol` and no clique flipped, from
      `convergence_time` to the last sample;
    - `final_max_edge_error`: the largest relative edge error at the last sample;
    - `flipped_cliques`: cliques whose orientation at the end is opposite to the target's;
    - `flips`: how many times any clique changed between right and flipped over the run;
    - `steady_error`: the median and p95 of the max edge error over the last 25 % of the
      samples (under sensor noise the error settles at a floor instead of vanishing).
    """
    times = np.asarray(times, dtype=float)
    positions = np.asarray(positions, dtype=float)
    if times.ndim != 1 or len(times) == 0:
        raise ValueError("verdict: need at least one sample, times of shape (T,)")
    if positions.shape != (len(times), formation.n, 2):
        raise ValueError(
            f"verdict: positions have shape {positions.shape}, expected ({len(times)}, {formation.n}, 2)"
        )
    errors = edge_errors(formation, positions).max(axis=-1)  # (T,)
    wrong_side = flipped(formation, positions)  # (T, C)
    ok = (errors <= tol) & ~wrong_side.any(axis=-1)
    settled = convergence_time(times, ok)
    final_flipped = [list(formation.cliques[c]) for c in np.flatnonzero(wrong_side[-1])]
    verdict = {
        "converged": not math.isnan(settled),
        "convergence_time": None if math.isnan(settled) else float(settled),
        "final_max_edge_error": finite_or_none(errors[-1]),
        "flipped_cliques": final_flipped,
        "flips": int(np.count_nonzero(wrong_side[1:] != wrong_side[:-1])),
        "duration": float(times[-1] - times[0]),
        "samples": int(len(times)),
        "edge_tol": float(tol),
        "steady_error": steady_error(errors),
    }
    monitor = bodies.monitor_for(formation)
    if monitor is not None:
        for t, p in zip(times.tolist(), positions):
            monitor.add(t, p)
    phases = leader.phases_for(formation)
    if phases is not None:
        for t, p, error, good in zip(times.tolist(), positions, errors.tolist(), ok.tolist()):
            phases.add(t, p, error, good)
        verdict["leader"] = phases.result()
    aftermath = scenario.aftermath_for(formation)
    if aftermath is not None:
        for t, error, good in zip(times.tolist(), errors.tolist(), ok.tolist()):
            aftermath.add(t, error, good)
        verdict["events"] = aftermath.result()
    return bodies.apply(verdict, monitor)


def steady_error(max_errors) -> dict:
    """Median and p95 of the max edge error (T,) over the last quarter of the samples."""
    errors = np.asarray(max_errors, dtype=float)
    return steady_of_tail(errors[len(errors) - max(1, len(errors) // 4) :])


def steady_of_tail(tail: np.ndarray) -> dict:
    """`steady_error` of the tail itself (formation/running_verdict.py keeps only the tail)."""
    if not np.isfinite(tail).all():
        return {"median": None, "p95": None}
    return {"median": float(np.median(tail)), "p95": float(np.percentile(tail, 95))}


def finite_or_none(value) -> float | None:
    """JSON has no NaN: a blown-up trajectory reports null."""
    value = float(value)
    return value if math.isfinite(value) else None
