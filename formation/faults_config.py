"""The `faults:` section of a formation config: what the bridge does to messages.

    faults:
      seed: 7                      # optional; defaults to the config's `seed`
      links:                       # later rules override earlier ones, field by field
        - agent: "*"               # an agent id or "*"
          direction: both          # sense (bridge -> agent), cmd (agent -> bridge), or both
          delay: {ms: 50, jitter_ms: 10, jitter: normal, reorder: false}
          loss: {kind: iid, p: 0.1}
          duplicate: 0.01
        - agent: 3
          direction: cmd
          loss: {kind: gilbert_elliott, p: 0.05, r: 0.25, loss_good: 0.0, loss_bad: 1.0}
      outages:
        - {agent: 4, kind: deaf, start: 1.0, end: 2.5}   # hears nothing (its sense is lost)
        - {agent: 2, kind: mute, start: 3.0, end: 3.5}   # says nothing (its cmd is lost)

Delays count in plant time (seconds of the simulated world), so they mean the
same thing in wall-clock and lockstep mode. A delay draw is `ms` plus jitter,
clipped at zero. With `reorder: false` a late message never overtakes an
earlier one on the same link; with `reorder: true` it may.

Gilbert-Elliott loss is a two-state Markov chain per link, stepped once per
message: in the good state a message is lost with `loss_good`, in the bad
state with `loss_bad`; `p` is P(good -> bad) and `r` is P(bad -> good), so a
bad spell lasts 1/r messages on average and the long-run share of bad-state
messages is p / (p + r).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Optional, Union

from pydantic import AfterValidator, Field, field_validator, model_validator

from swarm.formation.strict_model import Strict

Direction = Literal["sense", "cmd"]
DIRECTIONS: tuple[Direction, ...] = ("sense", "cmd")


def probability(value: float) -> float:
    """`value` if it is in [0, 1]; else ValueError."""
    if not (0.0 <= value <= 1.0):  # also rejects NaN
        raise ValueError("must be in [0, 1]")
    return value


def non_negative(value: float) -> float:
    """`value` if it is finite and >= 0; else ValueError."""
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError("must be a finite number >= 0")
    return value


Probability = Annotated[float, AfterValidator(probability)]
NonNegative = Annotated[float, AfterValidator(non_negative)]


def _agent_selector(value: object) -> object:
    if value == "*":
        return value
    if isinstance(value, int) and not isinstance(value, bool) and value >= 1:
        return value
    raise ValueError("must be an agent id (1, 2, ...) or '*'")


class DelayModel(Strict):
    """Per-message delay: `ms` plus jitter drawn from `jitter`, never negative."""

    ms: NonNegative = Field(default=0.0, description="base delay, ms of plant time")
    jitter_ms: NonNegative = Field(
        default=0.0,
        description="`normal`: standard deviation; `uniform`: half-width (at most `ms`). "
        "A draw below zero is clipped to zero",
    )
    jitter: Literal["normal", "uniform"] = Field(
        default="normal", description="the jitter's distribution"
    )
    reorder: bool = Field(
        default=False,
        description="`false`: a late message never overtakes an earlier one on its link; "
        "`true`: it may",
    )

    @model_validator(mode="after")
    def _uniform_stays_positive(self) -> DelayModel:
        if self.jitter == "uniform" and self.jitter_ms > self.ms:
            raise ValueError("uniform jitter_ms must not exceed ms (the delay would go negative)")
        return self

    @property
    def is_zero(self) -> bool:
        return self.ms == 0.0 and self.jitter_ms == 0.0


class LossModel(Strict):
    """i.i.d. loss with probability `p`, or Gilbert-Elliott bursts."""

    kind: Literal["iid", "gilbert_elliott"] = Field(
        default="iid",
        description="`iid`: each message lost independently; `gilbert_elliott`: a two-state "
        "chain per link, stepped per message (bursts last 1/r messages on average)",
    )
    p: Probability = Field(description="iid: loss probability; gilbert_elliott: P(good -> bad)")
    r: Optional[Probability] = Field(default=None, description="gilbert_elliott: P(bad -> good)")
    loss_good: Optional[Probability] = Field(
        default=None, description="gilbert_elliott: loss in the good state (0)"
    )
    loss_bad: Optional[Probability] = Field(
        default=None, description="gilbert_elliott: loss in the bad state (1)"
    )

    @model_validator(mode="after")
    def _fields_match_kind(self) -> LossModel:
        ge_fields = [
            name for name in ("r", "loss_good", "loss_bad") if getattr(self, name) is not None
        ]
        if self.kind == "iid" and ge_fields:
            raise ValueError(
                f"{ge_fields[0]} is a gilbert_elliott parameter; set kind: gilbert_elliott"
            )
        if self.kind == "gilbert_elliott" and self.r is None:
            raise ValueError("gilbert_elliott needs r, the P(bad -> good) per message")
        if self.kind == "gilbert_elliott" and self.r == 0.0 and self.p > 0.0:
            raise ValueError("r = 0 makes the bad state permanent; use an outage instead")
        return self

    @property
    def good_loss(self) -> float:
        return 0.0 if self.loss_good is None else self.loss_good

    @property
    def bad_loss(self) -> float:
        return 1.0 if self.loss_bad is None else self.loss_bad

    def mean_loss(self) -> float:
        """Long-run fraction of messages lost."""
        if self.kind == "iid":
            return self.p
        if self.p == 0.0:
            return self.good_loss
        share_bad = self.p / (self.p + self.r)
        return share_bad * self.bad_loss + (1.0 - share_bad) * self.good_loss


class LinkRule(Strict):
    """Faults on the links that match `agent` and `direction` (and `sender`, for `peer`)."""

    agent: Union[int, Literal["*"]] = Field(
        default="*", description="an agent id, or `*` for all (for `peer`: the receiver)"
    )
    direction: Literal["sense", "cmd", "both", "peer"] = Field(
        default="both",
        description="`sense` (bridge → agent; in peer mode its localisation), `cmd` (agent → "
        "bridge), both, or `peer` (the link from `sender` to `agent`, peer mode)",
    )
    sender: Union[int, Literal["*"]] = Field(
        default="*", description="`peer` rules: the sending agent's id, or `*` for all"
    )
    delay: Optional[DelayModel] = Field(default=None, description="per-message delay")
    loss: Optional[LossModel] = Field(default=None, description="message loss")
    duplicate: Optional[Probability] = Field(
        default=None, description="P(a message is delivered twice)"
    )

    @field_validator("agent", "sender", mode="before")
    @classmethod
    def _agent_id_or_star(cls, value: object) -> object:
        return _agent_selector(value)

    @model_validator(mode="after")
    def _sender_is_peer(self) -> LinkRule:
        if self.sender != "*" and self.direction != "peer":
            raise ValueError("sender names the sending end of a peer link; set direction: peer")
        return self

    def matches(self, agent: int, direction: Direction) -> bool:
        return (self.agent == "*" or self.agent == agent) and self.direction in ("both", direction)

    def matches_peer(self, sender: int, receiver: int) -> bool:
        return (
            self.direction == "peer"
            and (self.agent == "*" or self.agent == receiver)
            and (self.sender == "*" or self.sender == sender)
        )


class Outage(Strict):
    """Agent `agent` is deaf (its sense is lost) or mute (its cmd is lost) in [start, end);
    or, `kind: link` (peer mode), the peer link from `sender` to `agent` is cut."""

    agent: Union[int, Literal["*"]] = Field(
        description="an agent id, or `*` for all (`kind: link`: the receiving end)"
    )
    kind: Literal["deaf", "mute", "link"] = Field(
        description="`deaf`: its sense is lost; `mute`: its cmd is lost; `link` (peer mode): "
        "every broadcast on the peer link from `sender` to `agent` is lost"
    )
    sender: Union[int, Literal["*"]] = Field(
        default="*",
        description="`kind: link` only: the sending end of the cut peer link, an id or `*`",
    )
    start: NonNegative = Field(description="start, plant time in s")
    end: NonNegative = Field(description="end (excluded), plant time in s")

    @field_validator("agent", "sender", mode="before")
    @classmethod
    def _agent_id_or_star(cls, value: object) -> object:
        return _agent_selector(value)

    @model_validator(mode="after")
    def _ordered(self) -> Outage:
        if self.end <= self.start:
            raise ValueError("end must be after start")
        if self.sender != "*" and self.kind != "link":
            raise ValueError("sender names the sending end of a cut peer link; set kind: link")
        return self

    @property
    def direction(self) -> str:
        return {"deaf": "sense", "mute": "cmd", "link": "peer"}[self.kind]

    def cuts(self, sender: int, receiver: int, t: float) -> bool:
        """Whether this outage cuts the peer link sender -> receiver at plant time `t`."""
        return (
            self.kind == "link"
            and (self.agent == "*" or self.agent == receiver)
            and (self.sender == "*" or self.sender == sender)
            and self.start <= t < self.end
        )

    def covers(self, agent: int, direction: Direction, t: float) -> bool:
        return (
            (self.agent == "*" or self.agent == agent)
            and direction == self.direction
            and self.start <= t < self.end
        )


class FaultsConfig(Strict):
    """Faults per link (an agent and a direction) and outages; delays count in plant time."""

    seed: Optional[int] = Field(
        default=None, description="fault randomness; defaults to the config's seed"
    )
    links: list[LinkRule] = Field(
        default_factory=list,
        description="every matching rule applies in order; later ones override, field by field",
    )
    outages: list[Outage] = Field(
        default_factory=list, description="windows of plant time in which an agent is cut off"
    )

    @property
    def empty(self) -> bool:
        return not self.outages and all(
            (rule.delay is None or rule.delay.is_zero)
            and (rule.loss is None or rule.loss.mean_loss() == 0.0)
            and not rule.duplicate
            for rule in self.links
        )

    def link(self, agent: int, direction: Direction) -> LinkFaults:
        """The faults of one link: every matching rule applied in order, field by field."""
        delay, loss, duplicate = None, None, 0.0
        for rule in self.links:
            if not rule.matches(agent, direction):
                continue
            delay = rule.delay if rule.delay is not None else delay
            loss = rule.loss if rule.loss is not None else loss
            duplicate = rule.duplicate if rule.duplicate is not None else duplicate
        return LinkFaults(delay=delay, loss=loss, duplicate=duplicate)

    def peer_link(self, sender: int, receiver: int) -> LinkFaults:
        """The faults of the peer link sender -> receiver: the `direction: peer` rules."""
        delay, loss, duplicate = None, None, 0.0
        for rule in self.links:
            if not rule.matches_peer(sender, receiver):
                continue
            delay = rule.delay if rule.delay is not None else delay
            loss = rule.loss if rule.loss is not None else loss
            duplicate = rule.duplicate if rule.duplicate is not None else duplicate
        return LinkFaults(delay=delay, loss=loss, duplicate=duplicate)


class LinkFaults(Strict):
    delay: Optional[DelayModel] = None
    loss: Optional[LossModel] = None
    duplicate: float = 0.0


def fault_agent_errors(faults: FaultsConfig, ids: set[int]) -> list[str]:
    """Rules and outages that name an agent the formation does not have."""
    lines = []
    for section, items in (("links", faults.links), ("outages", faults.outages)):
        for index, item in enumerate(items):
            if item.agent != "*" and item.agent not in ids:
                lines.append(
                    f"faults.{section}[{index}].agent: no agent {item.agent} in this formation"
                )
            sender = getattr(item, "sender", "*")
            if sender != "*" and sender not in ids:
                lines.append(
                    f"faults.{section}[{index}].sender: no agent {sender} in this formation"
                )
    return lines
