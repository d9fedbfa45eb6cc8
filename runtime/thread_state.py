"""A lasting Python thread state for a thread Python did not start (zenoh's receive thread).

zenoh-python runs a callback declared with `indirect=False` on zenoh's own receive
thread, entering Python through `PyGILState_Ensure` and leaving through
`PyGILState_Release`. On a thread Python did not start, that pair creates a thread
state and deletes it again, every callback: CPython 3.11 allocates the new state's frame
stack with an `mmap` of 16 KiB, touches it (a page fault) and `munmap`s it on the way
out, besides building and clearing the state itself (strace of a lone wall-clock agent:
one `mmap`, `munmap` and `gettid` per tick, benchmarks/README.md, "A lone agent's
receive thread"). One more `PyGILState_Ensure`, never released, keeps the state: every
later callback on that thread then finds it and only takes the GIL.

    keep_thread_state()   # first thing in a callback on zenoh's receive thread

The kept state lives as long as the thread (zenoh's runtime threads live as long as
the process); interpreter shutdown deletes it with every other thread state.
"""

from __future__ import annotations

import threading

_kept: set[int] = set()  # idents of the threads whose state is kept


def keep_thread_state() -> None:
    """Keep the calling thread's Python thread state past this callback (once a thread)."""
    ident = threading.get_ident()
    if ident in _kept:
        return
    import ctypes

    ensure = ctypes.pythonapi.PyGILState_Ensure  # a PyDLL function: called with the GIL held
    ensure.restype = ctypes.c_int
    ensure.argtypes = []
    ensure()  # the thread holds the GIL already: this only counts one more user of its state
    _kept.add(ident)
