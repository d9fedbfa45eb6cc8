"""The formation config's schema: one YAML file a user writes, validated by pydantic.

Field names are a contract (docs/config.md). Every model forbids
unknown keys so that a typo is an error, not a silently ignored setting.
Graph-level checks (Henneberg order, adjacency, ids) live in `formation.graph`;
`parse_config` runs both and raises one `ConfigError` listing every problem. Reading the
file and wording pydantic's errors are `formation/config_loading.py`'s. How the processes
reach each other (`transport:`) is not the formation's: the run's schema adds it
(`runtime/run_config.py`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional, TypeVar

from pydantic import Field, ValidationError, field_validator, model_validator

from swarm.formation.bodies_config import BodyConfig, ObstacleConfig, body_errors
from swarm.formation.config_loading import read_document, validation_lines
from swarm.formation.errors import ConfigError
from swarm.formation.exchange_config import (
    Carriage,
    ChannelConfig,
    Exchange,
    LocalisationConfig,
    exchange_errors,
)
from swarm.formation.faults_config import FaultsConfig, fault_agent_errors
from swarm.formation.graph import graph_errors
from swarm.formation.leader import LeaderConfig, leader_errors
from swarm.formation.realism_config import (
    DisturbanceConfig,
    PlantConfig,
    SensingConfig,
    realism_errors,
)
from swarm.formation.scenario import ScenarioEvent, scenario_errors
from swarm.formation.strict_model import Strict

# The law's terms grow as d^3 and the wire carries no coordinate past 1e9 m
# (runtime/messages.py): an edge longer than MAX_D, or a place farther out than
# MAX_COORDINATE, is not a formation anyone can run (and overflowed into tracebacks).
MAX_D = 1e6
MAX_COORDINATE = 1e9
Finite = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_COORDINATE, le=MAX_COORDINATE)]
Point = tuple[Finite, Finite]


class InitialConfig(Strict):
    """Initial positions: explicit per agent, or uniform in a seeded random box.

    With neither given, the box is the target's bounding box grown by `d` on
    every side.
    """

    positions: Optional[dict[int, Point]] = Field(
        default=None, description="explicit start: map of agent id to `[x, y]`"
    )
    box: Optional[tuple[Finite, Finite, Finite, Finite]] = Field(
        default=None,
        description="`[x_min, y_min, x_max, y_max]` for uniformly random starts",
    )
    seed: int = Field(
        default=0, description="seed of the random starts (`swarm simulate --seed` overrides it)"
    )

    @model_validator(mode="after")
    def _one_kind(self) -> InitialConfig:
        if self.positions is not None and self.box is not None:
            raise ValueError("give either positions or box, not both")
        if self.box is not None:
            x0, y0, x1, y1 = self.box
            if not (x1 > x0 and y1 > y0):
                raise ValueError("box must be [x_min, y_min, x_max, y_max] with max > min")
        return self


class FormationConfig(Strict):
    """A formation: its graph and target shape, the law's gains, the runtime's settings."""

    name: str = Field(
        min_length=1, description="a non-empty label, used in outputs, run ids and file names"
    )
    d: float = Field(
        gt=0,
        le=MAX_D,
        allow_inf_nan=False,
        description="desired edge length, at most 1e6. With no `target`, every triangle is equilateral "
        "with side `d`; with a `target`, `d` only sets the scale of tolerances and of the "
        "default initial box",
    )
    K: float = Field(
        gt=0,
        allow_inf_nan=False,
        description="signed-area gain (the paper uses 20; Theorem 2 needs K > 2√3 − 2 to "
        "rule out the stable wrong equilibrium, K > 3/2 for a unique one; `swarm certify` "
        "checks any shape)",
    )
    kappa: float = Field(
        default=1.0,
        gt=0,
        allow_inf_nan=False,
        description="gradient gain κ; scales every velocity, does not move equilibria",
    )
    v_max: Optional[float] = Field(
        default=None,
        gt=0,
        allow_inf_nan=False,
        description="speed limit per agent; null means none. Saturation keeps the "
        "direction, so the equilibria stay",
    )
    triangles: list[tuple[int, int, int]] = Field(
        min_length=1,
        description="the Henneberg sequence, a list of `[i, j, k]`. The first is the root: "
        "`i` leads (never moves), `j` keeps distance to `i`, `k` closes the triangle. In "
        "every later entry `k` is new and `i`, `j` are placed and adjacent. Each "
        "triangle's desired signed area is positive: counter-clockwise as written",
    )
    extra_edges: list[tuple[int, int]] = Field(
        default_factory=list,
        description="edges of the graph the control does not use, such as the paper's "
        "`(8, 9)`; they are measured (edge errors, cliques) but no agent steers by them",
    )
    target: Optional[dict[int, Point]] = Field(
        default=None,
        description="map of agent id to `[x, y]`. When given, each edge's length and each "
        "triangle's signed area come from it, so any triangulated shape works",
    )
    initial: InitialConfig = Field(
        default_factory=InitialConfig, description="where the agents start"
    )
    law: str = Field(
        default="hierarchical",
        min_length=1,
        description="the control law by name: `hierarchical` (the paper's), `distance_only`, "
        "or a law registered in the `swarm.laws` entry point group ([laws.md](laws.md))",
    )

    # Runtime settings, used by the networked processes.
    rate_hz: float = Field(
        default=50.0, gt=0, le=10_000, description="agent control rate (networked runtime)"
    )
    plant_hz: float = Field(
        default=200.0,
        ge=1,
        le=100_000,
        description="the bridge's integration rate, at least 1 Hz (a run ends on the first "
        "plant step at or after its duration)",
    )
    cmd_timeout: float = Field(
        default=0.5,
        gt=0,
        allow_inf_nan=False,
        description="seconds without a command before the bridge zeroes an agent's velocity",
    )
    stale_after: float = Field(
        default=0.2,
        gt=0,
        allow_inf_nan=False,
        description="seconds after which an agent treats its measurement as stale",
    )
    seed: int = Field(default=0, description="seeds frame rotations and fault injection")
    faults: FaultsConfig = Field(
        default_factory=FaultsConfig,
        description="fault injection on the links between bridge and agents "
        "([faults.md](faults.md))",
    )

    # Deployment realism ([realism.md](realism.md)); absent: the ideal world.
    sensing: Optional[SensingConfig] = Field(
        default=None,
        description="the agents' relative-position sensor: noise, bias, quantisation, "
        "outliers, range limit, rate ([realism.md](realism.md)); null: exact and unlimited",
    )
    plant: PlantConfig = Field(
        default_factory=PlantConfig,
        description="the robots' dynamics: single_integrator (the paper's), first_order, "
        "double_integrator or unicycle ([realism.md](realism.md))",
    )
    disturbance: Optional[DisturbanceConfig] = Field(
        default=None,
        description="a drift field and per-agent random walks added to every velocity "
        "([realism.md](realism.md)); null: none",
    )

    # Bodies and obstacles ([missions.md](missions.md#bodies)); absent: agents are points.
    body: Optional[BodyConfig] = Field(
        default=None,
        description="every agent a disc: `radius`, per-agent `radii`, a safety `margin`; the "
        "verdict gains separations and collisions ([missions.md](missions.md#bodies)); "
        "null: points",
    )
    leader: Optional[LeaderConfig] = Field(
        default=None,
        description="a trajectory for the root agent: `waypoints` (`to`, `speed`), a constant "
        "`velocity` or a `circle`, from plant time `start` ([missions.md](missions.md#a-leader-"
        "that-moves)); null: the leader stays",
    )
    scenario: list[ScenarioEvent] = Field(
        default_factory=list,
        description="timed events in plant time, each `{kind, at, duration, ...}`: `gust`, "
        "`fault` (a `link` rule), `sensor` (an `agent`'s `parents` blind), `waypoint`, and the "
        "process events `kill`, `stop`, `restart`, `add` ([missions.md](missions.md#scenario))",
    )
    obstacles: list[ObstacleConfig] = Field(
        default_factory=list,
        description="static obstacles, each `disc: {centre, radius}` or `polygon: [[x, y], "
        "...]`; counted in the verdict as the bodies are",
    )
    # Agents that talk to each other ([exchange.md](exchange.md)); sensed: as before.
    exchange: Exchange = Field(
        default="sensed",
        description="`sensed`: the bridge measures each agent's relative positions; `peer`: "
        "it gives each agent only its own localisation, and the agents broadcast their "
        "estimates to their children ([exchange.md](exchange.md))",
    )
    peer_carriage: Carriage = Field(
        default="simulated",
        description="peer mode: how broadcasts travel. `simulated`: through the bridge's "
        "channel (faults, radio; deterministic in lockstep); `direct`: each agent subscribes "
        "to its parents' own broadcasts over zenoh, faults only from the real network",
    )
    localisation: Optional[LocalisationConfig] = Field(
        default=None,
        description="peer mode: the errors of each agent's own fix (GNSS-like noise, a "
        "wandering bias, a heading error) ([exchange.md](exchange.md)); null: exact",
    )
    channel: Optional[ChannelConfig] = Field(
        default=None,
        description="peer mode: the radio between agents, path loss with distance, a transmit "
        "budget, contention ([exchange.md](exchange.md)); null: none",
    )

    @property
    def agent_ids(self) -> list[int]:
        """1..n, n the largest id in `triangles` (validation checks that none is missing)."""
        return list(range(1, max(max(triangle) for triangle in self.triangles) + 1))

    @field_validator("faults", mode="before")
    @classmethod
    def _no_faults_is_empty(cls, value):
        return {} if value is None else value

    @field_validator("plant", mode="before")
    @classmethod
    def _no_plant_is_default(cls, value):
        return {} if value is None else value


Config = TypeVar("Config", bound=FormationConfig)


def parse_config(
    data: object,
    source: str = "config",
    *,
    check_law: bool = True,
    model: type[Config] = FormationConfig,
) -> Config:
    """Validate a parsed YAML/JSON document; raise ConfigError with every problem.

    `check_law=False` skips resolving `law:` (reading a recording needs no law, and the
    law of a user's recording may not be installed where it is read). `model` is the
    schema: `FormationConfig`, or one built on it."""
    from swarm.formation.laws import law_errors

    if not isinstance(data, dict):
        raise ConfigError([f"{source}: expected a mapping of config fields"])
    try:
        config = model.model_validate(data)
    except ValidationError as error:
        raise ConfigError(validation_lines(error, model)) from None
    problems = graph_errors(config)
    if not problems:
        problems = fault_agent_errors(config.faults, set(config.agent_ids))
        problems += realism_errors(config) + scenario_errors(config)
        if config.body is not None or config.leader is not None or config.scenario:
            from swarm.formation.graph import Formation

            formation = Formation(config)
            problems += body_errors(config, formation) + leader_errors(config, formation)
        problems += exchange_errors(config)
    if check_law:
        problems += law_errors(config.law)
    if problems:
        raise ConfigError(problems)
    return config


def load_config(path: str | Path, *, model: type[Config] = FormationConfig) -> Config:
    """Read and validate a YAML config file."""
    return parse_config(read_document(path), source=str(path), model=model)


def with_overrides(config: Config, **changes) -> Config:
    """A copy with some fields changed, validated again (e.g. --K on the CLI); of the same
    schema as `config`."""
    data = config.model_dump()
    data.update({key: value for key, value in changes.items() if value is not None})
    return parse_config(data, model=type(config))
