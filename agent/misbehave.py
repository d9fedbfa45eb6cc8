"""Misbehaving agents for chaos tests (hidden `swarm agent --misbehave KIND`).

After dora's misbehaving test nodes: each kind is a way a real process goes wrong.

- `ignore-sigterm`: works normally but ignores SIGTERM (only SIGKILL ends it).
- `hang`: connects and holds its liveliness token, then never computes or answers
  again, and ignores SIGTERM and SIGINT (a deadlocked process).
- `silent`: connects and holds its token but never publishes; exits on SIGTERM.
"""

from __future__ import annotations

import signal
import threading
import time
from typing import Callable

KINDS = ("ignore-sigterm", "hang", "silent")


def check(kind: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"--misbehave: unknown kind {kind!r}; choose from {', '.join(KINDS)}")
    return kind


def prepare(kind: str) -> None:
    """Change signal handling; call after the normal handlers are installed."""
    if kind in ("ignore-sigterm", "hang"):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if kind == "hang":
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def run(kind: str, loop: Callable[[], None], stop: threading.Event,
        announce: Callable[[], None] = lambda: None) -> None:
    """Run the agent's loop the way `kind` misbehaves. `announce` declares the liveliness
    token (the normal loops do it themselves, once they listen)."""
    if kind == "ignore-sigterm":
        loop()
    elif kind == "hang":
        announce()
        while True:  # only SIGKILL gets us out
            time.sleep(3600)
    elif kind == "silent":
        announce()
        stop.wait()
