"""The test harness's own failure path: a process that ignores SIGTERM is caught in the act."""

from __future__ import annotations

import shutil
import sys

import pytest

import harness

STUBBORN = """
import signal, time
signal.signal(signal.SIGTERM, signal.SIG_IGN)
def stuck_here():
    print("ready", flush=True)
    while True:
        time.sleep(0.05)
stuck_here()
"""


@pytest.mark.network
@pytest.mark.slow
def test_a_process_that_ignores_sigterm_is_dumped_then_killed_and_the_test_fails():
    proc = harness.spawn([sys.executable, "-c", STUBBORN], timeout=60)
    proc.wait_for_line(lambda line: "ready" in line, timeout=20)
    with pytest.raises(AssertionError) as failure:
        proc.stop(grace=0.5)
    message = str(failure.value)
    assert "ignored SIGTERM for 0.5 s" in message
    assert f"--- pid {proc.pid}: " in message and "threads: " in message
    if shutil.which("py-spy"):  # where it can attach, its dump names the stuck function
        assert "stuck_here" in message or "Permission" in message, message
    assert proc.wait(5) == -9  # killed after the dump
