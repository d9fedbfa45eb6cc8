"""The messages of a warm pool (docs/sweeps.md; keys: `runtime.keys.PoolKeys`).

Each is one UTF-8 JSON object with `"v": 1`:

- run request (`run`): everything a fresh `swarm up` would get from its command line,
  `{"v", "run", "config", "lockstep", "duration", "until_converged", "tolerance",
  "seed", "record", "finish_grace"}`; `config` is the formation config as JSON, fault
  flags already applied, exactly as the bridge of a fresh run would hold it;
- end (`end`, from the bridge member once its plant has stopped) and reset (`reset`,
  from the controller when it gives up on a run): `{"v", "run"}`; a reset with
  `"run": null` resets whatever runs;
- done (`done/<member>`): `{"v", "run", "member", "verdict", "error"}`, one of the two set
  (the agents' members report `"verdict": null, "error": null` when all went well).

A malformed message raises `PoolMessageError` (one line); members count and skip it.
"""

from __future__ import annotations

import json
import math
import queue
from dataclasses import asdict, dataclass
from typing import Callable, Iterator, Optional

from swarm.runtime.errors import SwarmRuntimeError
from swarm.runtime.keys import check_run_id

VERSION = 1


class PoolMessageError(SwarmRuntimeError, ValueError):
    """A pool message that cannot be used; `str(error)` is one line."""


@dataclass(frozen=True)
class RunRequest:
    run: str
    config: dict
    lockstep: bool
    duration: float
    until_converged: bool = False
    tolerance: Optional[float] = None  # None: the bridge's default
    seed: Optional[int] = None  # None: the config's seed
    record: Optional[str] = None  # MCAP path, written by the bridge member
    finish_grace: float = 0.0  # wall s the bridge waits for the agents' final statuses


@dataclass(frozen=True)
class Done:
    run: Optional[str]
    member: str
    verdict: Optional[dict] = None
    error: Optional[str] = None


def _object(payload: bytes, what: str) -> dict:
    try:
        data = json.loads(payload)
    except (ValueError, UnicodeDecodeError):
        raise PoolMessageError(f"{what}: not JSON") from None
    if not isinstance(data, dict):
        raise PoolMessageError(f"{what}: not a JSON object")
    if data.get("v") != VERSION:
        raise PoolMessageError(f"{what}: version {data.get('v')!r}, expected {VERSION}")
    return data


def _run_id(data: dict, what: str, optional: bool = False) -> Optional[str]:
    run = data.get("run")
    if run is None and optional:
        return None
    try:
        return check_run_id(run)
    except ValueError as error:
        raise PoolMessageError(f"{what}: {error}") from None


def encode_request(request: RunRequest) -> bytes:
    return json.dumps({"v": VERSION, **asdict(request)}).encode()


def decode_request(payload: bytes) -> RunRequest:
    data = _object(payload, "run request")
    run = _run_id(data, "run request")
    what = f"run request {run}"
    if not isinstance(data.get("config"), dict):
        raise PoolMessageError(f"{what}: config must be a JSON object")
    for name in ("lockstep", "until_converged"):
        if not isinstance(data.get(name, False), bool):
            raise PoolMessageError(f"{what}: {name} must be true or false")
    numbers = {
        "duration": data.get("duration"),
        "finish_grace": data.get("finish_grace", 0.0),
        "tolerance": data.get("tolerance"),
    }
    for name, value in numbers.items():
        if value is None and name == "tolerance":
            continue
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
            or value < 0
            or (name != "finish_grace" and value == 0)
        ):
            raise PoolMessageError(f"{what}: {name} must be a positive number")
    seed = data.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise PoolMessageError(f"{what}: seed must be an integer")
    record = data.get("record")
    if record is not None and not isinstance(record, str):
        raise PoolMessageError(f"{what}: record must be a path")
    tolerance = numbers["tolerance"]
    return RunRequest(
        run=run,
        config=data["config"],
        lockstep=data.get("lockstep", False),
        duration=float(numbers["duration"]),
        until_converged=data.get("until_converged", False),
        tolerance=None if tolerance is None else float(tolerance),
        seed=seed,
        record=record,
        finish_grace=float(numbers["finish_grace"]),
    )


def encode_run_id(run: Optional[str]) -> bytes:
    """An end or a reset."""
    return json.dumps({"v": VERSION, "run": run}).encode()


def decode_run_id(payload: bytes, what: str = "end") -> Optional[str]:
    return _run_id(_object(payload, what), what, optional=True)


def encode_done(done: Done) -> bytes:
    return json.dumps({"v": VERSION, **asdict(done)}).encode()


def decode_done(payload: bytes) -> Done:
    data = _object(payload, "done")
    run = _run_id(data, "done", optional=True)
    member = data.get("member")
    if not isinstance(member, str):
        raise PoolMessageError("done: member must be a name")
    verdict, error = data.get("verdict"), data.get("error")
    if verdict is not None and not isinstance(verdict, dict):
        raise PoolMessageError("done: verdict must be a JSON object")
    if error is not None and not isinstance(error, str):
        raise PoolMessageError("done: error must be text")
    return Done(run=run, member=member, verdict=verdict, error=error)


WAKE = None  # put in an inbox by whoever sets its `stop` (a signal handler may: no lock)
# How often a member waiting for its next run looks at `stop` by itself. A stop signal
# taken by a thread other than the main one (Python runs the handler on the main thread,
# once that wakes) puts no WAKE until then: at 0.2 s, a warm pool's end came up to 0.2 s
# late now and then, and the sweep with it (benchmarks/README.md, "A sweep's end and a
# warm pool's start").
POLL_S = 0.02


def requests(inbox, stop, on_bad: Callable[[PoolMessageError], None]) -> Iterator[RunRequest]:
    """The run requests arriving in `inbox` (a queue.SimpleQueue of payloads) until `stop`
    is set; a bad one is handed to `on_bad` and skipped, so a stranger's message never
    ends a member. Put `WAKE` in the inbox after setting `stop` to end at once."""
    while not stop.is_set():
        try:
            payload = inbox.get(timeout=POLL_S)
        except queue.Empty:
            continue
        if payload is WAKE or stop.is_set():
            continue
        try:
            yield decode_request(payload)
        except PoolMessageError as error:
            on_bad(error)


def failure_text(error: Exception) -> str:
    """One line for a run that failed on a pool member (a config's problems joined by `;`)."""
    from swarm.formation.errors import ConfigError

    if isinstance(error, ConfigError):
        return "; ".join(error.lines)
    return f"{type(error).__name__}: {error}"
