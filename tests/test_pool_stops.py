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
from swarm.runtime.pool_messages import WAKE, RunRequest, encode_request, requests
from swarm.runtime.signals import StopFlag, on_stop_signals


def _member_inbox():
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    stop = StopFlag()

    def stop_now() -> None:  # what a member's signal handler does
        stop.set()
        inbox.put(WAKE)

    return inbox, stop, stop_now


def _stamped(action, stamps: list):
    """`action`, noting when it ran: a timer fires late on a busy machine (80 ms at load
    30), so a bound on how soon the wait ends counts from the stop, not from the timer's
    start."""

    def run() -> None:
        stamps.append(time.monotonic())
        action()

    return run


def test_a_stop_ends_the_wait_for_run_requests_at_once_not_at_the_next_timeout(monkeypatch):
    from swarm.runtime import pool_messages

    monkeypatch.setattr(pool_messages, "POLL_S", 5.0)  # a timeout the test would notice
    inbox, stop, stop_now = _member_inbox()
    request = RunRequest(run="triangle-1a2b3c", config={"name": "t"}, lockstep=True, duration=1.0)
    inbox.put(encode_request(request))
    inbox.put(b"\xff")  # skipped, counted
    inbox.put(WAKE)  # nothing while not stopping
    bad: list = []
    served, stopped = [], []
    for got in requests(inbox, stop, bad.append):
        served.append(got)
        # while the loop waits (POLL_S at a time)
        threading.Timer(0.05, _stamped(stop_now, stopped)).start()
    waited = time.monotonic() - stopped[0]
    assert served == [request] and len(bad) == 1
    assert waited < 0.1, waited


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
    stopped: list = []
    # no WAKE: as if nobody ran the handler yet
    threading.Timer(0.01, _stamped(stop.set, stopped)).start()
    assert list(requests(inbox, stop, lambda error: None)) == []
    # one POLL_S (0.02 s) and slack; with the old 0.2 s poll this waits about 0.19 s
    assert time.monotonic() - stopped[0] < 0.12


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
