"""A warm pool's agent member: agents `ids` on one zenoh session, run after run
(docs/sweeps.md).

The process connects to the pool's bridge member once. For every run request on
`swarm/pool/<pool>/run` it builds the run's agents afresh, exactly as a fresh
`swarm agent` would (agent/driver.py: new buses on the run's own keys, new `Agent`s),
runs them until the bridge member's `end` (or a `reset`) for that run, publishes their
final statuses, undeclares everything of the run and reports on `done/<member>`. A
malformed message is counted and skipped.
"""

from __future__ import annotations

import queue
from collections import deque
from contextlib import ExitStack
from typing import Optional, Sequence

from swarm.runtime.pool_messages import WAKE, Done, PoolMessageError, RunRequest
from swarm.runtime.signals import StopFlag

REMEMBERED_ENDS = 64  # run ids ended before their request was taken


def member_name(ids: Sequence[int]) -> str:
    from swarm.agent.host import format_ids

    return "agent-" + format_ids(list(ids))


class RunStop(StopFlag):
    """A run's stop flag whose waiter (`EitherStop.wait`) wakes as soon as it is set: the
    run's end comes on a zenoh thread, a signal in a handler, and `SimpleQueue.put` is
    reentrant, so `set` still takes no lock."""

    def __init__(self) -> None:
        super().__init__()
        self.bell: queue.SimpleQueue[None] = queue.SimpleQueue()

    def set(self) -> None:
        super().set()
        self.bell.put(None)


class EitherStop:
    """Set when either flag is: the run's end, or the process's. `wait` wakes at once when
    `run` (a RunStop) is set, within `poll` s when another flag is."""

    def __init__(self, run: RunStop, *flags):
        self.run = run
        self.flags = (run, *flags)

    def is_set(self) -> bool:
        return any(flag.is_set() for flag in self.flags)

    def wait(self, timeout: Optional[float] = None, poll: float = 0.02) -> bool:
        import time

        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.is_set():
            step = poll
            if deadline is not None:
                step = min(poll, deadline - time.monotonic())
                if step <= 0:
                    return False
            try:
                self.run.bell.get(timeout=step)
            except queue.Empty:
                pass
        return True


class _Member:
    def __init__(self, ids: Sequence[int], report):
        self.ids = list(ids)
        self.name = member_name(ids)
        self.lone = len(self.ids) == 1  # runs zenoh on one network thread, and ticks on it
        self.report = report
        self.stop = StopFlag()
        self.inbox: queue.SimpleQueue[Optional[bytes]] = queue.SimpleQueue()
        self.current: Optional[tuple[str, RunStop]] = None  # the run in progress
        self.ended: deque[str] = deque(maxlen=REMEMBERED_ENDS)
        self.bad_messages = 0

    def on_end(self, sample) -> None:  # an end or a reset; on a zenoh thread, never raises
        from swarm.runtime.pool_messages import decode_run_id

        try:
            run = decode_run_id(sample.payload.to_bytes(), str(sample.key_expr).rsplit("/", 1)[-1])
        except PoolMessageError as error:
            self.bad_messages += 1
            self.report(f"{self.name}: skipped a bad message: {error}")
            return
        current = self.current
        if current is not None and run in (None, current[0]):
            current[1].set()
        elif run is not None:
            self.ended.append(run)

    def stop_now(self) -> None:  # from a signal handler: no locks
        self.stop.set()
        self.inbox.put(WAKE)  # SimpleQueue.put is reentrant: safe here
        current = self.current
        if current is not None:
            current[1].set()

    def serve(self, session, done_publisher) -> None:
        from swarm.runtime.pool_messages import encode_done, failure_text, requests

        for request in requests(self.inbox, self.stop, self._skip):
            try:
                error = self.run_one(session, request)
            except Exception as failure:  # one run's failure is not the pool's
                error = failure_text(failure)
            done_publisher.put(encode_done(Done(request.run, self.name, error=error)))

    def _skip(self, error: PoolMessageError) -> None:
        self.bad_messages += 1
        self.report(f"{self.name}: skipped a bad message: {error}")

    def run_one(self, session, request: RunRequest) -> Optional[str]:
        from swarm.agent.driver import check_ids, drive, hosted
        from swarm.formation.graph import Formation
        from swarm.runtime.keys import Keys
        from swarm.runtime.run_config import parse_config

        formation = Formation(parse_config(request.config, f"run {request.run}"))
        check_ids(formation, self.ids, "pool member")
        run_stop = RunStop()
        self.current = (request.run, run_stop)
        try:
            if request.run in self.ended:  # its plant stopped before this member began
                return None
            keys = Keys(request.run)
            stop = EitherStop(run_stop, self.stop)
            with hosted(session, keys, formation, self.ids, request.lockstep) as agents:
                # a lone agent ticks on zenoh's receive thread, as in `swarm agent` (driver.main)
                drive(session, keys, agents, request.lockstep, stop, receive_thread=self.lone)
            return None
        finally:
            self.current = None


def serve(
    transport,
    pool: str,
    ids: Sequence[int],
    *,
    connect: Optional[list[str]] = None,
    connect_timeout: float = 30.0,
    report=lambda text: None,
) -> int:
    """The agent member `ids` of pool `pool` until SIGINT / SIGTERM; returns the bad
    messages seen. `report(text)`: a line for the member's log."""
    from swarm.runtime.keys import PoolKeys
    from swarm.runtime.session import open_with_retry, use_one_network_thread, zenoh_config
    from swarm.runtime.signals import on_stop_signals

    keys = PoolKeys(pool)
    zconf = zenoh_config(transport, "agent", connect=connect)
    member = _Member(ids, report)
    with ExitStack() as stack:
        stack.callback(on_stop_signals(member.stop_now))
        if member.lone:  # before its first session, as a lone `swarm agent` (driver.main)
            use_one_network_thread()
        session = open_with_retry(zconf, connect_timeout, member.stop.is_set)
        if session is None:
            return member.bad_messages
        stack.callback(session.close)
        for entity in (
            session.declare_subscriber(keys.run, lambda s: member.inbox.put(s.payload.to_bytes())),
            session.declare_subscriber(keys.end, member.on_end),
            session.declare_subscriber(keys.reset, member.on_end),
        ):
            stack.callback(entity.undeclare)
        done_publisher = session.declare_publisher(keys.done(member.name))
        stack.callback(done_publisher.undeclare)
        # last: the token says this member listens
        stack.callback(session.liveliness().declare_token(keys.member(member.name)).undeclare)
        member.serve(session, done_publisher)
        return member.bad_messages
