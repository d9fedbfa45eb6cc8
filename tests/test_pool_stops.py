"""A pool member stops at once when told to: a signal ends its wait for run requests, and
the end of a run (or a signal) ends an agent member's wait in that run (runtime/pool_messages.py
`requests` and `WAKE`, agent/pool_agent.py `RunStop` and `EitherStop`)."""

from __future__ import annotations

import os
import queue
import signal
import threading
import time

from swarm.agent.pool_agent import EitherStop, RunStop
from swarm.runtime.pool_messages import POLL_S, WAKE, RunRequest, encode_request, requests
from swarm.runtime.signals import StopFlag, on_stop_signals


def _member_inbox():
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    stop = StopFlag()

    def stop_now() -> None:  # what a member's signal handler does
        stop.set()
        inbox.put(WAKE)

    return inbox, stop, stop_now


def test_a_stop_ends_the_wait_for_run_requests_at_once_not_at_the_next_timeout():
    inbox, stop, stop_now = _member_inbox()
    request = RunRequest(run="triangle-1a2b3c", config={"name": "t"}, lockstep=True, duration=1.0)
    inbox.put(encode_request(request))
    inbox.put(b"\xff")  # skipped, counted
    inbox.put(WAKE)  # nothing while not stopping
    bad: list = []
    served = []
    for got in requests(inbox, stop, bad.append):
        served.append(got)
        threading.Timer(0.05, stop_now).start()  # while the loop waits (POLL_S at a time)
        started = time.monotonic()
    waited = time.monotonic() - started
    assert served == [request] and len(bad) == 1
    assert waited < 0.15, waited


def test_a_signal_ends_the_wait_for_run_requests():
    inbox, stop, stop_now = _member_inbox()
    restore = on_stop_signals(stop_now, (signal.SIGUSR1,))
    try:
        threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGUSR1)).start()
        started = time.monotonic()
        assert list(requests(inbox, stop, lambda error: None)) == []
    finally:
        restore()
    assert time.monotonic() - started < 2.0


def test_a_stop_without_its_wake_still_ends_the_wait_within_a_poll():
    """A signal taken by a thread other than the main one runs the member's handler only
    once the main thread wakes by itself: that takes one POLL_S at most, not 0.2 s."""
    inbox, stop, _ = _member_inbox()
    threading.Timer(0.05, stop.set).start()  # no WAKE: as if nobody ran the handler yet
    started = time.monotonic()
    assert list(requests(inbox, stop, lambda error: None)) == []
    assert time.monotonic() - started < 0.05 + POLL_S + 0.1


def test_an_agent_members_wait_in_a_run_ends_when_the_run_ends_not_a_poll_later():
    run, process = RunStop(), StopFlag()
    either = EitherStop(run, process)
    assert either.wait(0.05) is False and not either.is_set()
    threading.Timer(0.1, run.set).start()
    started = time.monotonic()
    assert either.wait(5.0, poll=1.0) is True  # woken by the run's end, not by the poll
    assert time.monotonic() - started < 0.5


def test_an_agent_members_wait_ends_when_the_process_stops_too():
    either = EitherStop(RunStop(), (process := StopFlag()))
    threading.Timer(0.05, process.set).start()
    assert either.wait(5.0, poll=0.02) is True
    assert either.is_set()
