"""A sweep's heatmaps drawn by a forked child that imports matplotlib while the sweep
starts (docs/sweeps.md, "How fast").

matplotlib's import is about 0.5 s of CPU. Imported on a thread of the sweep's, it ran
beside the first runs and slowed them; the sweep's own start (its config, its pool's
imports and forks) keeps one core busy and leaves the other idle. So the sweep forks
this child as soon as its arguments are checked, before any thread of its own: the child
imports matplotlib at a lower priority, then waits for the rows. When the runs are done
the sweep sends them, the child draws and writes the PNGs (`grid.heatmaps` or
`axes.axis_heatmaps`, the same functions the sweep would call) and answers with their
paths. The files are those the sweep would draw itself; if the child cannot answer (it
died, fork was refused, anything), the sweep draws in-process, as it did before, and
reports a failure the same way.

The child ends once it has answered, or when the sweep closes its side of the pipe
unused (a sweep that stops early; one that dies also sends it SIGTERM, PR_SET_PDEATHSIG).
It has a session of its own (a Ctrl-C at the terminal is the sweep's to handle) and holds
no descriptor but its two pipes and /dev/null.
"""

from __future__ import annotations

import os
import pickle
import select
import signal
import sys
import threading
import time
from typing import Callable, Optional

NICE = 10  # the child's import yields to the runs' processes (its drawing does not)
# The child's answer is awaited this long at most; then it is killed and the sweep draws
# in-process (a hung child must not hang the sweep). Drawing takes well under a second.
ANSWER_TIMEOUT_S = 120.0


class Painter:
    """`draw(kind, *args)` in the forked child, or None from `start()` where it cannot be."""

    def __init__(self, pid: int, request: int, reply: int):
        self.pid = pid
        self._request = request  # our write end
        self._reply = reply  # our read end

    @classmethod
    def start(cls) -> Optional[Painter]:
        """Fork the child now; None (then draw in-process) where forking is not safe: not
        Linux, `SWARM_AGENT_START=spawn`, or a second thread in this process."""
        from swarm.tools.launch import agent_fork

        if not agent_fork.wanted() or not agent_fork.single_threaded():
            return None
        request_read, request_write = os.pipe()
        reply_read, reply_write = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        try:
            pid = os.fork()
        except OSError:
            pid = -1
        if pid == 0:  # the child: never returns
            _child(request_read, reply_write, keep={request_read, reply_write})
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        os.close(request_read)
        os.close(reply_write)
        if pid < 0:
            os.close(request_write)
            os.close(reply_read)
            return None
        return cls(pid, request_write, reply_read)

    def draw(self, kind: str, *args) -> Optional[list]:
        """The child's answer, the paths it wrote; None if it gave none."""
        try:
            try:
                _write_all(self._request, pickle.dumps((kind, args)))
            finally:
                self.close()
            answer = _read_all(self._reply, time.monotonic() + ANSWER_TIMEOUT_S)
        except TimeoutError:  # (an OSError) it hangs: ended here, the sweep draws them itself
            os.kill(self.pid, signal.SIGKILL)
            answer = b""
        except OSError:  # it died: the sweep draws them itself
            answer = b""
        finally:
            os.close(self._reply)
            _reap(self.pid)
        try:
            status, value = pickle.loads(answer)
        except Exception:
            return None
        return value if status == "ok" else None

    def close(self) -> None:
        """No drawing after all: the child ends (it reads an empty request)."""
        if self._request >= 0:
            os.close(self._request)
            self._request = -1


def _kinds(spare: list) -> dict[str, Callable]:
    """What the child draws; `spare`: empty heatmap figures it built while it waited."""
    from swarm.tools.sweep import grid
    from swarm.tools.sweep.axes import axis_heatmaps

    def heatmaps(*args):
        return grid.heatmaps(*args, figures=iter(spare))

    return {"heatmaps": heatmaps, "axis_heatmaps": axis_heatmaps}


def _child(request: int, reply: int, keep: set[int]) -> None:
    status = 1
    try:
        import gc

        gc.freeze()  # the sweep's objects are not ours to collect (and close)
        os.setsid()
        from swarm.tools.launch import agent_fork

        agent_fork.die_with_parent()
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_SETMASK, set())
        null = os.open(os.devnull, os.O_RDWR)
        for fd in (0, 1, 2):
            os.dup2(null, fd)
        _close_all_but({0, 1, 2, *keep})
        spare: list = []
        loader = threading.Thread(
            target=_load_plotting_low, args=(spare,), name="load-plotting", daemon=True
        )
        loader.start()  # while this thread waits for the rows
        data = _read_all(request)
        loader.join()
        if data:
            kind, args = pickle.loads(data)
            try:
                answer = ("ok", _kinds(spare)[kind](*args))
            except Exception as error:  # the sweep draws again in-process and says why
                answer = ("error", f"{type(error).__name__}: {error}")
            _write_all(reply, pickle.dumps(answer))
        status = 0
    except BaseException:
        pass
    finally:
        os._exit(status)


def _load_plotting_low(spare: list) -> None:
    """matplotlib's import, and one empty heatmap figure into `spare` (a quarter of a
    1-cell map's drawing), on a thread of its own at a lower priority: Linux keeps a nice
    value per thread, so this yields to the runs' processes while the drawing, on the
    child's main thread once the rows came, does not (at nice 10 it would get a tenth of
    a core beside one busy process of another user, and the sweep waits for it)."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), NICE)
    except OSError:
        pass
    try:
        from swarm.tools.sweep import grid

        grid.load_plotting()
        spare.append(grid.heatmap_figure())
    except Exception:  # the drawing imports it again, and answers with what is wrong
        pass


def _close_all_but(keep: set[int]) -> None:
    try:
        descriptors = [int(name) for name in os.listdir("/proc/self/fd")]
    except OSError:
        return
    for fd in descriptors:
        if fd not in keep:
            try:
                os.close(fd)
            except OSError:  # the listing's own, closed already
                pass


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def _read_all(fd: int, deadline: Optional[float] = None) -> bytes:
    """Everything until end of file; TimeoutError once `deadline` (monotonic) has passed."""
    chunks = []
    while True:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise TimeoutError
        try:
            chunk = os.read(fd, 1 << 16)
        except InterruptedError:
            continue
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)


def _reap(pid: int) -> None:
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:
        pass
