"""The `sensing:`, `plant:` and `disturbance:` sections of a formation config.

    sensing:                       # what each agent's relative-position sensor does
      seed: 3                      # optional; defaults to the config's `seed`
      noise: {sigma: 0.01, rel: 0.02}   # std dev per axis: sigma + rel * range (length units)
      bias:
        offset: [0.02, 0.0]        # constant offset on every link, agent frame
        offset_sigma: 0.01         # plus a constant offset per link, drawn once ~ N(0, sigma^2)
        frame_deg: 5.0             # constant frame-rotation error of every agent (deg)
        frame_sigma_deg: 2.0       # plus one per agent, drawn once ~ N(0, sigma^2)
      quantization: 0.005          # resolution in length units (0: none)
      outliers: {p: 0.01, size: 2.0}    # with prob. p a measurement jumps by `size`
      range: 3.0                   # neighbours farther than this are not measured
      sensor_hz: 25                # at most rate_hz; between samples agents reuse the last one
    plant:
      model: single_integrator     # first_order (tau), double_integrator (k_v, a_max),
                                   # unicycle (w_max, l), or a `swarm.plants` model
      v_max: 2.0                   # every model: actuator speed limit (clipped, counted)
    disturbance:
      drift: [0.05, 0.0]           # velocity added to every agent (wind, current)
      random_walk: 0.02            # per-agent velocity random walk, std dev growth per sqrt(s)
      seed: 4                      # optional; defaults to the config's `seed`

With none of them, a run is exactly what it was before they existed (docs/realism.md).
"""

from __future__ import annotations

import math
from typing import Optional

from pydantic import ConfigDict, Field, field_validator, model_validator

from swarm.formation.faults_config import NonNegative, Probability
from swarm.formation.strict_model import Strict


def _positive(value: float) -> float:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError("must be a finite number > 0")
    return value


class NoiseModel(Strict):
    sigma: NonNegative = Field(default=0.0, description="std dev per axis, length units")
    rel: NonNegative = Field(default=0.0, description="extra std dev per unit of range")


class BiasModel(Strict):
    offset: tuple[float, float] = Field(
        default=(0.0, 0.0), description="constant offset, agent frame"
    )
    offset_sigma: NonNegative = Field(default=0.0, description="per-link constant offset, std dev")
    frame_deg: float = Field(
        default=0.0, allow_inf_nan=False, description="frame rotation error, deg"
    )
    frame_sigma_deg: NonNegative = Field(
        default=0.0, description="per-agent frame error, std dev deg"
    )

    @model_validator(mode="after")
    def _finite_offset(self) -> BiasModel:
        if not all(math.isfinite(v) for v in self.offset):
            raise ValueError("offset must be two finite numbers")
        return self

    @property
    def has_offset(self) -> bool:
        return self.offset != (0.0, 0.0) or self.offset_sigma > 0.0

    @property
    def has_frame(self) -> bool:
        return self.frame_deg != 0.0 or self.frame_sigma_deg > 0.0


class OutlierModel(Strict):
    p: Probability = Field(default=0.0, description="P(a measurement is an outlier)")
    size: NonNegative = Field(default=1.0, description="length of the outlier's jump")


class SensingConfig(Strict):
    seed: Optional[int] = Field(default=None, description="defaults to the config's seed")
    noise: NoiseModel = Field(
        default_factory=NoiseModel, description="gaussian noise on each measured vector"
    )
    bias: BiasModel = Field(
        default_factory=BiasModel, description="constant per-link offsets and frame errors"
    )
    quantization: NonNegative = Field(default=0.0, description="resolution, length units; 0: none")
    outliers: OutlierModel = Field(
        default_factory=OutlierModel,
        description="wild measurements the agent takes as valid data",
    )
    range: Optional[float] = Field(default=None, description="sensor range; null: unlimited")
    sensor_hz: Optional[float] = Field(default=None, description="measurement rate; null: rate_hz")

    @model_validator(mode="after")
    def _positive_fields(self) -> SensingConfig:
        for name in ("range", "sensor_hz"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0")
        return self


class PlantConfig(Strict):
    """The robots' dynamics. Every model takes the agents' velocity commands."""

    # The models and their parameters are `formation.plant_models`' registry: a model added
    # through the `swarm.plants` entry point brings its own parameters, accepted here as
    # extra keys and checked by the model's entry.
    model_config = ConfigDict(extra="allow", frozen=True)

    model: str = Field(
        default="single_integrator",
        description="which dynamics the bridge integrates: single_integrator, first_order, "
        "double_integrator, unicycle, or a model of the `swarm.plants` entry point group",
    )
    tau: Optional[float] = Field(default=None, description="first_order: velocity time constant, s")
    k_v: Optional[float] = Field(
        default=None, description="double_integrator: velocity loop gain, 1/s"
    )
    a_max: Optional[float] = Field(
        default=None, description="double_integrator: acceleration limit"
    )
    v_max: Optional[float] = Field(
        default=None,
        description="every model: the actuator's speed limit (unicycle: forward speed), "
        "separate from the law's `v_max`; commands beyond it are clipped and counted",
    )
    w_max: Optional[float] = Field(default=None, description="unicycle: turn rate limit, rad/s")
    l: Optional[float] = Field(default=None, description="unicycle: offset of the controlled point")  # noqa: E741 (the offset's usual name)

    @field_validator("model")
    @classmethod
    def _known_model(cls, name: str) -> str:
        from swarm.formation.plant_models import plant_by_name

        plant_by_name(name)  # raises a one-line ValueError naming the known models
        return name

    @model_validator(mode="after")
    def _parameters_of_the_model(self) -> PlantConfig:
        from swarm.formation.plant_models import plant_by_name

        problems = plant_by_name(self.model).parameter_errors(self.parameters())
        if problems:
            raise ValueError(problems[0])
        return self

    def parameters(self) -> dict:
        """The model's parameters that are set: name -> value."""
        values = {name: getattr(self, name) for name in _TYPED_PARAMETERS}
        values.update(self.model_extra or {})
        return {name: value for name, value in values.items() if value is not None}

    @property
    def is_default(self) -> bool:
        """The ideal world's plant: single integrators with no limit."""
        return self.model == "single_integrator" and not self.parameters()


_TYPED_PARAMETERS = ("tau", "k_v", "a_max", "v_max", "w_max", "l")


class DisturbanceConfig(Strict):
    seed: Optional[int] = Field(default=None, description="defaults to the config's seed")
    drift: tuple[float, float] = Field(
        default=(0.0, 0.0), description="velocity added to every agent"
    )
    random_walk: NonNegative = Field(
        default=0.0, description="per-agent velocity walk, per sqrt(s)"
    )

    @model_validator(mode="after")
    def _finite_drift(self) -> DisturbanceConfig:
        if not all(math.isfinite(v) for v in self.drift):
            raise ValueError("drift must be two finite numbers")
        return self

    @property
    def empty(self) -> bool:
        return self.drift == (0.0, 0.0) and self.random_walk == 0.0


def realism_errors(config) -> list[str]:
    """Checks across sections: the sensor rate against the control rate and staleness."""
    sensing = config.sensing
    if sensing is None or sensing.sensor_hz is None:
        return []
    if sensing.sensor_hz > config.rate_hz:
        return [
            f"sensing.sensor_hz: {sensing.sensor_hz:g} must not exceed rate_hz ({config.rate_hz:g})"
        ]
    if 1.0 / sensing.sensor_hz > config.stale_after:
        return [
            f"sensing.sensor_hz: a measurement every {1.0 / sensing.sensor_hz:g} s goes stale "
            f"before the next (stale_after = {config.stale_after:g} s); raise stale_after"
        ]
    return []
