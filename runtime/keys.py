"""Key expressions of one run: everything lives under `swarm/<run>/`, so two runs on
one network never mix (docs/design.md, "Contracts").

    keys = Keys("paper-fig1-3fa2c1")
    keys.sense(3)    -> "swarm/paper-fig1-3fa2c1/agent/3/sense"   bridge -> agent
    keys.cmd(3)      -> ".../agent/3/cmd"                          agent -> bridge
    keys.status(3)   -> ".../agent/3/status"                       agent -> any, ~1 Hz
    keys.loc(3)      -> ".../agent/3/loc"                          peer mode: bridge -> agent
    keys.peer(3)     -> ".../agent/3/peer"                         peer mode: agent -> channel
    keys.heard(3)    -> ".../agent/3/heard"                        peer mode: channel -> agent
    keys.clock       -> ".../clock"                                bridge -> agents (lockstep)
    keys.state       -> ".../state"                                bridge -> any (ground truth)
    keys.alive(3)    -> ".../alive/3"   (liveliness; the bridge's token is alive/bridge)

A warm pool (docs/sweeps.md) runs many runs on the same processes; its own keys live
under `swarm/pool/<pool>/`, and each of its runs uses the `Keys` of a run id of its own:

    pool = PoolKeys("p3fa2c1")
    pool.run             -> "swarm/pool/p3fa2c1/run"          controller -> members
    pool.end             -> ".../end"                          bridge member -> members
    pool.reset           -> ".../reset"                        controller -> members
    pool.done("bridge")  -> ".../done/bridge"                  member -> controller
    pool.member("agent-3") -> ".../member/agent-3"   (liveliness: the member is listening)
"""

from __future__ import annotations

import re
from dataclasses import dataclass

RUN_ID = re.compile(r"[A-Za-z0-9_.-]{1,100}")
BRIDGE = "bridge"
MAX_AGENT_ID = 1_000_000  # as in runtime/messages.py (`AgentId`, `AgentKey`)
# An agent id as written in a key: ASCII digits, no leading zero, at most 7 of them. One
# spelling per id, so `agent/03` or `agent/\u0663` (another script's 3) is nobody, and a
# 5,001-digit chunk never reaches int() (which refuses past 4,300 digits).
AGENT_ID = re.compile(r"[1-9][0-9]{0,6}", re.ASCII)


def parse_agent_id(text: str) -> int | None:
    """The agent id `text` spells canonically, or None."""
    if len(text) > 7 or not AGENT_ID.fullmatch(text):
        return None
    value = int(text)
    return value if value <= MAX_AGENT_ID else None


def check_run_id(run: str) -> str:
    """The run id itself, or ValueError: it becomes one chunk of every key expression."""
    if not isinstance(run, str) or not RUN_ID.fullmatch(run):
        raise ValueError(
            f"run id {run!r} must be 1-100 characters of letters, digits, '_', '-' or '.'"
        )
    return run


def run_id_from_name(name: str, suffix: str = "") -> str:
    """A valid run id made from a config name ("paper fig/1" -> "paper-fig-1"), ending in
    `suffix` (letters, digits, '_', '-', '.'), shortened to fit the 100 characters."""
    cleaned = re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-")[: 100 - len(suffix)]
    return check_run_id((cleaned or "run") + suffix)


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

    def loc(self, agent: int) -> str:
        """Peer mode: the agent's own localisation, bridge -> agent."""
        return f"{self.prefix}/agent/{agent}/loc"

    def peer(self, agent: int) -> str:
        """Peer mode: the agent's broadcast of itself, agent -> its children (the channel)."""
        return f"{self.prefix}/agent/{agent}/peer"

    def heard(self, agent: int) -> str:
        """Peer mode, simulated channel: the broadcasts delivered to this agent."""
        return f"{self.prefix}/agent/{agent}/heard"

    @property
    def every_peer(self) -> str:
        return f"{self.prefix}/agent/*/peer"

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
        """The agent id in `.../agent/<id>/...` or `.../alive/<id>`, written canonically
        (`parse_agent_id`); None if there is none."""
        key = str(key)
        if not key.startswith(self.prefix + "/"):
            return None
        parts = key[len(self.prefix) + 1 :].split("/", 2)
        if len(parts) >= 2 and parts[0] in ("agent", "alive"):
            return parse_agent_id(parts[1])
        return None


POOL_PREFIX = "swarm/pool"
RUN_WORDS = ("agent", "alive", "clock", "state")  # what follows `swarm/<run>/`


@dataclass(frozen=True)
class PoolKeys:
    """The key expressions of one warm pool; its id follows the rule of run ids, less the
    words a run's keys have after `swarm/<run>/`: so no pool key, not even a wildcard one,
    intersects a key of a run, not even of a run named `pool`."""

    pool: str

    def __post_init__(self) -> None:
        check_run_id(self.pool)
        if self.pool in RUN_WORDS:
            raise ValueError(f"pool id {self.pool!r} is a word of a run's keys; take another")

    @property
    def prefix(self) -> str:
        return f"{POOL_PREFIX}/{self.pool}"

    @property
    def run(self) -> str:
        return f"{self.prefix}/run"

    @property
    def end(self) -> str:
        return f"{self.prefix}/end"

    @property
    def reset(self) -> str:
        return f"{self.prefix}/reset"

    def done(self, member: str) -> str:
        return f"{self.prefix}/done/{member}"

    @property
    def every_done(self) -> str:
        return f"{self.prefix}/done/*"

    def member(self, member: str) -> str:
        return f"{self.prefix}/member/{member}"

    @property
    def every_member(self) -> str:
        return f"{self.prefix}/member/*"

    def member_of(self, key: str) -> str | None:
        """The member name at the end of a `done/<m>` or `member/<m>` key; None otherwise."""
        key = str(key)
        for kind in ("done", "member"):
            head = f"{self.prefix}/{kind}/"
            if key.startswith(head) and "/" not in key[len(head) :]:
                return key[len(head) :] or None
        return None
