"""The peer-exchange sections of a formation config (docs/exchange.md).

    exchange: peer                 # sensed (default): the bridge measures relative positions
    localisation:                  # peer mode: each agent's own fix in the world frame
      seed: 5                      # optional; defaults to the config's `seed`
      noise: 0.02                  # white noise per axis per fix, m (GNSS-like)
      bias_sigma: 0.5              # per-agent wandering bias: stationary std dev per axis, m
      bias_tau: 60.0               # its correlation time, s (first-order Gauss-Markov)
      common_bias_sigma: 1.0       # a bias every agent shares (same satellites): cancels
      heading_bias_deg: 5.0        # each agent's fixed heading error, +-5 deg (sign per agent)
      heading_noise_deg: 0.0       # white heading noise per fix, std dev deg

With `exchange: sensed` nothing here applies and a run is exactly what it was before
peer mode existed.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Optional

from pydantic import AfterValidator, Field

from swarm.formation.faults_config import NonNegative
from swarm.formation.strict_model import Strict

Exchange = Literal["sensed", "peer"]
Carriage = Literal["simulated", "direct"]


def _positive(value: float) -> float:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError("must be a finite number > 0")
    return value


Positive = Annotated[float, AfterValidator(_positive)]


class LocalisationConfig(Strict):
    """What each agent's own localisation gets wrong (peer mode; docs/exchange.md)."""

    seed: Optional[int] = Field(
        default=None, description="the errors' randomness; defaults to the config's seed"
    )
    noise: NonNegative = Field(
        default=0.0, description="white position noise per axis per fix, std dev (length units)"
    )
    bias_sigma: NonNegative = Field(
        default=0.0,
        description="each agent's own slowly wandering position bias: stationary std dev per "
        "axis of a first-order Gauss-Markov process (length units)",
    )
    bias_tau: Positive = Field(
        default=60.0, description="correlation time of the wandering bias, s of plant time"
    )
    common_bias_sigma: NonNegative = Field(
        default=0.0,
        description="a constant bias every agent shares, std dev per axis, drawn once; it "
        "cancels in every difference of two positions",
    )
    heading_bias_deg: NonNegative = Field(
        default=0.0,
        description="each agent's constant heading error: this many degrees, its sign drawn "
        "per agent",
    )
    heading_noise_deg: NonNegative = Field(
        default=0.0, description="white heading noise per fix, std dev in degrees"
    )

    @property
    def exact(self) -> bool:
        return not (
            self.noise
            or self.bias_sigma
            or self.common_bias_sigma
            or self.heading_bias_deg
            or self.heading_noise_deg
        )


class ChannelConfig(Strict):
    """What the shared radio between agents does to their broadcasts (peer mode).

    Delivery falls with distance as the log-normal shadowing model has it (Rappaport,
    *Wireless Communications*, 2nd ed., sec. 4.9): the received power's margin over the
    receiver's threshold at distance d is `10 n log10(range / d)` dB plus a normal
    shadowing term of `shadowing_db`, so P(delivered | d) = Q(10 n log10(d / range) /
    shadowing_db): one half at `range`, falling faster with a larger exponent `n` or a
    smaller shadowing (a hard cut at `range` with shadowing 0). Contention is slotted
    ALOHA (Roberts, 1975): the m senders a receiver hears in one control tick each pick
    one of `slots` sub-slots, and a message survives with (1 - 1/slots)^(m - 1).
    """

    seed: Optional[int] = Field(
        default=None, description="the radio's randomness; defaults to the config's seed"
    )
    range: Optional[Positive] = Field(
        default=None,
        description="distance at which half the broadcasts arrive (length units); null: no "
        "path loss",
    )
    exponent: Positive = Field(
        default=2.0, description="path-loss exponent n (2 in free space, 2.7-4 in clutter)"
    )
    shadowing_db: NonNegative = Field(
        default=4.0, description="std dev of the log-normal shadowing, dB (0: a hard cut)"
    )
    budget_hz: Optional[Positive] = Field(
        default=None,
        description="each agent's transmit budget, broadcasts per second (at least rate_hz); "
        "a broadcast over it is not sent; null: none",
    )
    slots: Optional[Annotated[int, Field(ge=1, le=1_000_000)]] = Field(
        default=None,
        description="contention: sub-slots per control tick that the senders a receiver "
        "hears (within `range`, if set) share; null: no contention",
    )

    def delivery(self, distance: float) -> float:
        """P(a broadcast reaches a receiver at `distance`) by path loss alone."""
        if self.range is None or distance <= 0.0:
            return 1.0
        if self.shadowing_db == 0.0:
            return 1.0 if distance <= self.range else 0.0
        margin = 10.0 * self.exponent * math.log10(distance / self.range) / self.shadowing_db
        return 0.5 * math.erfc(margin / math.sqrt(2.0))

    def survives_contention(self, heard: int) -> float:
        if self.slots is None or heard <= 1:
            return 1.0
        return (1.0 - 1.0 / self.slots) ** (heard - 1)


def exchange_errors(config) -> list[str]:
    """Checks across sections for peer mode (one `place: problem` line each)."""
    lines = []
    peer = config.exchange == "peer"
    if not peer:
        if config.localisation is not None:
            lines.append("localisation: only peer mode localises agents; set exchange: peer")
        if any(rule.direction == "peer" for rule in config.faults.links):
            lines.append("faults.links: a direction: peer rule needs exchange: peer")
        if any(outage.kind == "link" for outage in config.faults.outages):
            lines.append("faults.outages: a kind: link outage cuts a peer link; set exchange: peer")
        if config.channel is not None:
            lines.append("channel: the radio is between agents, in peer mode; set exchange: peer")
        if config.peer_carriage != "simulated":
            lines.append("peer_carriage: only peer mode carries broadcasts; set exchange: peer")
        return lines
    if config.peer_carriage == "direct":  # nothing of ours between the agents
        if config.channel is not None:
            lines.append(
                "channel: the radio model sits in the simulated channel; with peer_carriage: "
                "direct the real network is the channel"
            )
        if any(rule.direction == "peer" for rule in config.faults.links):
            lines.append(
                "faults.links: direction: peer rules act in the simulated channel; with "
                "peer_carriage: direct faults come from the real network"
            )
        if any(outage.kind == "link" for outage in config.faults.outages):
            lines.append(
                "faults.outages: kind: link outages act in the simulated channel; with "
                "peer_carriage: direct faults come from the real network"
            )
    channel = config.channel
    if channel is not None and channel.budget_hz is not None and channel.budget_hz < config.rate_hz:
        lines.append(
            f"channel.budget_hz: {channel.budget_hz:g} is below rate_hz ({config.rate_hz:g}): "
            "an agent could not broadcast every tick"
        )
    if config.sensing is not None:
        lines.append(
            "sensing: models the relative-position sensor, which peer mode does not have; "
            "use localisation: for the agents' own fixes"
        )
    return lines
