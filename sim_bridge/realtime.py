"""Did a wall-clock run keep up with real time? (docs/realtime.md)

A wall-clock run whose machine cannot run the loop at its rates does not test the
law: measurements go out late or not at all, commands act on old measurements,
and a run that diverges says nothing about the law. `assess(figures)` judges a
run from what it measured:

- the bridge's missed control ticks (`bridge_overruns`) and skipped plant steps
  (deadlines of the plant's schedule that passed before the bridge got to them);
- the control latency (measure to command, as the bridge saw it) against the
  control period `1 / rate_hz`;
- the agents' overruns (deadlines skipped) and late ticks, from their statuses.

The result is `kept_up`, `marginal` or `fell_behind`, with the reasons and the
figures behind it. The thresholds are `MARGINAL` and `FELL_BEHIND` below. A
lockstep run has no real-time to keep up with: its verdict carries
`"realtime": null`.

`EarlyWarning` lets the bridge say so while the run goes, once, from `WARN_AFTER`
seconds of plant time on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Optional

from swarm.runtime.clock import late_threshold

KEPT_UP, MARGINAL_, FELL_BEHIND_ = "kept_up", "marginal", "fell_behind"
WARN_AFTER = 1.0  # plant s before the early warning may fire (a few control ticks to judge)
ADVICE = (
    "the result reflects the machine, not the law: run it with --lockstep, or spread "
    "the agents over more processes or machines (--hosts N)"
)


@dataclass(frozen=True)
class Thresholds:
    """A run is judged by the first level whose any limit it exceeds."""

    missed_ticks: float  # fraction of control ticks the bridge missed
    skipped_steps: float  # fraction of plant steps the bridge did not reach on time
    latency_periods: float  # control latency, in control periods (see `latency_q`)
    latency_q: float  # which percentile of the control latency is compared
    agent_overruns: float  # fraction of the agents' deadlines skipped
    agent_late: float  # fraction of the agents' ticks started late (`runtime.clock.late_threshold`)


# An occasional missed tick is harmless (agents hold a measurement until `stale_after`).
# A skipped plant step is integrated in bulk with the commands held, so the plant stays
# right; only taking commands waits, which the latency already measures. A bridge late
# for most of its steps, though, is saturated.
MARGINAL = Thresholds(
    missed_ticks=0.05,
    skipped_steps=0.25,
    latency_periods=1.0,
    latency_q=99,
    agent_overruns=0.05,
    agent_late=0.5,
)
FELL_BEHIND = Thresholds(
    missed_ticks=0.10,
    skipped_steps=0.50,
    latency_periods=1.0,
    latency_q=50,
    agent_overruns=0.10,
    agent_late=math.inf,
)


@dataclass
class Figures:
    rate_hz: float
    plant_hz: float
    control_ticks: int = 0  # control ticks due so far
    missed_ticks: int = 0
    plant_steps: int = 0  # plant steps due so far
    skipped_steps: int = 0
    latency_p50_s: Optional[float] = None
    latency_p99_s: Optional[float] = None
    latency_samples: int = 0
    agents_reporting: int = 0  # agents with at least one status
    agent_ticks: int = 0
    agent_overruns: int = 0
    agent_late_ticks: int = 0

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


# Figures' field names, once. Not `dataclasses.asdict` at every assessment: it calls
# `fields()`, whose `tuple(<generator>)` CPython builds by resizing a tuple rather than
# taking one from its free list, and frees into that list, where it stays (up to 2,000
# tuples of each size). The early warning assesses twice a second, so a wall-clock bridge
# grew by 2 such 144-byte tuples a second (~1 MB an hour) for its first 17 minutes
# (docs/memory.md, "Where the creep was").
_FIGURE_NAMES = tuple(f.name for f in fields(Figures))


def _fraction(part: int, whole: int) -> float:
    return part / whole if whole > 0 else 0.0


def _breaches(f: Figures, limits: Thresholds) -> list[str]:
    reasons = []
    missed = _fraction(f.missed_ticks, f.control_ticks)
    if missed > limits.missed_ticks:
        reasons.append(
            f"the bridge missed {f.missed_ticks} of {f.control_ticks} control ticks "
            f"({100 * missed:.1f} %)"
        )
    skipped = _fraction(f.skipped_steps, f.plant_steps)
    if skipped > limits.skipped_steps:
        reasons.append(
            f"the bridge reached {f.skipped_steps} of {f.plant_steps} plant steps late "
            f"({100 * skipped:.1f} %, plant_hz {f.plant_hz:g})"
        )
    latency = f.latency_p50_s if limits.latency_q == 50 else f.latency_p99_s
    if latency is not None and latency > limits.latency_periods * f.period_s:
        reasons.append(
            f"control latency p{limits.latency_q:g} {1e3 * latency:.1f} ms against a "
            f"control period of {1e3 * f.period_s:.1f} ms"
        )
    due = f.agent_ticks + f.agent_overruns
    overruns = _fraction(f.agent_overruns, due)
    if overruns > limits.agent_overruns:
        reasons.append(
            f"the agents skipped {f.agent_overruns} of {due} deadlines ({100 * overruns:.1f} %)"
        )
    late = _fraction(f.agent_late_ticks, f.agent_ticks)
    if late > limits.agent_late:
        reasons.append(
            f"{100 * late:.0f} % of the agents' ticks started more than "
            f"{1e3 * late_threshold(f.rate_hz):.1f} ms late"
        )
    return reasons


def assess(f: Figures) -> dict:
    """The verdict's `realtime` field: {"assessment", "reasons", "figures"}."""
    reasons = _breaches(f, FELL_BEHIND)
    assessment = FELL_BEHIND_
    if not reasons:
        reasons = _breaches(f, MARGINAL)
        assessment = MARGINAL_ if reasons else KEPT_UP
    figures = {name: getattr(f, name) for name in _FIGURE_NAMES}  # what asdict gives: flat
    figures["control_period_s"] = f.period_s
    return {"assessment": assessment, "reasons": reasons, "figures": figures}


def figures_of(wall) -> Figures:
    """What a wall-clock run (its `sim_bridge.drivers.WallDriver`) has measured so far."""
    bridge = wall.bridge
    config = bridge.config
    schedule = wall.schedule
    latency = wall.control_latency
    f = Figures(
        rate_hz=config.rate_hz,
        plant_hz=config.plant_hz,
        control_ticks=bridge.last_tick + 1,
        missed_ticks=bridge.bridge_overruns,
        plant_steps=0 if schedule is None else schedule.index,
        skipped_steps=0 if schedule is None else schedule.stats.overruns,
        latency_p50_s=latency.percentile(50),
        latency_p99_s=latency.percentile(99),
        latency_samples=latency.count,
    )
    for ledger in bridge.ledger.values():
        status = ledger.status
        if status is None or status.mode != "wall":
            continue
        f.agents_reporting += 1
        f.agent_ticks += status.ticks
        f.agent_overruns += status.overruns
        f.agent_late_ticks += status.late_ticks
    return f


class EarlyWarning:
    """Says once, from `WARN_AFTER` s of plant time on, that the run is falling behind."""

    def __init__(self, after: float = WARN_AFTER):
        self.after = after
        self.warned = False

    def check(self, wall, t: float) -> Optional[dict]:
        """The assessment so far of a wall-clock run (its `WallDriver`) if it is the first
        time it reads `fell_behind`, else None."""
        if self.warned or t < self.after:
            return None
        judged = assess(figures_of(wall))
        if judged["assessment"] != FELL_BEHIND_:
            return None
        self.warned = True
        return judged


def warning_text(judged: dict, t: float) -> str:
    """The early warning, one line."""
    return (
        f"warning: at t = {t:.2f} s this machine is falling behind real time "
        f"({'; '.join(map(str, judged.get('reasons') or []))}); {ADVICE}"
    )


def verdict_lines(realtime: Optional[dict]) -> list[str]:
    """What `swarm up` and `swarm analyze` print about a verdict's `realtime` field."""
    if realtime is None:
        return []
    assessment = realtime.get("assessment")
    reasons = "; ".join(realtime.get("reasons") or [])
    if assessment == FELL_BEHIND_:
        return [f"real time: FELL BEHIND ({reasons})", f"  {ADVICE}"]
    if assessment == MARGINAL_:
        return [f"real time: marginal ({reasons}); the result may partly reflect the machine"]
    return ["real time: kept up"]


def fell_behind(verdict: Optional[dict]) -> bool:
    """Did the run that gave this verdict fall behind real time?"""
    realtime = (verdict or {}).get("realtime")
    return isinstance(realtime, dict) and realtime.get("assessment") == FELL_BEHIND_


def from_recording(
    mode: str,
    recorded_verdict: Optional[dict],
    statuses: list[dict],
    events: list[dict],
    rate_hz: float,
    plant_hz: float,
) -> Optional[dict]:
    """The `realtime` field of a recorded run, for `swarm analyze`: the recorded verdict's;
    without one (a run cut short), the bridge's early warning if it gave one, else an
    assessment from the agents' last recorded statuses alone (`"partial": true`)."""
    if mode != "wall":
        return None
    if recorded_verdict is not None and "realtime" in recorded_verdict:
        return recorded_verdict["realtime"]
    for event in reversed(events):
        if event.get("kind") == "falling_behind" and isinstance(event.get("realtime"), dict):
            return {**event["realtime"], "partial": True}
    last: dict = {}
    for status in statuses:
        if isinstance(status, dict) and status.get("mode") == "wall":
            last[status.get("id")] = status
    if not last:
        return None
    f = Figures(rate_hz=rate_hz, plant_hz=plant_hz, agents_reporting=len(last))
    for status in last.values():
        f.agent_ticks += int(status.get("ticks") or 0)
        f.agent_overruns += int(status.get("overruns") or 0)
        f.agent_late_ticks += int(status.get("late_ticks") or 0)
    return {**assess(f), "partial": True}
