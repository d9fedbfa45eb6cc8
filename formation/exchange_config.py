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


def exchange_errors(config) -> list[str]:
    """Checks across sections for peer mode (one `place: problem` line each)."""
    lines = []
    peer = config.exchange == "peer"
    if not peer:
        if config.localisation is not None:
            lines.append("localisation: only peer mode localises agents; set exchange: peer")
        if any(rule.direction == "peer" for rule in config.faults.links):
            lines.append("faults.links: a direction: peer rule needs exchange: peer")
        return lines
    if config.sensing is not None:
        lines.append(
            "sensing: models the relative-position sensor, which peer mode does not have; "
            "use localisation: for the agents' own fixes"
        )
    return lines
