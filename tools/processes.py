"""Starting and stopping the processes of a run (`swarm up`).

Every child runs in its own session / process group and receives SIGTERM if its
parent dies (PR_SET_PDEATHSIG), so nothing outlives `swarm up`, not even after
a kill -9. Stopping a child: SIGTERM to its group, a grace period, then SIGKILL
to the group.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterable


def swarm_command() -> list[str]:
    """How to run `swarm` from this same environment."""
    script = Path(sys.executable).with_name("swarm")
    if script.exists():
        return [str(script)]
    found = shutil.which("swarm")
    if found:
        return [found]
    return [
        sys.executable,
        "-c",
        "import sys; from swarm.tools.cli.entry import main; sys.argv[0] = 'swarm'; main()",
    ]


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except Exception:  # not Linux: the process group still gets cleaned up on a normal exit
        pass


def spawn(args: list[str], **popen) -> subprocess.Popen:
    """A child in its own process group, terminated if this process dies."""
    return subprocess.Popen(args, start_new_session=True, preexec_fn=_die_with_parent, **popen)


def signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)  # its pgid is its pid (start_new_session)
    except (ProcessLookupError, PermissionError):
        pass


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:
        return True


def stop_all(
    procs: Iterable[subprocess.Popen], grace: float = 3.0, already_signalled: bool = False
) -> None:
    """SIGTERM every group, wait up to `grace` s for all, then SIGKILL whatever is left."""
    procs = list(procs)
    if not already_signalled:
        for proc in procs:
            if proc.poll() is None:
                signal_group(proc, signal.SIGTERM)
    deadline = time.monotonic() + grace
    for proc in procs:
        remaining = max(0.0, deadline - time.monotonic())
        try:
            proc.wait(timeout=remaining)
        except subprocess.TimeoutExpired:
            pass
    for proc in procs:
        # the group may hold grandchildren even after the leader exited
        if proc.poll() is None or group_alive(proc.pid):
            signal_group(proc, signal.SIGKILL)
    for proc in procs:
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            pass
