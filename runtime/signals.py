"""Stopping on SIGINT / SIGTERM, safely.

A signal handler runs between two bytecodes of the main thread, possibly while
that thread is inside a lock. `threading.Event.set` takes a lock, so a handler
calling it deadlocks the process when a second signal arrives while the first
handler is still inside `set`. `StopFlag` holds a plain attribute instead: setting it takes
no lock, and waiting on it polls.
"""

from __future__ import annotations

import signal
import time
from typing import Callable, Iterable, Optional


class StopFlag:
    """A stop request that a signal handler (or any thread) may set at any time."""

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: Optional[float] = None, poll: float = 0.05) -> bool:
        """Sleep until set or `timeout` s passed (forever if None); return whether it is set."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._set:
            if deadline is None:
                time.sleep(poll)
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            time.sleep(min(poll, remaining))
        return self._set


def on_stop_signals(
    action: Callable[[], None], signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM)
) -> Callable[[], None]:
    """Call `action()` (which must take no lock) on each of `signals`; returns `restore()`."""
    previous = {sig: signal.signal(sig, lambda *_: action()) for sig in signals}

    def restore() -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    return restore
