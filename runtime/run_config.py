"""The run's config: a formation config plus how its processes reach each other.

The file a user writes is one document (docs/config.md). The formation's part
(`formation/config.py`) is all the pure core reads; the `transport:` section only matters
to processes that open zenoh sessions (`runtime/session.py`), so it is declared here and
`RunConfig` adds it. Every `swarm` verb, the bridge and the agents load a `RunConfig`
(`load_config` below); it is a `FormationConfig`, so it goes wherever one is taken.

Importing this module does not import zenoh.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Optional

from pydantic import Field

from swarm.formation import config as formation_config
from swarm.formation.config import FormationConfig
from swarm.formation.strict_model import Strict


class TransportConfig(Strict):
    """How processes reach each other over zenoh.

    Defaults work on one machine with no set-up: the bridge listens on a free
    loopback port chosen at start, agents connect to it in client mode, and
    multicast scouting and zenoh's shared memory stay off.
    """

    mode: Literal["peer", "client"] = Field(
        default="client", description="zenoh mode of the processes"
    )
    listen: list[str] = Field(
        default_factory=list,
        description="zenoh endpoints the bridge listens on (default: a free loopback port)",
    )
    connect: list[str] = Field(
        default_factory=list, description="zenoh endpoints to connect to, such as a router"
    )
    config_file: Optional[str] = Field(
        default=None, description="a zenoh JSON5 config file applied before these settings"
    )
    lowlatency: bool = Field(
        default=False,
        description="zenoh's low-latency unicast transport (no batching, no QoS lanes)",
    )


class RunConfig(FormationConfig):
    """A formation: its graph and target shape, the law's gains, the runtime's settings."""

    transport: TransportConfig = Field(
        default_factory=TransportConfig, description="how the processes reach each other"
    )


def parse_config(data: object, source: str = "config", *, check_law: bool = True) -> RunConfig:
    """`formation.config.parse_config` with the run's schema."""
    return formation_config.parse_config(data, source, check_law=check_law, model=RunConfig)


def load_config(path: str | Path) -> RunConfig:
    """Read and validate a config file as a run loads it."""
    return formation_config.load_config(path, model=RunConfig)
