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


class DeferredRecorder:
    """A recorder's calls queued and made later, in the same order, with the same
    arguments (`replay`): a lockstep bridge records each tick's start and answers while
    its agents compute the next one, not between their answer and the next tick, where
    the recording was about a sixth of the bridge's CPU a tick, on the run's critical
    path. The recording is the same record for record, since its arguments are values
    (numbers, copies of the positions, bytes) that nothing changes once they are handed
    over; `Bridge.run` uses it only where that holds (`Bridge._defers_recording`)."""

    active = True

    def __init__(self, recorder):
        self.recorder = recorder
        self._calls: list = []

    def __getattr__(self, name: str):
        method = getattr(self.recorder, name)
        if not callable(method):
            return method
        calls = self._calls

        def later(*args, **kwargs) -> None:
            calls.append((method, args, kwargs))

        setattr(self, name, later)  # found directly from now on
        return later

    def replay(self) -> None:
        calls = self._calls
        while calls:
            batch = calls[:]
            del calls[:]
            for method, args, kwargs in batch:
                method(*args, **kwargs)
