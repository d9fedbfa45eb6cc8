"""Key expressions of one run: everything lives under `swarm/<run>/`, so two runs on
one network never mix (docs/design.md, "Contracts").

    keys = Keys("paper-fig1-3fa2c1")
    keys.sense(3)    -> "swarm/paper-fig1-3fa2c1/agent/3/sense"   bridge -> agent
    keys.cmd(3)      -> ".../agent/3/cmd"                          agent -> bridge
    keys.status(3)   -> ".../agent/3/status"                       agent -> any, ~1 Hz
    keys.clock       -> ".../clock"                                bridge -> agents (lockstep)
    keys.state       -> ".../state"                                bridge -> any (ground truth)
    keys.alive(3)    -> ".../alive/3"   (liveliness; the bridge's token is alive/bridge)
"""

from __future__ import annotations

import re
from dataclasses import dataclass

RUN_ID = re.compile(r"[A-Za-z0-9_.-]{1,100}")
BRIDGE = "bridge"


def check_run_id(run: str) -> str:
    """The run id itself, or ValueError: it becomes one chunk of every key expression."""
    if not isinstance(run, str) or not RUN_ID.fullmatch(run):
        raise ValueError(
            f"run id {run!r} must be 1-100 characters of letters, digits, '_', '-' or '.'"
        )
    return run


def run_id_from_name(name: str) -> str:
    """A valid run id made from a config name ("paper fig/1" -> "paper-fig-1")."""
    cleaned = re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-")[:100]
    return cleaned or "run"


@dataclass(frozen=True)
class Keys:
    run: str

    def __post_init__(self) -> None:
        check_run_id(self.run)

    @property
    def prefix(self) -> str:
        return f"swarm/{self.run}"

    def sense(self, agent: int) -> str:
        return f"{self.prefix}/agent/{agent}/sense"

    def cmd(self, agent: int) -> str:
        return f"{self.prefix}/agent/{agent}/cmd"

    def status(self, agent: int) -> str:
        return f"{self.prefix}/agent/{agent}/status"

    @property
    def clock(self) -> str:
        return f"{self.prefix}/clock"

    @property
    def state(self) -> str:
        return f"{self.prefix}/state"

    def alive(self, who: int | str) -> str:
        return f"{self.prefix}/alive/{who}"

    @property
    def every_cmd(self) -> str:
        return f"{self.prefix}/agent/*/cmd"

    @property
    def every_status(self) -> str:
        return f"{self.prefix}/agent/*/status"

    @property
    def every_alive(self) -> str:
        return f"{self.prefix}/alive/*"

    def agent_of(self, key: str) -> int | None:
        """The agent id in `.../agent/<id>/...` or `.../alive/<id>`; None if there is none."""
        key = str(key)
        if not key.startswith(self.prefix + "/"):
            return None
        parts = key[len(self.prefix) + 1:].split("/")
        if len(parts) >= 2 and parts[0] in ("agent", "alive") and parts[1].isdigit():
            value = int(parts[1])
            return value if value >= 1 else None
        return None
