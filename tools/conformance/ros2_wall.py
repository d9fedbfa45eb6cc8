"""What the conformance kit reads of a Twist on the wall clock (the ROS 2 face, docs/ros2.md).

A JSON Cmd says its tick (`seq`), its time on the agent's clock (`t`) and the measurement
it was computed from (`sense_seq`). A Twist says none of that, but every sample an
rmw_zenoh publisher puts carries its attachment (runtime/ros2_wire.py): the publisher's
sequence number, rising by one per message, and the source timestamp, its system clock
in ns at publication. So the wall-clock checks read a Twist as the Cmd
`WallCmd(seq, t, u, sense_seq)` with

- `seq`: the attachment's sequence number (rmw_zenoh's publisher counts from 1,
  zenoh-ros2-sdk's from 0);
- `t`: the source timestamp, in s since the kit's own system clock read just before it
  sent the phase's first measurement (the kit and the agent share the machine's clock),
  which must lie before the Twist's arrival on the same clock (`arrived`);
- `sense_seq`: the measurement whose law the Twist equals, of those sent before it
  arrived (the last sent if several: only a leader's zero commands equal several),
  or None for a command no law gives (zero once stale, or a wrong law).

The scripted measurements all differ, so the law's answer names the measurement.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from swarm.runtime.ros2_wire import Attachment
from swarm.tools.conformance.reference import close

NO_ATTACHMENT = "a Twist without rmw_zenoh's attachment (33 bytes: seq, source timestamp, GID)"


@dataclass(frozen=True)
class TwistSample:
    """A Twist as it came: its numbers, its attachment (None if not rmw_zenoh's layout)."""

    ux: float
    uy: float
    attachment: Optional[Attachment]
    wall_ns: int  # the kit's system clock when it came


@dataclass(frozen=True)
class WallCmd:
    """What the wall-clock checks read of a command, on either face (a JSON Cmd's fields)."""

    seq: int
    t: float
    u: tuple[float, float]
    sense_seq: Optional[int]
    gid: bytes = b""  # the ROS 2 face: the publisher's GID from the attachment
    arrived: float = 0.0  # the ROS 2 face: when it came, on the clock of `t`


class SentLog:
    """Every measurement the kit sent in a phase: when, its seq, and the law's answer to it."""

    def __init__(self, reference):
        self.reference = reference
        self.first_ns: Optional[int] = None  # the kit's system clock before the first one
        self._sent: list[tuple[float, int, tuple[float, float]]] = []

    def add(self, at: float, wall_ns: int, seq: int, rel) -> None:
        if self.first_ns is None:
            self.first_ns = wall_ns
        self._sent.append((at, seq, self.reference.command(rel)))

    def used(self, u, arrived: float) -> Optional[int]:
        """The seq of the last measurement sent before `arrived` whose law gives `u`."""
        for sent_at, seq, law in reversed(self._sent):
            if sent_at <= arrived and close(u, law):
                return seq
        return None


def read(twist: TwistSample, arrived: float, log: SentLog) -> Optional[WallCmd]:
    """The Twist as a WallCmd, or None if it has no rmw_zenoh attachment."""
    a = twist.attachment
    if a is None or log.first_ns is None:
        return None
    u = (twist.ux, twist.uy)
    t = (a.source_timestamp_ns - log.first_ns) / 1e9
    came = (twist.wall_ns - log.first_ns) / 1e9
    return WallCmd(a.sequence_number, t, u, log.used(u, arrived), a.gid, came)
