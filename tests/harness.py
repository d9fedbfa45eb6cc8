"""Real processes for tests: spawn, wait, clean up. Small on purpose; everybody reuses it.

    import harness          # tests/ is on sys.path under pytest

    endpoint = harness.free_endpoint()                      # tcp/127.0.0.1:<free port>
    bridge = harness.swarm("bridge", "configs/triangle.yaml", "--jsonl", timeout=60)
    ready = bridge.wait_for_line(lambda line: '"ready"' in line, timeout=20)
    agent = harness.swarm("agent", "configs/triangle.yaml", "--id", "1", "--connect", endpoint)
    agent.terminate(); agent.wait(5)                      # SIGTERM to its process group
    assert agent.stop(grace=5) == 0    # the same; if it hangs: py-spy dump, kill, AssertionError
    result = harness.run_swarm("up", "configs/triangle.yaml", "--lockstep", "--json", timeout=60)
    result.returncode, result.stdout, result.stderr

Every process runs in its own session / process group, with a hard timeout after
which its whole group is killed, and carries the environment variable
`SWARM_TEST_TAG` (inherited by its children, e.g. the agents `swarm up` starts).
`kill_leftovers()` (the autouse fixture in conftest.py calls it after every test)
kills every registered group and every process still carrying the tag, by pid
and pgid only; `leftovers()` lists those processes, for tests that check that
nothing was left behind.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

from swarm.tools.processes import swarm_command

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
SWARM = swarm_command()
TAG_ENV = "SWARM_TEST_TAG"
TAG = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"

_registry: list[Proc] = []
_lock = threading.Lock()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


class Proc:
    """A spawned process: its own process group, a hard timeout, captured output."""

    def __init__(
        self, args: list[str], timeout: float, env: Optional[dict], cwd, capture: bool, text_input
    ):
        full_env = dict(os.environ if env is None else env)
        full_env[TAG_ENV] = TAG
        full_env.setdefault("PYTHONUNBUFFERED", "1")
        pipe = subprocess.PIPE if capture else subprocess.DEVNULL
        self.args = args
        self.popen = subprocess.Popen(
            args,
            stdout=pipe,
            stderr=pipe,
            stdin=subprocess.PIPE if text_input is not None else subprocess.DEVNULL,
            env=full_env,
            cwd=cwd or ROOT,
            text=True,
            bufsize=1,
            start_new_session=True,
        )
        self.pid = self.popen.pid
        self.pgid = self.pid
        self.started = time.monotonic()
        self._stdout: list[str] = []
        self._stderr: list[str] = []
        self._changed = threading.Condition()
        self._readers = []
        if capture:
            for stream, sink in (
                (self.popen.stdout, self._stdout),
                (self.popen.stderr, self._stderr),
            ):
                reader = threading.Thread(target=self._read, args=(stream, sink), daemon=True)
                reader.start()
                self._readers.append(reader)
        if text_input is not None:
            self.popen.stdin.write(text_input)
            self.popen.stdin.close()
        self.timed_out = False
        self._timer = threading.Timer(timeout, self._expire)
        self._timer.daemon = True
        self._timer.start()

    def _read(self, stream, sink: list[str]) -> None:
        for line in stream:
            with self._changed:
                sink.append(line)
                self._changed.notify_all()
        with self._changed:
            self._changed.notify_all()

    def _expire(self) -> None:
        if self.popen.poll() is None:
            self.timed_out = True
            self.signal(signal.SIGKILL)

    # ---- control ----------------------------------------------------------------------------

    def signal(self, sig: int) -> None:
        """Send `sig` to the whole process group."""
        try:
            os.killpg(self.pgid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def signal_leader(self, sig: int) -> None:
        """Send `sig` to the process itself only (e.g. SIGTERM to `swarm up`, as a user would)."""
        try:
            os.kill(self.pid, sig)
        except ProcessLookupError:
            pass

    def terminate(self) -> None:
        self.signal(signal.SIGTERM)

    def kill(self) -> None:
        self.signal(signal.SIGKILL)

    def stop(self, grace: float) -> int:
        """SIGTERM to the group, then the exit status. A process still running after `grace` s
        is caught in the act: what every process of its group is doing (`hang_report`) goes
        to the test's output and into the AssertionError raised, after the group is killed."""
        self.terminate()
        try:
            return self.wait(grace)
        except subprocess.TimeoutExpired:
            report = hang_report(group_members(self.pgid))
            print(report, flush=True)
            self.kill()
            raise AssertionError(
                f"{self.args[:4]} ignored SIGTERM for {grace:g} s; "
                f"stderr: {self.stderr[-1500:]}\n{report}"
            ) from None

    def wait(self, timeout: float) -> int:
        """The exit status; raises subprocess.TimeoutExpired if still running after `timeout`."""
        code = self.popen.wait(timeout=timeout)
        for reader in self._readers:
            reader.join(timeout=2.0)
        self._timer.cancel()
        return code

    @property
    def returncode(self) -> Optional[int]:
        return self.popen.poll()

    # ---- output -----------------------------------------------------------------------------

    @property
    def stdout(self) -> str:
        with self._changed:
            return "".join(self._stdout)

    @property
    def stderr(self) -> str:
        with self._changed:
            return "".join(self._stderr)

    def wait_for_line(
        self, match: Callable[[str], bool], timeout: float, stream: str = "stdout"
    ) -> str:
        """The first line of `stream` for which `match(line)` holds; TimeoutError otherwise."""
        sink = self._stdout if stream == "stdout" else self._stderr
        deadline = time.monotonic() + timeout
        seen = 0
        with self._changed:
            while True:
                for line in sink[seen:]:
                    if match(line):
                        return line
                seen = len(sink)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(
                        f"no matching line on {stream} of {self.args[:4]} within {timeout} s; "
                        f"stderr: {''.join(self._stderr)[-800:]}"
                    )
                if self.popen.poll() is not None and all(not r.is_alive() for r in self._readers):
                    raise TimeoutError(
                        f"{self.args[:4]} exited ({self.popen.returncode}) without a matching "
                        f"line; stderr: {''.join(self._stderr)[-800:]}"
                    )
                self._changed.wait(min(remaining, 0.1))


def thread_states(pid: int) -> str:
    """`name:state:wchan` of every thread of `pid`, from /proc: what a stuck process waits on."""
    parts = []
    try:
        tids = sorted(os.listdir(f"/proc/{pid}/task"), key=int)
    except OSError:
        return "gone"
    for tid in tids:
        base = f"/proc/{pid}/task/{tid}"
        try:
            with (
                open(f"{base}/comm") as comm,
                open(f"{base}/stat") as stat,
                open(f"{base}/wchan") as wchan,
            ):
                state = stat.read().rsplit(")", 1)[1].split()[0]
                parts.append(f"{comm.read().strip()}:{state}:{wchan.read().strip() or '-'}")
        except OSError:
            continue
    return " ".join(parts)


def group_members(pgid: int) -> list[int]:
    """Pids of the live processes of process group `pgid`."""
    members = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as stat:
                state, _ppid, group = stat.read().rsplit(")", 1)[1].split()[:3]
        except (OSError, ValueError):
            continue
        if int(group) == pgid and state != "Z":
            members.append(int(entry))
    return sorted(members)


def py_spy_dump(pid: int, timeout: float = 20.0) -> str:
    """Every thread's Python and native stack of `pid` (`py-spy dump --native`), or why not."""
    exe = shutil.which("py-spy")
    if exe is None:
        return "(py-spy is not installed)"
    try:
        out = subprocess.run(
            [exe, "dump", "--native", "--pid", str(pid)],
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return f"(py-spy dump took more than {timeout:g} s)"
    return (out.stdout + out.stderr).strip()


def hang_report(pids: list[int]) -> str:
    """For each of `pids`: its command line, thread states and py-spy dump."""
    parts = []
    for pid in pids:
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as handle:
                argv = handle.read().decode(errors="replace").replace("\0", " ").strip()
        except OSError:
            continue
        parts.append(f"--- pid {pid}: {argv}\nthreads: {thread_states(pid)}\n{py_spy_dump(pid)}")
    return "\n".join(parts) or "(none of them is alive any more)"


def spawn(
    args: list[str],
    *,
    timeout: float = 120.0,
    env: Optional[dict] = None,
    cwd=None,
    capture: bool = True,
    text_input: Optional[str] = None,
) -> Proc:
    """Start `args` in its own process group, killed (group) after `timeout` s at the latest."""
    proc = Proc(list(map(str, args)), timeout, env, cwd, capture, text_input)
    with _lock:
        _registry.append(proc)
    return proc


def swarm(*args, **kwargs) -> Proc:
    """`swarm ARGS...` as a spawned process."""
    return spawn([*SWARM, *map(str, args)], **kwargs)


@dataclass
class Result:
    returncode: int
    stdout: str
    stderr: str
    seconds: float


def run_swarm(*args, timeout: float = 120.0, **kwargs) -> Result:
    """Run `swarm ARGS...` to completion (killed after `timeout` s)."""
    proc = swarm(*args, timeout=timeout, **kwargs)
    code = proc.wait(timeout=timeout + 10)
    return Result(code, proc.stdout, proc.stderr, time.monotonic() - proc.started)


def wait_for(predicate: Callable[[], bool], timeout: float, interval: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


def wait_for_file(path, timeout: float, min_size: int = 1) -> bool:
    path = Path(path)
    return wait_for(lambda: path.exists() and path.stat().st_size >= min_size, timeout)


# ---- leftovers --------------------------------------------------------------------------------


def leftovers() -> list[int]:
    """Pids of live processes carrying this test session's tag (zombies excluded)."""
    needle = f"{TAG_ENV}={TAG}".encode()
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        pid = int(entry)
        try:
            with open(f"/proc/{pid}/environ", "rb") as handle:
                environ = handle.read()
            with open(f"/proc/{pid}/stat", "rb") as handle:
                state = handle.read().rsplit(b")", 1)[1].split()[0]
        except OSError:
            continue
        if needle in environ.split(b"\0") and state != b"Z":
            found.append(pid)
    return found


def kill_leftovers() -> list[int]:
    """Kill every registered process group and every tagged process; return the pids found alive."""
    alive = []
    with _lock:
        procs, _registry[:] = list(_registry), []
    for proc in procs:
        if proc.popen.poll() is None:
            alive.append(proc.pid)
        proc.kill()
    for pid in leftovers():
        alive.append(pid)
        try:
            group = os.getpgid(pid)
            if group != os.getpgrp():  # never our own group (pytest's)
                os.killpg(group, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    for proc in procs:
        try:
            proc.popen.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
        proc._timer.cancel()
    return sorted(set(alive))
