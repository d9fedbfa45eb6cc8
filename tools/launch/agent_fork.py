"""Starting `swarm up`'s agent processes by fork instead of fork + exec (docs/performance.md,
"Start-up").

Each `swarm agent` process would import Python, numpy, pydantic, zenoh and the project
again; ten of them on two cores are most of a run's start-up. Instead `swarm up` imports
what an agent runs once (while its bridge starts) and forks each agent from itself. The
child is a process of its own like a spawned one: its own pid and session (process
group), stdin and stdout on /dev/null, stderr shared, SIGTERM when `swarm up` dies,
default signal handlers, no inherited descriptors, and a command line reading
`swarm agent CONFIG --id N ...` in `ps` (as far as the parent's command line has room).
It then runs exactly the command line `swarm up` would have spawned
(tools/launch/lean_entry.py) and exits with its status; `swarm up` manages it by pid as before.

Forking is only safe from a process with one thread and no zenoh session, so it is used
only then: numpy is imported with its BLAS threads turned off (`import_numpy_single_threaded`),
and `usable()` counts the threads at each fork. Anywhere it cannot be used (not Linux,
other threads, a command line without room for the agent's, SWARM_AGENT_START=spawn),
the agent is spawned as always.

`swarm sweep --pool` starts its pools' members the same way (tools/sweep/warm_pool.py,
`POOL_MODULES`): the sweep imports what a member runs, runs included, and forks each
member with its stdout and stderr on pipes of the sweep's.
"""

from __future__ import annotations

import gc
import os
import signal
import subprocess
import sys
import time
from typing import Optional

from swarm.runtime.exit_codes import EXIT_ERROR

ENV = "SWARM_AGENT_START"  # "fork" (the default) or "spawn": every agent by fork + exec

# What an agent process imports to run (tests/test_startup.py, ENTRY_MODULES); a host
# process the same and swarm.agent.host.
WARM_MODULES = (
    "ctypes",  # the child's prctl
    "traceback",
    "swarm.tools.launch.lean_entry",
    "swarm.tools.launch.run_verbs",
    "swarm.agent.main",
    "swarm.agent.driver",
    "swarm.agent.agent_bus",
    "swarm.agent.core",
    "swarm.agent.loop",
    "swarm.runtime.session",
    "swarm.runtime.signals",
    "swarm.runtime.keys",
    "swarm.formation.laws",
)

# What a warm pool's members import to serve and to run (tools/sweep/warm_pool.py): a forked
# member starts its first run as warm as its later ones.
POOL_MODULES = (
    *WARM_MODULES,
    "swarm.tools.launch.pool_verbs",
    "swarm.runtime.pool_messages",
    "swarm.agent.pool_agent",
    "swarm.agent.host",
    "swarm.sim_bridge.pool_bridge",
    "swarm.sim_bridge.main",
    "swarm.sim_bridge.bridge",
    "swarm.sim_bridge.bridge_bus",
    "swarm.sim_bridge.recorder",
    # what the bridge loads lazily in its first run: its random streams, the recording's
    # metadata (importlib.metadata), numpy.ma
    "numpy.random",
    "numpy.ma",
    "email.parser",
    "swarm.agent.batch",  # and each agent (driver.TickFanout's one pass)
)
POOL_OPTIONAL_MODULES = ("zstandard",)  # the recording's compressor, where installed

# the verbs a forked child can run (tools/launch/lean_entry.py reads their lines)
FORKABLE_VERBS = ("agent", "host", "pool-bridge", "pool-agent")

# BLAS and OpenMP pools start threads when numpy loads; a forked child would lack them.
_THREAD_POOLS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

_PR_SET_NAME = 15
_PR_SET_PDEATHSIG = 1


def wanted() -> bool:
    """Whether this platform and the environment allow forking agents at all."""
    choice = os.environ.get(ENV) or "fork"
    if choice not in ("fork", "spawn"):
        from swarm.tools.errors import fail

        fail(f"{ENV}: {choice!r} is neither fork nor spawn")
    return choice == "fork" and hasattr(os, "fork") and sys.platform.startswith("linux")


def import_numpy_single_threaded() -> None:
    """Import numpy (unless imported already) with one BLAS thread. The environment is left
    as it was, so the bridge and every spawned process get the user's settings."""
    if "numpy" in sys.modules:
        return  # then usable() finds its threads, if it has any
    saved = {name: os.environ.get(name) for name in _THREAD_POOLS}
    for name in _THREAD_POOLS:
        os.environ.setdefault(name, "1")
    try:
        import numpy  # noqa: F401  (its thread pools read the settings once, now)
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def warm(
    hosts: bool = False, modules: tuple[str, ...] = WARM_MODULES, optional: tuple[str, ...] = ()
) -> bool:
    """Import what an agent (or with `hosts`, a host; or `modules`, and those of
    `optional` that are installed) runs; False (then they are spawned) if that fails."""
    try:
        for module in (*modules, *(("swarm.agent.host",) if hosts else ())):
            __import__(module)  # as an import statement does: -X importtime shows it
    except Exception:
        return False
    for module in optional:
        try:
            __import__(module)
        except ImportError:
            pass
    return True


def single_threaded() -> bool:
    """Whether this process has one thread (the only state it is safe to fork in)."""
    return _threads() == 1


def die_with_parent() -> None:
    """SIGTERM to this (forked) process when its parent dies (Linux)."""
    _prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def _threads() -> int:
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return 0  # unknown: do not fork


def _argv_area() -> Optional[tuple[int, int]]:
    """(address, size) of this process's command line in memory (/proc/self/stat)."""
    try:
        with open("/proc/self/stat", "rb") as handle:
            fields = handle.read().rsplit(b")", 1)[1].split()
        # fields 48 and 49 of proc(5), arg_start and arg_end; `fields` starts at field 3
        start, end = int(fields[45]), int(fields[46])
    except (OSError, IndexError, ValueError):
        return None
    return (start, end - start) if 0 < start < end else None


def title(args: list[str], verb_at: int) -> Optional[bytes]:
    """The command line the child shows (NUL-separated, as the kernel keeps it): `args`,
    else `swarm VERB ...` without the interpreter's path, else without the config; None
    if even that does not fit where this process's own command line is."""
    area = _argv_area()
    if area is None:
        return None
    rest = args[verb_at:]
    for candidate in (args, ["swarm", *rest], ["swarm", rest[0], *rest[2:]]):
        text = b"\0".join(arg.encode() for arg in candidate) + b"\0"
        if len(text) <= area[1]:
            return text
    return None


def usable(args: list[str], verb_at: int) -> bool:
    """Whether this agent (or pool member) can be forked now (else it is spawned)."""
    return args[verb_at] in FORKABLE_VERBS and _threads() == 1 and title(args, verb_at) is not None


class ForkedAgent:
    """A forked agent, managed like a subprocess.Popen (pid, poll, wait, returncode)."""

    def __init__(self, pid: int, args: list[str]):
        self.pid = pid
        self.args = args
        self.returncode: Optional[int] = None

    def poll(self) -> Optional[int]:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: Optional[float] = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(0.01)
        return self.returncode


def fork_agent(
    args: list[str],
    verb_at: int,
    stdout: Optional[int] = None,
    stderr: Optional[int] = None,
    name: Optional[str] = None,
) -> ForkedAgent:
    """Fork a child that runs `args` (a `swarm` command line whose verb is args[verb_at],
    one of tools/launch/lean_entry.py's) and return once it stands in its own session.

    `stdout`, `stderr`: descriptors the child writes its output to (default: /dev/null,
    and this process's stderr); `name`: what `ps` and `top` call it, after `swarm `
    (default: the verb and its fourth word, `agent 3`)."""
    shown = title(args, verb_at)
    name = name or f"{args[verb_at]} {args[verb_at + 3]}"
    outputs = (stdout, stderr)
    parent = os.getpid()
    ready_read, ready_write = os.pipe()
    sys.stdout.flush()
    sys.stderr.flush()
    # signals wait until the child has its own handlers (none is lost, none runs ours there)
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    pid = -1
    try:
        pid = os.fork()
        if pid == 0:  # the child: never returns
            os.close(ready_read)
            _child(args, verb_at, shown, name, outputs, parent, ready_write, blocked)
    finally:
        if pid != 0:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
            if pid < 0:  # fork failed
                os.close(ready_read)
                os.close(ready_write)
    os.close(ready_write)
    try:
        os.read(ready_read, 1)  # b"" too once it is set up or gone: then poll() tells
    finally:
        os.close(ready_read)
    return ForkedAgent(pid, args)


def _child(args, verb_at, shown, name, outputs, parent, ready_write, blocked) -> None:
    status = EXIT_ERROR
    try:
        # `swarm up`'s objects are never collected here: a file object of its, closed
        # below, must not close a descriptor this process reuses
        gc.freeze()
        os.setsid()
        _prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # `swarm up` died before the line above
            os._exit(EXIT_ERROR)
        # A signal that came while this process was still in `swarm up`'s group was
        # meant for that group: ignoring it drops it (a spawned child, in that window,
        # is not Python yet either). Signals to this process arrive only from now on.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        null = os.open(os.devnull, os.O_RDWR)
        os.dup2(null, 0)
        stdout, stderr = outputs
        os.dup2(null if stdout is None else stdout, 1)
        if stderr is not None:
            os.dup2(stderr, 2)
        os.write(ready_write, b"1")
        _close_descriptors()  # ready_write, null and the given outputs too
        if shown is not None:
            _retitle(shown, name)
        sys.argv = ["swarm", *args[verb_at:]]
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        status = _run(args[verb_at], args[verb_at + 1 :], args)
    except SystemExit as stop:
        status = stop.code if isinstance(stop.code, int) else EXIT_ERROR
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
    except BaseException:
        import traceback

        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(status)


def _run(verb: str, rest: list[str], args: list[str]) -> int:
    from swarm.tools.launch.lean_entry import run_lean

    status = run_lean(verb, rest)
    if status is None:  # not a line this path reads: run the command itself
        os.execvp(args[0], args)
    return status


def _close_descriptors() -> None:
    """Close every descriptor but stdin, stdout and stderr, as a spawned child has."""
    try:
        descriptors = [int(name) for name in os.listdir("/proc/self/fd")]
    except OSError:
        os.closerange(3, 1 << 16)
        return
    for fd in descriptors:
        if fd > 2:
            try:
                os.close(fd)
            except OSError:  # the listing's own, closed already
                pass


def _prctl(option: int, value) -> None:
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(option, value, 0, 0, 0)
    except Exception:  # not Linux: the process group still gets cleaned up on a normal exit
        pass


def _retitle(shown: bytes, name: str) -> None:
    """Show `shown` as this process's command line, and `name` as its name (ps, top)."""
    import ctypes

    area = _argv_area()
    if area is None or len(shown) > area[1]:
        return
    start, size = area
    ctypes.memset(start, 0, size)
    ctypes.memmove(start, shown, len(shown))
    _prctl(_PR_SET_NAME, ctypes.c_char_p(f"swarm {name}".encode()[:15]))
