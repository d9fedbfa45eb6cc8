"""Peer exchange, the pure part: localisation errors, the agent's geometry, the channel.

In peer mode (`exchange: peer`, docs/exchange.md) the bridge gives each agent only its own
localisation (world position and heading); every agent broadcasts its estimate, and each
child turns its parents' broadcasts into the relative positions its law needs, in its own
frame as its heading estimate gives it. One owner for every user:

- `Localiser`: each agent's fix with the errors of `localisation:`, one seeded stream;
- `relative_in_frame`: a parent's position relative to the agent, in its estimated frame,
  with the same floating-point operations as the bridge's sensor (`sim_bridge.sensors`);
- `NeighbourTable`: what a receiver keeps of each parent's broadcasts (newest seq, its own
  staleness per neighbour), the rule of `agent.peer` and the twin alike;
- `PeerChannel`: the simulated channel between agents, every directed link (sender ->
  receiver) with the fault models of `faults:` (`direction: peer` rules) drawing from its
  own stream (`formation.fault_streams.peer_link_rng`), in plant time.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from swarm.formation.fault_streams import (
    TIME_EPS,
    LinkStream,
    is_trivial,
    peer_link_rng,
    radio_rng,
)

BUDGET_BURST = 2.0  # broadcasts an agent may send back to back within its transmit budget
LOCALISATION_STREAM = 0x10CA15  # keeps the localisation errors' stream apart from others
STALE_TOLERANCE = 1e-9  # agent.core.STALE_TOLERANCE (tests/test_exchange.py checks it)


def peer_links(formation) -> list[tuple[int, int]]:
    """Every directed link a run uses: (parent, child), in (sender, receiver) order."""
    return sorted((parent, a) for a in formation.ids for parent in formation.roles[a].parents)


def children_of(formation) -> dict[int, tuple[int, ...]]:
    out: dict[int, list[int]] = {a: [] for a in formation.ids}
    for sender, receiver in peer_links(formation):
        out[sender].append(receiver)
    return {a: tuple(kids) for a, kids in out.items()}


# ---- localisation ----------------------------------------------------------------------------


class Localiser:
    """Each agent's fix at a control tick: true position and frame angle plus the errors.

    Errors (docs/exchange.md): white position noise per fix; a per-agent bias that wanders
    as a first-order Gauss-Markov process (b <- a b + sigma sqrt(1 - a^2) w, a =
    exp(-dt / tau), started from its stationary law), the usual model of a GNSS receiver's
    slowly varying error; a bias every agent shares, drawn once; a constant heading error
    of +-heading_bias_deg per agent (sign drawn once) and white heading noise. Every fix
    draws the same numbers whatever is enabled, so one error's stream never depends on
    another's setting.
    """

    def __init__(self, config, n: int, seed: int, dt: float):
        self.config = config
        self.n = n
        self.exact = config is None or config.exact
        if self.exact:
            return
        own = seed if config.seed is None else config.seed
        self.rng = np.random.default_rng(
            np.random.SeedSequence([own & 0xFFFFFFFF, LOCALISATION_STREAM])
        )
        rng = self.rng
        self.bias = config.bias_sigma * rng.standard_normal((n, 2))
        self.common = config.common_bias_sigma * rng.standard_normal(2)
        signs = np.where(rng.random(n) < 0.5, -1.0, 1.0)
        self.heading_bias = np.deg2rad(config.heading_bias_deg) * signs
        self.a = math.exp(-dt / config.bias_tau)
        self.walk = config.bias_sigma * math.sqrt(1.0 - self.a * self.a)

    def fix(self, p: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(positions (n, 2), headings (n,)) as the agents' localisation reports them."""
        if self.exact:
            return p, angles
        config, rng = self.config, self.rng
        white = rng.standard_normal((self.n, 2))
        heading_white = rng.standard_normal(self.n)
        step = rng.standard_normal((self.n, 2))
        self.bias = self.a * self.bias + self.walk * step
        position = p + self.common + self.bias + config.noise * white
        heading = angles + self.heading_bias + np.deg2rad(config.heading_noise_deg) * heading_white
        return position, heading


# ---- the receiver's geometry -----------------------------------------------------------------


def relative_in_frame(
    x: float, y: float, heading: float, px: float, py: float
) -> tuple[float, float]:
    """Parent at (px, py) relative to an agent at (x, y), in the agent's frame at `heading`
    (world -> agent is a rotation by -heading): the operations of `Sensors.measure`."""
    dx, dy = px - x, py - y
    c, s = math.cos(heading), math.sin(heading)
    return c * dx + s * dy, -s * dx + c * dy


@dataclass(slots=True)
class Heard:
    seq: int
    t: float  # localisation time of the estimate
    x: float
    y: float


@dataclass
class NeighbourTable:
    """What a receiver holds of each parent: the broadcast with the newest seq, unless the
    held one went stale (then any, as a sender that restarted counts from 0 again)."""

    parents: tuple[int, ...]
    stale_after: float
    held: dict[int, Heard] = field(default_factory=dict)
    accepted: int = 0
    ignored_old: int = 0
    ignored_foreign: int = 0  # from agents that are not this agent's parents

    def offer(self, sender: int, heard: Heard, now: float) -> bool:
        if sender not in self.parents:
            self.ignored_foreign += 1
            return False
        old = self.held.get(sender)
        if old is not None and heard.seq <= old.seq and not self.stale(old, now):
            self.ignored_old += 1
            return False
        self.held[sender] = heard
        self.accepted += 1
        return True

    def stale(self, heard: Optional[Heard], now: float) -> bool:
        if heard is None:
            return True
        age = now - heard.t
        return age < -STALE_TOLERANCE or age > self.stale_after + STALE_TOLERANCE

    def fresh(self, now: float) -> Optional[list[Heard]]:
        """Every parent's held broadcast, in `parents` order, if each is fresh; else None."""
        out = []
        for parent in self.parents:
            heard = self.held.get(parent)
            if self.stale(heard, now):
                return None
            out.append(heard)
        return out


# ---- the channel between agents ----------------------------------------------------------------


@dataclass(slots=True)
class PeerDelivery:
    sender: int
    receiver: int
    msg: Any
    seq: int
    sent_at: float
    deliver_at: float
    tag: Optional[str]  # None on time, "delay", "duplicate"


@dataclass
class LinkStats:
    sent: int = 0
    delivered: int = 0  # deliveries scheduled and handed on, duplicates included
    dropped: int = 0
    age_sum: float = 0.0
    distance: Optional[float] = None  # at the last send, true positions

    def summary(self) -> dict:
        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "dropped": self.dropped,
            "delivery_ratio": None if not self.sent else self.delivered / self.sent,
            "mean_age": None if not self.delivered else self.age_sum / self.delivered,
            "distance": self.distance,
        }


class PeerChannel:
    """The simulated radio between agents: per directed link, the fault models of the
    config's `direction: peer` rules, each link on its own stream, delivery in plant time.

    The same rules as `sim_bridge.faults.FaultInjector` (one draw per message on a link
    with faults; `reorder: false` keeps a link's order; a duplicate has its own delay);
    faults are recorded as `{"t", "kind", "agent": receiver, "from": sender,
    "direction": "peer", "seq", ...}`.
    """

    def __init__(self, config, formation, seed: int):
        faults = config.faults
        fseed = faults.seed if faults.seed is not None else seed
        self.links = peer_links(formation)
        self.children = children_of(formation)
        self._faults = {link: faults.peer_link(*link) for link in self.links}
        self._streams = {
            link: LinkStream(lf, peer_link_rng(fseed, *link))
            for link, lf in self._faults.items()
            if not is_trivial(lf)
        }
        self._last = {link: -math.inf for link in self.links}
        self.stats = {link: LinkStats() for link in self.links}
        self._queue: list[tuple[float, int, PeerDelivery]] = []
        # deliveries due at once, in submission order, sent while the queue was empty: each
        # is due no later than anything queued after it, so `due` hands them on first, in
        # the order the heap would (a link without faults costs no heap push and pop)
        self._now: list[PeerDelivery] = []
        self._order = itertools.count()
        self.radio = getattr(config, "channel", None)
        rseed = seed if self.radio is None or self.radio.seed is None else self.radio.seed
        self._radio_streams = (
            {} if self.radio is None else {link: radio_rng(rseed, *link) for link in self.links}
        )
        self._tokens: dict[int, tuple[float, float]] = {}
        # `kind: link` outages: each cuts the peer links it names in [start, end); drawn
        # from no stream, so what a cut loses leaves every link's draws where they were
        self._cuts = [o for o in faults.outages if o.kind == "link"]
        self._cut_phase = [0] * len(self._cuts)  # announced on /faults: 0 none, 1 start, 2 end
        self.records: list[dict] = []
        self.dropped: list[tuple[int, int, Any, float]] = []  # sender, receiver, msg, sent at

    def submit(self, sender: int, msg: Any, seq: int, now: float, positions=None) -> None:
        """One broadcast of `sender` sent at `now` (a slot of its own)."""
        self.submit_slot(now, [(sender, msg, seq)], positions)

    def submit_slot(self, now: float, broadcasts: list, positions=None) -> None:
        """The broadcasts `(sender, msg, seq)` sent together at `now` (one control tick's,
        in sender order), onto each sender's links to its children. `positions`: the true
        positions, (n, 2) as lists, for distances (and the radio, which needs them)."""
        radio = self.radio
        heard = None
        if radio is not None and radio.slots is not None and positions is not None:
            heard = self._heard_counts([b[0] for b in broadcasts], positions)
        for sender, msg, seq in broadcasts:
            within_budget = self._spend(sender, now)
            for receiver in self.children.get(sender, ()):
                link = (sender, receiver)
                stats = self.stats[link]
                stats.sent += 1
                distance = None
                if positions is not None:
                    dx = positions[receiver - 1][0] - positions[sender - 1][0]
                    dy = positions[receiver - 1][1] - positions[sender - 1][1]
                    distance = stats.distance = math.hypot(dx, dy)
                cause = None
                if radio is not None:
                    u_range, u_contention = self._radio_streams[link].random(2).tolist()
                if self._cuts and any(o.cuts(sender, receiver, now) for o in self._cuts):
                    cause = "outage"  # after the radio's draws, before the faults' (none)
                elif radio is not None:
                    if not within_budget:
                        cause = "budget"
                    elif distance is not None and u_range >= radio.delivery(distance):
                        cause = "range"
                    elif heard is not None and u_contention >= radio.survives_contention(
                        heard[receiver]
                    ):
                        cause = "contention"
                if cause is not None:
                    self._lose(link, msg, seq, now, cause)
                    continue
                stream = self._streams.get(link)
                if stream is None:
                    self._schedule(link, msg, seq, now, now, None)
                    continue
                fate = stream.next_fate()
                if fate.lost:
                    self._lose(link, msg, seq, now, fate.cause)
                    continue
                self._delayed(link, msg, seq, now, fate.delay_s, None)
                if fate.duplicate:
                    copy = self._delayed(link, msg, seq, now, fate.duplicate_delay_s, "duplicate")
                    self._note(now, "duplicate", link, seq, delay=copy.deliver_at - now)

    def _lose(self, link, msg, seq, now, cause) -> None:
        self.stats[link].dropped += 1
        self._note(now, "drop", link, seq, cause=cause)
        self.dropped.append((link[0], link[1], msg, now))

    def _spend(self, sender: int, now: float) -> bool:
        """Whether `sender`'s transmit budget allows a broadcast at `now` (a token bucket
        of `BUDGET_BURST` broadcasts, refilled at `budget_hz`)."""
        radio = self.radio
        if radio is None or radio.budget_hz is None:
            return True
        tokens, last = self._tokens.get(sender, (BUDGET_BURST, now))
        tokens = min(BUDGET_BURST, tokens + (now - last) * radio.budget_hz)
        if tokens >= 1.0 - 1e-9:
            self._tokens[sender] = (tokens - 1.0, now)
            return True
        self._tokens[sender] = (tokens, now)
        return False

    def _heard_counts(self, senders: list[int], positions) -> dict[int, int]:
        """Per receiver of a link: how many of this slot's senders it hears (all of them, or
        those within `range`), itself excluded."""
        receivers = sorted({r for s in senders for r in self.children.get(s, ())})
        if not receivers:
            return {}
        p = np.asarray(positions, dtype=float)
        src = p[np.asarray(senders) - 1]
        dst = p[np.asarray(receivers) - 1]
        d = np.hypot(dst[:, None, 0] - src[None, :, 0], dst[:, None, 1] - src[None, :, 1])
        hears = np.ones(d.shape, dtype=bool)
        if self.radio.range is not None:
            hears = d <= self.radio.range
        hears &= np.asarray(receivers)[:, None] != np.asarray(senders)[None, :]
        return dict(zip(receivers, hears.sum(axis=1).tolist()))

    def _delayed(self, link, msg, seq, now, seconds, tag) -> PeerDelivery:
        delay = self._faults[link].delay
        deliver_at = now + seconds
        if delay is not None and not delay.reorder:
            deliver_at = max(deliver_at, self._last[link])
        if deliver_at > now and tag is None:
            self._note(now, "delay", link, seq, delay=deliver_at - now)
            tag = "delay"
        return self._schedule(link, msg, seq, now, deliver_at, tag)

    def _schedule(self, link, msg, seq, now, deliver_at, tag) -> PeerDelivery:
        self._last[link] = max(self._last[link], deliver_at)
        delivery = PeerDelivery(link[0], link[1], msg, seq, now, deliver_at, tag)
        if deliver_at == now and not self._queue:
            self._now.append(delivery)
        else:
            heapq.heappush(self._queue, (deliver_at, next(self._order), delivery))
        return delivery

    def _note(self, t, kind, link, seq, **extra) -> None:
        record = {
            "t": t,
            "kind": kind,
            "agent": link[1],
            "from": link[0],
            "direction": "peer",
            "seq": seq,
        }
        record.update(extra)
        self.records.append(record)

    def _announce_cuts(self, now: float) -> None:
        """The start and end of each `kind: link` outage on /faults, once, per link it cuts."""
        for index, outage in enumerate(self._cuts):
            phase = self._cut_phase[index]
            if phase == 2:
                continue
            links = [
                (s, r)
                for s, r in self.links
                if (outage.sender == "*" or outage.sender == s)
                and (outage.agent == "*" or outage.agent == r)
            ]
            for name, at, before in (("start", outage.start, 0), ("end", outage.end, 1)):
                if phase == before and now + TIME_EPS >= at:
                    for link in links:
                        self._note(at, "outage", link, None, outage="link", phase=name)
                    phase = self._cut_phase[index] = before + 1

    def due(self, now: float) -> list[PeerDelivery]:
        """Every delivery whose time has come, in delivery order (ties: submission order)."""
        if self._cuts:
            self._announce_cuts(now)
        ready = []
        immediate = self._now
        if immediate:
            due = len(immediate)
            while due and immediate[due - 1].deliver_at > now + TIME_EPS:
                due -= 1
            ready, self._now = immediate[:due], immediate[due:]
            stats = self.stats
            for delivery in ready:
                link = stats[(delivery.sender, delivery.receiver)]
                link.delivered += 1
                link.age_sum += now - delivery.sent_at
            if self._now:
                return ready  # what is queued falls due after these
        queue = self._queue
        while queue and queue[0][0] <= now + TIME_EPS:
            delivery = heapq.heappop(queue)[2]
            stats = self.stats[(delivery.sender, delivery.receiver)]
            stats.delivered += 1
            stats.age_sum += now - delivery.sent_at
            ready.append(delivery)
        return ready

    def take_faults(self) -> list[dict]:
        records, self.records = self.records, []
        return records

    def take_dropped(self) -> list[tuple[int, int, Any, float]]:
        dropped, self.dropped = self.dropped, []
        return dropped

    def summary(self) -> dict:
        """Per link "sender->receiver": sent, delivered, dropped, ratio, mean age, distance."""
        return {f"{s}->{r}": self.stats[(s, r)].summary() for s, r in self.links}
