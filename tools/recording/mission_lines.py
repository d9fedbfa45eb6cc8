"""The verdict's mission lines, as `swarm up` and `swarm analyze` print them: actuator limits
(clipped steps) and bodies (separation, collisions, the safety margin)."""

from __future__ import annotations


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
    return lines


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
