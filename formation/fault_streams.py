"""The random streams of fault injection and the order in which they are used.

One owner for both users: the bridge's `sim_bridge.faults.FaultInjector` (one
message at a time) and the offline twin `formation.twin` (every message of a run).

Each link (agent, direction) has its own stream, seeded from (seed, agent,
direction), so what happens on one link does not depend on how messages of other
links interleave with it. A message on a link that has faults (and is not lost to an
outage, which draws nothing) takes exactly one `Draw` from its stream, whatever
happens to it: five uniforms, then two standard normals.

`LinkStream.next_fate()` turns the next draw into the message's `Fate`: lost or
not, its delay, and whether (and with which delay) a duplicate follows. Where the
message is then scheduled (the no-overtaking rule, `reorder: false`) depends on the
link's earlier deliveries and stays with the caller.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Optional

import numpy as np

from formation.faults_config import DIRECTIONS, Direction, FaultsConfig, LinkFaults

# Plant times are sums of float steps; a message due at 0.15000000000000002 is due at 0.15.
TIME_EPS = 1e-9


def fault_seed(faults: FaultsConfig, seed: int) -> int:
    """The seed of every link's stream: `faults.seed`, else the run's seed."""
    return faults.seed if faults.seed is not None else seed


def link_rng(seed: int, agent: int, direction: Direction) -> np.random.Generator:
    stream = np.random.SeedSequence([seed & 0xFFFFFFFF, agent, DIRECTIONS.index(direction)])
    return np.random.default_rng(stream)


def is_trivial(faults: LinkFaults) -> bool:
    """A link that does nothing to its messages (and so draws nothing)."""
    return (faults.delay is None or faults.delay.is_zero) and faults.loss is None and not faults.duplicate


class Fate(NamedTuple):
    lost: bool
    cause: Optional[str]  # why it was lost: "iid", "burst", "good_state"
    delay_s: float  # of the message, plant seconds (0 without a delay model)
    duplicate: bool
    duplicate_delay_s: float  # of its duplicate, drawn whether or not there is one


@dataclass
class LinkStream:
    """One link's stream and its Gilbert-Elliott state."""

    faults: LinkFaults
    rng: np.random.Generator
    bad: bool = False

    def next_fate(self) -> Fate:
        rng = self.rng
        u_state, u_loss, u_dup, u_jitter, u_jitter_dup = rng.random(5).tolist()
        z_jitter, z_jitter_dup = rng.standard_normal(2).tolist()
        faults = self.faults
        lost, cause = False, None
        if faults.loss is not None:
            lost, cause = self._loss(u_state, u_loss)
        duplicate = bool(faults.duplicate) and u_dup < faults.duplicate
        return Fate(lost, cause, self._delay_s(u_jitter, z_jitter), duplicate,
                    self._delay_s(u_jitter_dup, z_jitter_dup))

    def _loss(self, u_state: float, u_loss: float) -> tuple[bool, str]:
        loss = self.faults.loss
        if loss.kind == "iid":
            return u_loss < loss.p, "iid"
        # Gilbert-Elliott: lose by the current state, then step the chain.
        bad = self.bad
        lost = u_loss < (loss.bad_loss if bad else loss.good_loss)
        self.bad = (u_state >= loss.r) if bad else (u_state < loss.p)
        return lost, "burst" if bad else "good_state"

    def _delay_s(self, u_jitter: float, z_jitter: float) -> float:
        delay = self.faults.delay
        if delay is None or delay.is_zero:
            return 0.0
        if delay.jitter == "normal":
            ms = delay.ms + delay.jitter_ms * z_jitter
        else:
            ms = delay.ms + delay.jitter_ms * (2.0 * u_jitter - 1.0)
        return max(0.0, ms) / 1000.0


def link_stream(faults: FaultsConfig, seed: int, agent: int, direction: Direction) -> LinkStream:
    """The stream of link (agent, direction) of a run whose seed is `seed`."""
    return LinkStream(faults.link(agent, direction), link_rng(fault_seed(faults, seed), agent, direction))
