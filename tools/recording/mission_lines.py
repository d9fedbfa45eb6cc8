"""The verdict's mission lines, as `swarm up` and `swarm analyze` print them: actuator limits
(clipped steps) and bodies (separation, collisions, the safety margin)."""

from __future__ import annotations

import math

import numpy as np


def mission_lines(verdict: dict) -> list[str]:
    lines = []
    clipped = verdict.get("clipped_steps")
    if clipped:
        agents = [
            a for a, row in (verdict.get("per_agent") or {}).items() if row.get("clipped_steps")
        ]
        lines.append(f"actuator limits: {clipped} agent-steps clipped (agents {', '.join(agents)})")
    bodies = verdict.get("bodies")
    if bodies:
        lines += _body_lines(bodies)
    if verdict.get("leader"):
        lines.append(_leader_line(verdict["leader"]))
    for k, event in enumerate(verdict.get("events") or []):
        recover = event["time_to_recover"]
        lines.append(
            f"event {k} ({event['kind']}, t = {event['at']:g}-{event['end']:g} s): peak error "
            f"{100 * event['peak_error']:.3g} %, "
            + (
                "not recovered before the next event or the end"
                if recover is None
                else f"recovered {recover:.3g} s after it ended"
            )
        )
    return lines


def _leader_line(phases: dict) -> str:
    moving = phases["moving"]
    stop = phases["stop"]
    line = f"leader: moves from t = {phases['start']:g} s" + (
        " on" if stop is None else f" to {stop:.3g} s"
    )
    if moving["shape_error"] is not None:
        error, lag = moving["shape_error"], moving["lag"]
        line += (
            f"; while moving: shape error mean {100 * error['mean']:.3g} %, max "
            f"{100 * error['max']:.3g} %, lag mean {lag['mean']:.3g}"
        )
    if stop is not None:
        settled = phases["settling_time"]
        line += "; after the stop: " + (
            "not settled" if settled is None else f"settled in {settled:.3g} s"
        )
    return line


def _body_lines(bodies: dict) -> list[str]:
    lines = []
    closest = bodies.get("min_separation")
    if closest is not None:
        a, b = closest["pair"]
        lines.append(
            f"bodies: min separation {closest['gap']:.4g} between {a} and {b} at "
            f"t = {closest['t']:.3f} s; {bodies['time_within_margin']:.3f} s within the "
            f"margin {bodies['margin']:g}"
        )
    for key, what in (("collisions", "agents"), ("obstacle_collisions", "agent-obstacle")):
        hits = bodies.get(key)
        if hits and hits["count"]:
            pairs = ", ".join(f"({a}, {b})" for a, b in hits["pairs"])
            lines.append(
                f"COLLIDED: {hits['count']} collisions of {what}, the first at "
                f"t = {hits['first_t']:.3f} s; pairs {pairs}"
            )
    return lines


OFFLINE_STEP = 0.01  # s between the grid times the offline collision count looks at
CHUNK = 100  # starts integrated at once for it (the trajectories are kept)


class OfflineCollisions:
    def __init__(self, found: dict, radius):
        collided = found["collided"]
        self.any = bool(collided.any())
        self.count = int(collided.sum())
        first = found["first_t"][collided]
        self.report = {
            "step": OFFLINE_STEP,
            "collided": [bool(c) for c in collided],
            "first_t": [None if math.isnan(t) else float(t) for t in found["first_t"]],
            "min_gap": [float(g) for g in found["min_gap"]],
            "collided_samples": int(collided.sum()),
        }
        total = len(collided)
        line = (
            f"  {int(collided.sum())} of {total} samples pass through a collision "
            f"(bodies of radius {radius})"
        )
        if self.any:
            line += f"; the first at median t = {np.median(first):.3g} s"
        self.line = line


def offline_collisions(simulate, formation, p0, t_end: float):
    """`swarm simulate`'s collision count for a config with `body:` or `obstacles:` (None
    without): every start integrated again, its trajectory kept on a grid of OFFLINE_STEP,
    and checked by `formation.bodies.batch_collisions`."""
    config = formation.config
    if config.body is None and not config.obstacles:
        return None
    from swarm.formation.bodies import batch_collisions

    times = np.linspace(0.0, t_end, int(math.ceil(t_end / OFFLINE_STEP)) + 1)
    parts = []
    for start in range(0, len(p0), CHUNK):
        result = simulate(formation, p0[start : start + CHUNK], t_end, times=times, record=True)
        parts.append(batch_collisions(formation, times, result.trajectory))
    found = {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}
    body = config.body
    radius = (
        "none" if body is None else f"{body.radius:g}" + (" and per agent" if body.radii else "")
    )
    return OfflineCollisions(found, radius)


def offline_starts(formation, samples: int, seed):
    """`swarm simulate`'s random starts; with bodies or obstacles, only starts in which no two
    bodies overlap and none touches an obstacle (robots cannot start inside each other)."""
    config = formation.config
    if config.body is None and not config.obstacles:
        return formation.initial_positions(samples, seed)
    from swarm.formation.bodies import separated_starts
    from swarm.tools.errors import fail

    starts = separated_starts(formation, samples, seed)
    if starts is None:
        fail(
            f"--samples: cannot draw {samples} starts in the initial box in which no two "
            "bodies overlap; make the box larger or the bodies smaller"
        )
    return starts
