"""Where the bridge hands what it records: a `Recorder`, a live viewer, both (`live.Tee`),
or nothing (`NullRecorder`), so the bridge never asks whether anyone records.

`active` says whether the records are kept: False lets the bridge skip work done only
for the record (parsing commands it would supersede at once, `Bridge` docs).
"""

from __future__ import annotations


class NullRecorder:
    """The recorder's calls, doing nothing: a run that records nothing."""

    active = False

    def state(self, t, positions) -> None:
        pass

    def scene(self, t, positions, headings=None, links=None) -> bool:
        return False

    def plant(self, t, record) -> None:
        pass

    def sense(self, agent, record, t) -> None:
        pass

    def cmd(self, agent, record, t) -> None:
        pass

    def sense_raw(self, agent, message, t, **delivery) -> None:
        pass

    def cmd_raw(self, agent, message, t, **delivery) -> None:
        pass

    def peer_raw(self, message, t, **delivery) -> None:
        pass

    def status(self, record, t) -> None:
        pass

    def fault(self, record, t) -> None:
        pass

    def event(self, record, t) -> None:
        pass

    def maybe_flush(self, wall_now) -> bool:
        return False

    def close(self, verdict=None) -> None:
        pass
