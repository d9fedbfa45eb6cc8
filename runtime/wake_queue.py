"""A queue whose timed `get` keeps its timeout when a signal handler runs inside it.

`queue.SimpleQueue.get(timeout=...)` (CPython 3.11.7, and the same code in later
sources) waits on a lock in a loop and, when the wait comes back early (a signal's
EINTR, after the handler ran; or at once, when the lock was free), recomputes the time
left. If that time has passed by then, the next wait is given a negative timeout, which
means "forever": the `get` then returns only when something is put. A loop that waits
on it and checks its stop flag between waits never sees the flag its own SIGTERM
handler set. Under load a handler that runs within a few milliseconds of the wait's end
is enough (the thread waits for the GIL before the handler runs); this is how our
wall-clock agent ignored SIGTERM (docs/running.md, "Stopping").

`WakeQueue` has SimpleQueue's `put`, `get`, `get_nowait` and `empty`, with its items in
a SimpleQueue (so `put` stays reentrant: a signal handler may call it) and its timed
waits on `threading.Lock.acquire(timeout=...)`, which stops at its deadline even after
a handler ran (CPython checks for the negative time left there).
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Generic, Optional, TypeVar

T = TypeVar("T")


class WakeQueue(Generic[T]):
    def __init__(self) -> None:
        self._items: queue.SimpleQueue[T] = queue.SimpleQueue()
        # held while nothing was put since the last wait began; `put` releases it
        self._bell = threading.Lock()
        self._bell.acquire()

    def put(self, item: T) -> None:
        self._items.put(item)
        # A host's receive thread puts a burst's arrivals one after the other while its
        # loop is busy: the bell is rung already for all but the first, and a raised
        # RuntimeError costs more than the rest of the put; so look first.
        if not self._bell.locked():
            return
        try:
            self._bell.release()
        except RuntimeError:  # rung by another thread since the look
            pass

    def get_nowait(self) -> T:
        return self._items.get_nowait()

    def empty(self) -> bool:
        return self._items.empty()

    def get(self, timeout: Optional[float] = None) -> T:
        """The next item; waits `timeout` s at most (forever if None), then raises
        queue.Empty. Never returns later than the timeout because a handler ran."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                return self._items.get_nowait()
            except queue.Empty:
                pass
            if deadline is None:
                self._bell.acquire()
                continue
            left = deadline - time.monotonic()
            if left <= 0:
                raise queue.Empty
            # a ring for an item taken already wakes this early: the loop waits again
            self._bell.acquire(timeout=left)
