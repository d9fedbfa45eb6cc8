"""`swarm sweep`'s process ends without tearing its modules down (tools/cli/main.py,
`_exit_now`): with its status, its output flushed and its exit functions run, and only
when no other thread would have kept it alive."""

from __future__ import annotations

import subprocess
import sys

import pytest

ENDS = """
import atexit, sys, threading, time
from swarm.tools.cli.main import _exit_now
atexit.register(lambda: print("exit functions ran", flush=True))
sys.stdout.write("written, not flushed; ")
if sys.argv[1] == "thread":
    threading.Thread(target=time.sleep, args=(0.3,)).start()
_exit_now(SystemExit(int(sys.argv[2])).code)
print("returned;", end=" ")
sys.exit(int(sys.argv[2]))
"""


@pytest.mark.network
@pytest.mark.parametrize("status", [0, 3])
def test_the_process_ends_with_its_status_its_output_and_its_exit_functions(status):
    done = subprocess.run(
        [sys.executable, "-c", ENDS, "alone", str(status)],
        capture_output=True,
        text=True,
        timeout=60,
        start_new_session=True,
    )
    assert done.returncode == status, done.stderr
    assert done.stdout == "written, not flushed; exit functions ran\n"


@pytest.mark.network
def test_a_thread_still_running_is_waited_for_as_by_a_normal_exit():
    done = subprocess.run(
        [sys.executable, "-c", ENDS, "thread", "2"],
        capture_output=True,
        text=True,
        timeout=60,
        start_new_session=True,
    )
    assert done.returncode == 2, done.stderr
    assert done.stdout == "written, not flushed; returned; exit functions ran\n"
