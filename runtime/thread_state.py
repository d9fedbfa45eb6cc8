"""A Python thread state kept for a zenoh thread that runs Python callbacks.

A subscriber callback with `indirect=False` runs on zenoh's receive thread, which Python
did not start: for each call, zenoh-python (pyo3) takes the GIL with `PyGILState_Ensure`,
which finds no thread state for the thread and creates one, and gives it back with
`PyGILState_Release`, which, with nothing else holding it, deletes that thread state
again. So every callback built and tore down a thread state and its first frame chunk:
an `mmap`, page faults on the new pages and a `munmap` (with a TLB shootdown sent to the
other core) per call, about 15 % of a lone lockstep agent's samples in `perf`
(benchmarks/README.md, "A lone agent's tick", 2026-12-24).

`keep_thread_state()`, called from such a callback, takes one more `PyGILState_Ensure`
and never releases it: the thread's state then outlives each call, as a Python thread's
does, and the next callbacks on that thread reuse it (and its frame chunk). Nothing
else changes: the GIL is still taken and given back around every call. A kept state
stays until the interpreter ends (a few kB per thread; zenoh's threads end with the
process). On a Python thread it only raises that thread's hold count, which its own
end ignores.
"""

from __future__ import annotations

import threading

# A thread-local is per thread state: on a thread whose state is rebuilt every call it is
# empty every call, so `kept` is set exactly once the state is kept.
_local = threading.local()


def keep_thread_state() -> None:
    """Keep the calling thread's Python thread state for the thread's life (see above);
    call it with the GIL held. Costs an attribute lookup once done."""
    if getattr(_local, "kept", False):
        return
    import ctypes

    ctypes.pythonapi.PyGILState_Ensure()  # never released, on purpose
    _local.kept = True


def kept(callback):
    """`callback(sample)` that first keeps its thread's state (`keep_thread_state`)."""

    def call(sample) -> None:
        keep_thread_state()
        callback(sample)

    return call
