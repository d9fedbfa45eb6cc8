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

from swarm.formation.faults_config import (
    DIRECTIONS,
    DelayModel,
    Direction,
    FaultsConfig,
    LinkFaults,
)
from swarm.formation.stream_draws import rows

# Plant times are sums of float steps; a message due at 0.15000000000000002 is due at 0.15.
TIME_EPS = 1e-9


def fault_seed(faults: FaultsConfig, seed: int) -> int:
    """The seed of every link's stream: `faults.seed`, else the run's seed."""
    return faults.seed if faults.seed is not None else seed


def link_rng(seed: int, agent: int, direction: Direction) -> np.random.Generator:
    stream = np.random.SeedSequence([seed & 0xFFFFFFFF, agent, DIRECTIONS.index(direction)])
    return np.random.default_rng(stream)


WINDOW_STREAM = 0x3E7E  # a scenario's fault window: its own stream per link, apart


def window_rng(seed: int, agent: int, direction: Direction, index: int) -> np.random.Generator:
    """The stream of link (agent, direction) while scenario event `index`'s fault window is
    on: the link's own stream pauses, so moving the window moves no other draw."""
    stream = np.random.SeedSequence(
        [seed & 0xFFFFFFFF, agent, DIRECTIONS.index(direction), WINDOW_STREAM, index]
    )
    return np.random.default_rng(stream)


def window_faults(faults: FaultsConfig, rule, agent: int, direction: Direction) -> LinkFaults:
    """A link's faults while a fault window's rule is on: the rule after the config's own."""
    return faults.model_copy(update={"links": [*faults.links, rule]}).link(agent, direction)


def fault_windows(config) -> list:
    """(index, rule, start, end) of each `fault` event in the config's scenario."""
    return [
        (k, e.link, e.at, e.end)
        for k, e in enumerate(getattr(config, "scenario", None) or [])
        if e.kind == "fault"
    ]


PEER_STREAM = 0x9EE2  # keeps the peer links' streams apart from the bridge links'


def peer_link_rng(seed: int, sender: int, receiver: int) -> np.random.Generator:
    """The stream of the peer link sender -> receiver (peer mode, docs/exchange.md)."""
    stream = np.random.SeedSequence([seed & 0xFFFFFFFF, sender, receiver, PEER_STREAM])
    return np.random.default_rng(stream)


RADIO_STREAM = 0x4AD10  # the radio's draws (`channel:`), apart from the link faults'


def radio_rng(seed: int, sender: int, receiver: int) -> np.random.Generator:
    """The radio's stream of the peer link sender -> receiver: two uniforms per message
    (path loss, contention), drawn whatever the message's fate."""
    stream = np.random.SeedSequence([seed & 0xFFFFFFFF, sender, receiver, RADIO_STREAM])
    return np.random.default_rng(stream)


def is_trivial(faults: LinkFaults) -> bool:
    """A link that does nothing to its messages (and so draws nothing). An i.i.d. loss of
    p = 0 (a sweep's `--drop 0` cells) loses nothing whatever it draws, and each link has
    a stream of its own, so that no other link's draws move either."""
    loss = faults.loss
    return (
        (faults.delay is None or faults.delay.is_zero)
        and (loss is None or (loss.kind == "iid" and loss.p == 0.0))
        and not faults.duplicate
    )


class Fate(NamedTuple):
    lost: bool
    cause: Optional[str]  # why it was lost: "iid", "burst", "good_state"
    delay_s: float  # of the message, plant seconds (0 without a delay model)
    duplicate: bool
    duplicate_delay_s: float  # of its duplicate, drawn whether or not there is one


class Fates(NamedTuple):
    """The fates of a link's next messages, as arrays (the twin's form of `Fate`)."""

    lost: np.ndarray
    delay_s: np.ndarray
    duplicate: np.ndarray
    duplicate_delay_s: np.ndarray


# Columns of a draw, in the order they are taken from the stream.
U_STATE, U_LOSS, U_DUP, U_JITTER, U_JITTER_DUP, Z_JITTER, Z_JITTER_DUP = range(7)


@dataclass
class LinkStream:
    """One link's stream and its Gilbert-Elliott state (`rng` None: draws are given to
    `fates_of`, as the twin gives a stream shared by runs of the same seed)."""

    faults: LinkFaults
    rng: Optional[np.random.Generator]
    bad: bool = False

    def draw(self) -> list[float]:
        """The next message's draw: five uniforms, then two standard normals."""
        return self.rng.random(5).tolist() + self.rng.standard_normal(2).tolist()

    def next_fate(self) -> Fate:
        """The next message's fate (the bridge, one message at a time)."""
        u = self.draw()
        faults = self.faults
        lost, cause = False, None
        if faults.loss is not None:
            lost, cause = self._loss(u[U_STATE], u[U_LOSS])
        duplicate = bool(faults.duplicate) and u[U_DUP] < faults.duplicate
        return Fate(
            lost,
            cause,
            _delay_s(faults.delay, u[U_JITTER], u[Z_JITTER], max),
            duplicate,
            _delay_s(faults.delay, u[U_JITTER_DUP], u[Z_JITTER_DUP], max),
        )

    def next_fates(self, count: int) -> Fates:
        """The fates of the next `count` messages at once (the twin): the same draws in the
        same order, the same arithmetic on arrays."""
        return self.fates_of(next_draws(self.rng, count))

    def fates_of(self, draws: np.ndarray) -> Fates:
        """The fates of the messages whose draws are `draws` (count, 7), in order; the
        Gilbert-Elliott state moves on as `next_fate` moves it."""
        count = len(draws)
        faults = self.faults
        lost = np.zeros(count, dtype=bool)
        if faults.loss is not None and faults.loss.kind == "iid":
            lost = draws[:, U_LOSS] < faults.loss.p
        elif faults.loss is not None:
            states, losses = draws[:, U_STATE].tolist(), draws[:, U_LOSS].tolist()
            lost = np.array([self._loss(a, b)[0] for a, b in zip(states, losses)], dtype=bool)
        duplicate = np.zeros(count, dtype=bool)
        if faults.duplicate:
            duplicate = draws[:, U_DUP] < faults.duplicate
        delay = _delay_s(faults.delay, draws[:, U_JITTER], draws[:, Z_JITTER], np.maximum)
        again = _delay_s(faults.delay, draws[:, U_JITTER_DUP], draws[:, Z_JITTER_DUP], np.maximum)
        return Fates(lost, np.broadcast_to(delay, count), duplicate, np.broadcast_to(again, count))

    def _loss(self, u_state: float, u_loss: float) -> tuple[bool, str]:
        loss = self.faults.loss
        if loss.kind == "iid":
            return u_loss < loss.p, "iid"
        # Gilbert-Elliott: lose by the current state, then step the chain.
        bad = self.bad
        lost = u_loss < (loss.bad_loss if bad else loss.good_loss)
        self.bad = (u_state >= loss.r) if bad else (u_state < loss.p)
        return lost, "burst" if bad else "good_state"


def next_draws(rng: np.random.Generator, count: int) -> np.ndarray:
    """(count, 7): the next `count` messages' draws from `rng`, as `LinkStream.draw`
    takes them one at a time."""
    draws = rows(rng, count, 5, 2)  # the raw words at once, read as numpy reads them
    if draws is None:  # not numpy's PCG64: each message's draw as `draw` takes it
        draws = np.empty((count, 7))
        for m in range(count):
            rng.random(out=draws[m, :5])
            rng.standard_normal(out=draws[m, 5:])
    return draws


def _delay_s(delay: Optional[DelayModel], u_jitter, z_jitter, clip):
    """A message's delay in plant seconds from its draws (floats, or arrays with np.maximum)."""
    if delay is None or delay.is_zero:
        return 0.0
    if delay.jitter == "normal":
        ms = delay.ms + delay.jitter_ms * z_jitter
    else:
        ms = delay.ms + delay.jitter_ms * (2.0 * u_jitter - 1.0)
    return clip(0.0, ms) / 1000.0


def link_stream(faults: FaultsConfig, seed: int, agent: int, direction: Direction) -> LinkStream:
    """The stream of link (agent, direction) of a run whose seed is `seed`."""
    return LinkStream(
        faults.link(agent, direction), link_rng(fault_seed(faults, seed), agent, direction)
    )
