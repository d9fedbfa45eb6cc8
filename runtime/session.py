"""The one place that turns a `TransportConfig` into a `zenoh.Config` and opens sessions.

Defaults (no set-up, one machine):
- the bridge is a zenoh peer listening on `tcp/127.0.0.1:0` (a free loopback port,
  chosen at start; `bound_endpoints` reads back which one from the admin space);
- agents are zenoh clients that connect to the bridge's endpoint, so every agent
  has exactly one link (no peer mesh);
- a `swarm router` is a zenoh router listening on `tcp/127.0.0.1:7447`;
- multicast scouting is off;
- zenoh's shared memory is off (its watchdogs' timers cost every process CPU at rest);
- opening a link (connect and handshake) gives up after 1 s and is retried.

Listening anywhere else must be asked for (`--listen` or `transport.listen`). A
zenoh JSON5 file (`transport.config_file`, else the `ZENOH_CONFIG` environment
variable) is the base: explicit endpoints override it, and our safe defaults only
fill what the file leaves unset, so TLS, access control or custom endpoints in the
file stay as written.

Every session must be closed explicitly (`session.close()` in a `finally`): a
process that leaves one open can hang at exit.
"""

from __future__ import annotations

import json
import os
import re
import signal
import threading
import time
from typing import Callable, Literal, Optional

import zenoh

from swarm.formation.errors import ConfigError
from swarm.runtime.errors import SwarmRuntimeError
from swarm.runtime.run_config import TransportConfig
from swarm.runtime.secure import ACCEPT_PENDING, ACCEPT_TIMEOUT_MS

LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"
ROUTER_LISTEN = "tcp/127.0.0.1:7447"  # zenoh's usual router port, loopback only
# zenoh's own is 10 s. A session's close waits for a connect attempt in flight to time out
# (eclipse-zenoh/zenoh#2675), so against an endpoint that accepts but never answers, an agent
# reconnecting to a vanished bridge would need that long to stop on SIGTERM.
OPEN_TIMEOUT_MS = 1000
Role = Literal["bridge", "agent", "viewer", "router"]
# zenoh's threads for a process whose only work is answering, on zenoh's receive thread,
# the messages of one link (a lone wall-clock agent, agent/loop.py): one receive worker,
# and the send and application tasks on that same thread. Every answer otherwise wakes
# a second receive worker and the send thread, which costs more CPU than the answer.
# A blocking put from the receive thread could then wait for a send task that can only
# run on that thread, so only processes whose puts there drop rather than block use it.
ONE_THREAD_RUNTIME = "(rx: (worker_threads: 1), tx: (handover: rx), app: (handover: rx))"


class TransportError(SwarmRuntimeError, RuntimeError):
    """A session could not be opened; `str(error)` is one line."""


def zenoh_error_text(error: BaseException) -> str:
    """zenoh's messages span lines and end with a Rust source location; keep one line."""
    text = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(error))
    inner = re.search(r'msg: "(.*?)", location', text)  # serde's Json5Err(Message { msg: ... })
    if inner:
        text = inner.group(1)
    return " ".join(text.split()) or type(error).__name__


def _base(transport: TransportConfig) -> tuple[zenoh.Config, Optional[str]]:
    path = transport.config_file or os.environ.get("ZENOH_CONFIG") or None
    if path is None:
        return zenoh.Config(), None
    if not os.path.isfile(path):
        raise ConfigError([f"transport.config_file: {path}: zenoh config file not found"])
    try:
        return zenoh.Config.from_file(path), path
    except zenoh.ZError as error:
        raise ConfigError([f"transport.config_file: {path}: {zenoh_error_text(error)}"]) from None


_DEFAULTS = zenoh.Config()


def _unset(config: zenoh.Config, key: str) -> bool:
    """True while `key` still holds zenoh's built-in default (the file did not set it)."""
    return json.loads(config.get_json(key)) == json.loads(_DEFAULTS.get_json(key))


def _insert(config: zenoh.Config, key: str, value, where: str) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as error:
        raise ConfigError([f"{where}: {zenoh_error_text(error)}"]) from None


def zenoh_config(
    transport: TransportConfig,
    role: Role,
    *,
    listen: Optional[list[str]] = None,
    connect: Optional[list[str]] = None,
) -> zenoh.Config:
    """The zenoh config of one process. `listen` / `connect` (from the command line)
    override the transport config's endpoints. Raises ConfigError (one line per problem)."""
    config, path = _base(transport)
    from_file = path is not None

    mode = {"bridge": "peer", "router": "router"}.get(role, transport.mode)
    if (
        role not in ("bridge", "router")
        and from_file
        and "mode" not in transport.model_fields_set
        and not _unset(config, "mode")
    ):
        # the file's mode, as every other setting the config leaves at its default: a
        # `swarm up --hosts-netns` host of peer carriage is a peer of the others (netns_hosts.py)
        mode = json.loads(config.get_json("mode"))
    _insert(config, "mode", mode, "transport.mode")

    listen = list(listen or transport.listen)
    connect = list(connect or transport.connect)
    if role in ("bridge", "router"):
        if listen:
            _insert(config, "listen/endpoints", listen, "listen")
        elif not from_file or _unset(config, "listen/endpoints"):
            _insert(
                config,
                "listen/endpoints",
                [ROUTER_LISTEN if role == "router" else LOOPBACK_ANY_PORT],
                "listen",
            )
        if connect:
            _insert(config, "connect/endpoints", connect, "connect")
        # Whoever listens sets how many handshakes may wait and for how long (zenoh's
        # defaults let 100 idle connections lock every newcomer out; runtime/secure.py).
        for key, value in (
            ("transport/unicast/accept_pending", ACCEPT_PENDING),
            ("transport/unicast/accept_timeout", ACCEPT_TIMEOUT_MS),
        ):
            if not from_file or _unset(config, key):
                _insert(config, key, value, key)
        # The admin space tells us which port `:0` became (read-only by default).
        if not from_file or _unset(config, "adminspace/enabled"):
            _insert(config, "adminspace/enabled", True, "adminspace")
    else:
        if connect:
            _insert(config, "connect/endpoints", connect, "connect")
        elif not from_file or _unset(config, "connect/endpoints"):
            who = "an agent" if role == "agent" else "a viewer"
            raise ConfigError(
                [
                    f"connect: {who} needs the bridge's endpoint: pass --connect ENDPOINT "
                    "(the bridge prints it when it starts) or set transport.connect"
                ]
            )
        if mode == "peer" and (not from_file or _unset(config, "listen/endpoints")):
            # zenoh peers listen on every interface by default; ours listen nowhere unless asked.
            _insert(config, "listen/endpoints", listen, "listen")
        # Once connected, come back quickly after the bridge restarts.
        if not from_file or _unset(config, "connect/retry"):
            _insert(
                config,
                "connect/retry",
                {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2},
                "connect/retry",
            )

    if not from_file or _unset(config, "scouting/multicast/enabled"):
        _insert(config, "scouting/multicast/enabled", False, "scouting")
    if not from_file or _unset(config, "transport/shared_memory/enabled"):
        # zenoh's shared memory (on by default) wakes every process's network thread about
        # 20 times a second for its watchdogs, 0.6-0.7 ms of CPU a second: a tenth of a lone
        # wall-clock agent's CPU at 50 Hz, in each of a hundred agents. Our messages are a
        # few hundred bytes over loopback TCP, which it would not carry anyway (it takes
        # payloads over 3 kB), so it is off unless a zenoh file turns it on.
        _insert(config, "transport/shared_memory/enabled", False, "shared_memory")
    if not from_file or _unset(config, "transport/unicast/open_timeout"):
        _insert(config, "transport/unicast/open_timeout", OPEN_TIMEOUT_MS, "open_timeout")
    if transport.lowlatency and (not from_file or _unset(config, "transport/unicast/lowlatency")):
        # No batching and no tx thread: the publishing thread writes the socket itself.
        _insert(config, "transport/unicast/lowlatency", True, "transport.lowlatency")
        _insert(config, "transport/unicast/qos/enabled", False, "transport.lowlatency")
    return config


def use_one_network_thread() -> None:
    """Run this process's zenoh on one network thread (`ONE_THREAD_RUNTIME`), unless
    `ZENOH_RUNTIME` says otherwise. zenoh reads it once, when this process opens its
    first session; after that this changes nothing."""
    os.environ.setdefault("ZENOH_RUNTIME", ONE_THREAD_RUNTIME)


def open_session(config: zenoh.Config) -> zenoh.Session:
    try:
        return _open(config)
    except zenoh.ZError as error:
        raise TransportError(zenoh_error_text(error)) from None


# The signals that stop our processes (runtime/signals.py), kept from zenoh's threads.
_STOP_SIGNALS = frozenset(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM") if hasattr(signal, name)
)


def _open(config: zenoh.Config) -> zenoh.Session:
    """`zenoh.open` with SIGINT and SIGTERM blocked in this thread meanwhile, so that the
    threads zenoh starts (its runtime, its links, zenoh-python's callback thread) inherit
    the mask and never take a stop signal meant for the process: the kernel then hands
    it to a thread of ours, the main thread as a rule, whose handler runs at once. Taken
    by a zenoh thread, it ran only once the main thread woke by itself: a warm pool's
    member, waiting 0.2 s at a time for its next run, ended up to 0.2 s late, and the
    sweep with it (benchmarks/README.md, "A sweep's end and a warm pool's start"). A
    signal that comes while the mask is up waits until `zenoh.open` returns, when it
    would have been handled anyway (Python runs handlers between bytecodes, not inside
    zenoh's call)."""
    if not _STOP_SIGNALS or not hasattr(signal, "pthread_sigmask"):
        return zenoh.open(config)
    kept = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        return zenoh.open(config)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, kept)


def open_with_retry(
    config: zenoh.Config,
    timeout: float,
    should_stop: Callable[[], bool] = lambda: False,
    retry_every: float = 0.1,
) -> Optional[zenoh.Session]:
    """Open a client session, retrying until `timeout` s (the bridge may start later).

    A stop request is noticed within 20 ms, even during an attempt: each runs on a
    helper thread, because against an endpoint that accepts the connection but never
    answers (a bridge shutting down), `zenoh.open` waits out the open timeout
    (`OPEN_TIMEOUT_MS`, or a zenoh file's). Returns None if stopped, raises
    TransportError when the time is up.
    """
    deadline = time.monotonic() + timeout
    while True:
        attempt = _OpenAttempt(config)
        try:
            while not attempt.done.wait(0.02):
                if should_stop():
                    attempt.abandon()
                    return None
        except BaseException:  # e.g. KeyboardInterrupt where no stop handler is installed
            attempt.abandon()
            raise
        if attempt.session is not None:
            return attempt.session
        if not isinstance(attempt.error, zenoh.ZError):
            raise attempt.error
        if time.monotonic() >= deadline:
            raise TransportError(
                f"{zenoh_error_text(attempt.error)} (gave up after {timeout:g} s)"
            ) from None
        end = time.monotonic() + retry_every
        while time.monotonic() < end:
            if should_stop():
                return None
            time.sleep(0.02)


class _OpenAttempt:
    """One `zenoh.open` on a daemon thread. If the caller gives up on it (`abandon`)
    and the session opens after all, the thread closes it."""

    def __init__(self, config: zenoh.Config):
        self.session: Optional[zenoh.Session] = None
        self.error: Optional[BaseException] = None
        self.done = threading.Event()
        self._lock = threading.Lock()
        self._abandoned = False
        threading.Thread(target=self._open, args=(config,), name="zenoh-open", daemon=True).start()

    def _open(self, config: zenoh.Config) -> None:
        try:
            session = _open(config)
        except BaseException as error:  # handed to the caller's thread
            self.error = error
        else:
            with self._lock:
                if self._abandoned:
                    session.close()
                else:
                    self.session = session
        finally:
            self.done.set()

    def abandon(self) -> None:
        with self._lock:
            self._abandoned = True
            session, self.session = self.session, None
        if session is not None:
            session.close()


def bound_endpoints(session: zenoh.Session, timeout: float = 2.0) -> list[str]:
    """The endpoints this (peer or router) session really listens on, ports resolved."""
    zid = str(session.zid())
    for kind in ("peer", "router"):
        for reply in session.get(f"@/{zid}/{kind}", timeout=timeout):
            if reply.ok is None:
                continue
            try:
                info = json.loads(reply.ok.payload.to_string())
            except (ValueError, UnicodeDecodeError):
                continue
            locators = [str(locator) for locator in info.get("locators", [])]
            if locators:
                return locators
    return []


def loopback_first(endpoints: list[str]) -> Optional[str]:
    """The endpoint a local process should connect to: loopback if there is one."""
    for endpoint in endpoints:
        if "127.0.0.1" in endpoint or "[::1]" in endpoint or "localhost" in endpoint:
            return endpoint
    return endpoints[0] if endpoints else None
