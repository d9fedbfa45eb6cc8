"""The formation config: one YAML file a user writes, validated by pydantic.

Field names are a contract (docs/config.md). Every model forbids
unknown keys so that a typo is an error, not a silently ignored setting.
Graph-level checks (Henneberg order, adjacency, ids) live in `formation.graph`;
`load_config` runs both and raises one `ConfigError` listing every problem.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from formation.errors import ConfigError
from formation.faults_config import FaultsConfig, error_line, fault_agent_errors

Finite = Annotated[float, Field(allow_inf_nan=False)]
Point = tuple[Finite, Finite]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class InitialConfig(Strict):
    """Initial positions: explicit per agent, or uniform in a seeded random box.

    With neither given, the box is the target's bounding box grown by `d` on
    every side.
    """

    positions: Optional[dict[int, Point]] = None
    box: Optional[tuple[Finite, Finite, Finite, Finite]] = Field(
        default=None, description="x_min, y_min, x_max, y_max"
    )
    seed: int = 0

    @model_validator(mode="after")
    def _one_kind(self) -> "InitialConfig":
        if self.positions is not None and self.box is not None:
            raise ValueError("give either positions or box, not both")
        if self.box is not None:
            x0, y0, x1, y1 = self.box
            if not (x1 > x0 and y1 > y0):
                raise ValueError("box must be [x_min, y_min, x_max, y_max] with max > min")
        return self


class TransportConfig(Strict):
    """How processes reach each other over zenoh.

    Defaults work on one machine with no set-up: the bridge listens on a free
    loopback port chosen at start, agents connect to it in client mode, and
    multicast scouting stays off.
    """

    mode: Literal["peer", "client"] = "client"
    listen: list[str] = Field(default_factory=list)
    connect: list[str] = Field(default_factory=list)
    config_file: Optional[str] = Field(
        default=None, description="a zenoh JSON5 config file applied before these settings"
    )
    lowlatency: bool = Field(
        default=False,
        description="zenoh's low-latency unicast transport (no batching, no QoS lanes)",
    )


class FormationConfig(Strict):
    name: str = Field(min_length=1)
    d: float = Field(gt=0, allow_inf_nan=False, description="desired edge length")
    K: float = Field(gt=0, allow_inf_nan=False, description="signed-area gain")
    kappa: float = Field(default=1.0, gt=0, allow_inf_nan=False, description="gradient gain")
    v_max: Optional[float] = Field(default=None, gt=0, allow_inf_nan=False, description="speed saturation; null for none")
    triangles: list[tuple[int, int, int]] = Field(min_length=1)
    extra_edges: list[tuple[int, int]] = Field(default_factory=list)
    target: Optional[dict[int, Point]] = None
    initial: InitialConfig = Field(default_factory=InitialConfig)

    # Runtime settings, used by the networked processes.
    rate_hz: float = Field(default=50.0, gt=0, le=10_000, description="agent control rate")
    plant_hz: float = Field(default=200.0, gt=0, le=100_000, description="bridge integration rate")
    cmd_timeout: float = Field(default=0.5, gt=0, allow_inf_nan=False, description="s of silence before the bridge zeroes a command")
    stale_after: float = Field(default=0.2, gt=0, allow_inf_nan=False, description="s after which an agent treats its measurement as stale")
    seed: int = Field(default=0, description="seeds frame rotations and fault injection")
    transport: TransportConfig = Field(default_factory=TransportConfig)
    faults: FaultsConfig = Field(default_factory=FaultsConfig, description="fault injection (formation/faults_config.py)")

    @field_validator("faults", mode="before")
    @classmethod
    def _no_faults_is_empty(cls, value):
        return {} if value is None else value


def _pydantic_lines(error: ValidationError) -> list[str]:
    lines = []
    for item in error.errors():
        if item["loc"][:1] == ("faults",):
            lines.append(_one_line(error_line(item)))
            continue
        msg = item["msg"].removeprefix("Value error, ")
        if item["type"] == "extra_forbidden":
            msg = "unknown key"
        lines.append(_one_line(f"{_place(item['loc'])}: {msg}"))
    return lines


def _place(loc: tuple) -> str:
    """('triangles', 3, 0) -> 'triangles[3][0]', the style of the graph checks."""
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or "config"


def _one_line(line: str) -> str:
    """Escape control characters (a key may contain a newline) so each problem stays one line."""
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in line)


def parse_config(data: object, source: str = "config") -> FormationConfig:
    """Validate a parsed YAML/JSON document; raise ConfigError with every problem."""
    from formation.graph import graph_errors

    if not isinstance(data, dict):
        raise ConfigError([f"{source}: expected a mapping of config fields"])
    try:
        config = FormationConfig.model_validate(data)
    except ValidationError as error:
        raise ConfigError(_pydantic_lines(error)) from None
    problems = graph_errors(config)
    if not problems:
        ids = {agent for triangle in config.triangles for agent in triangle}
        problems = fault_agent_errors(config.faults, ids)
    if problems:
        raise ConfigError(problems)
    return config


def load_config(path: str | Path) -> FormationConfig:
    """Read and validate a YAML config file."""
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ConfigError([f"{path}: cannot read ({error.strerror or error})"]) from None
    except UnicodeDecodeError:
        raise ConfigError([f"{path}: not a text file (expected UTF-8 YAML)"]) from None
    try:
        # libyaml first (a 10,000-agent config loads ~10x faster); on a syntax error the
        # pure-Python parser, whose messages are clearer, explains it.
        data = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError:
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as error:
            mark = getattr(error, "problem_mark", None)
            where = f"{path}:{mark.line + 1}" if mark else str(path)
            problem = getattr(error, "problem", None) or "invalid YAML"
            raise ConfigError([f"{where}: {problem}"]) from None
    return parse_config(data, source=str(path))


def with_overrides(config: FormationConfig, **changes) -> FormationConfig:
    """A copy with some fields changed, validated again (e.g. --K on the CLI)."""
    data = config.model_dump()
    data.update({key: value for key, value in changes.items() if value is not None})
    return parse_config(data)
