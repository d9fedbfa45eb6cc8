"""The secured router that `swarm up --secure DIR` starts for its run: on a free loopback
port, before the bridge, stopped after it (the ACL is enforced by the router, so a secured
run has one even on one machine)."""

from __future__ import annotations

import queue
import subprocess
import threading
import time
from typing import Callable, Optional

from swarm.tools.processes import spawn, stop_all

ROUTER_READY_TIMEOUT = 20.0  # s


def _lines(stream, sink: queue.Queue[Optional[str]]) -> None:
    # Keeps reading after the router is ready, so its session lines never fill the pipe.
    for line in stream:
        sink.put(line.rstrip("\n"))
    sink.put(None)


def start_router(
    swarm: list[str], secure: str, should_stop: Callable[[], bool] = lambda: False
) -> tuple[Optional[subprocess.Popen], str]:
    """(the router process, its endpoint) or (None, why it did not start); gives up, with
    (None, "interrupted"), as soon as `should_stop()` says so."""
    router = spawn(
        [*swarm, "router", "--secure", secure, "--listen", "tcp/127.0.0.1:0"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        bufsize=1,
    )
    out: queue.Queue[Optional[str]] = queue.Queue()
    threading.Thread(target=_lines, args=(router.stdout, out), daemon=True).start()
    errors: list[str] = []
    error_reader = threading.Thread(target=lambda: errors.extend(router.stderr), daemon=True)
    error_reader.start()
    endpoint = None
    deadline = time.monotonic() + ROUTER_READY_TIMEOUT
    try:
        while True:
            if should_stop():
                stop_all([router], grace=2.0)
                return None, "interrupted"
            if time.monotonic() > deadline:
                raise queue.Empty
            try:
                line = out.get(timeout=0.05)
            except queue.Empty:
                continue
            if line is None:
                break
            if "listening on " in line and endpoint is None:
                endpoint = line.split("listening on ", 1)[1].strip()
            if line.strip() == "router ready" and endpoint:
                return router, endpoint
    except queue.Empty:
        pass
    stop_all([router], grace=2.0)
    error_reader.join(timeout=2.0)
    why = errors[-1].strip().removeprefix("error: ") if errors else "no endpoint announced"
    return None, f"the secured router did not start: {why}"
