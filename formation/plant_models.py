"""Plant models by name: the `plant:` section's `model:` (docs/realism.md#your-own-plant-model).

A plant model is a `PlantModel`: its name, its parameters (each a finite number > 0 in
the config), the fields it adds to every agent's row of the `/plant` record, whether it
turns its agents' frames (a unicycle's body turns with its heading), and `build`, which
makes the model of a `plant:` section for agents starting at `positions`:

    build(parameters: dict, positions: (n, 2), headings: (n,)) -> model

The model (all agents at once, numpy) has:

- `held`: (n, 2) the command it steps with, one row per agent (zeroed by the bridge's
  watchdog and when an agent dies);
- `command(index, ux, uy) -> bool`: a world-frame velocity command for agent `index`'s
  point: written into `held[index]` as the model takes it (clipped to its actuator limits,
  or turned into a body command), True if a limit clipped it;
- `step(held, dt, w) -> (n,) bool or None`: integrate one step under the held commands
  and the disturbance velocity `w` (or None); the agents whose limits bound in the step
  (an acceleration limit), or None;
- `position() -> (n, 2)`: the agents' points (in `/state`, for sensing and the verdict);
- `recorded() -> {field: (n,) or (n, 2) array}`, in the order of `recorded`;
- `headings() -> (n,)` rad, if it turns frames.

Built in: `formation.dynamics`' models. Users add models through the entry point group
`swarm.plants`, each naming a `PlantModel` (docs/realism.md shows one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

from swarm.formation.errors import FormationError

ENTRY_POINT_GROUP = "swarm.plants"
DEFAULT_PLANT = "single_integrator"
V_MAX = "v_max"  # every built-in model's speed limit, separate from the law's `v_max`


class PlantModelError(FormationError, ValueError):
    """A plant model name that does not resolve; the text is one line."""


@dataclass(frozen=True)
class PlantModel:
    name: str
    build: Callable[..., object]
    parameters: Mapping[str, str] = field(default_factory=dict)  # name -> description
    required: tuple[str, ...] = ()
    recorded: Mapping[str, dict] = field(default_factory=dict)  # /plant row field -> schema
    turns_frames: bool = False

    def parameter_errors(self, values: Mapping[str, object]) -> list[str]:
        """The problems of a `plant:` section's parameters (`values`: the ones set)."""
        for name in self.required:
            if values.get(name) is None:
                return [f"{self.name} needs {name}"]
        for name, value in values.items():
            if value is None:
                continue
            if name not in self.parameters:
                return [f"{name} is not a parameter of {self.name}"]
            if not _positive_number(value):
                return [f"{name} must be a finite number > 0"]
        return []


def _positive_number(value) -> bool:
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value > 0
    )


def _limit(values: Mapping, name: str) -> float:
    value = values.get(name)
    return math.inf if value is None else float(value)


def _single_integrator(values, positions, headings):
    from swarm.formation.dynamics import SingleIntegrator

    return SingleIntegrator(positions, v_max=_limit(values, V_MAX))


def _first_order(values, positions, headings):
    from swarm.formation.dynamics import VelocityLoop

    return VelocityLoop(
        positions, k=1.0 / values["tau"], name="first_order", v_max=_limit(values, V_MAX)
    )


def _double_integrator(values, positions, headings):
    from swarm.formation.dynamics import VelocityLoop

    return VelocityLoop(
        positions, k=values["k_v"], a_max=_limit(values, "a_max"), v_max=_limit(values, V_MAX)
    )


def _unicycle(values, positions, headings):
    from swarm.formation.dynamics import Unicycle

    return Unicycle(
        positions,
        headings,
        l=values["l"],
        v_max=_limit(values, V_MAX),
        w_max=_limit(values, "w_max"),
    )


_SPEED = {V_MAX: "actuator speed limit (length/s); commands beyond it are clipped"}
_VECTOR = {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2}

BUILT_IN = {
    model.name: model
    for model in (
        PlantModel("single_integrator", _single_integrator, parameters=_SPEED),
        PlantModel(
            "first_order",
            _first_order,
            parameters={"tau": "velocity time constant, s", **_SPEED},
            required=("tau",),
            recorded={"velocity": {**_VECTOR, "description": "lag models: the velocity"}},
        ),
        PlantModel(
            "double_integrator",
            _double_integrator,
            parameters={
                "k_v": "velocity loop gain, 1/s",
                "a_max": "acceleration limit",
                **_SPEED,
            },
            required=("k_v",),
            recorded={"velocity": {**_VECTOR, "description": "lag models: the velocity"}},
        ),
        PlantModel(
            "unicycle",
            _unicycle,
            parameters={
                V_MAX: "forward speed limit",
                "w_max": "turn rate limit, rad/s",
                "l": "offset of the controlled point",
            },
            required=("l",),
            recorded={
                "heading": {"type": "number", "description": "unicycle: heading (rad, world)"},
                "v": {"type": "number", "description": "unicycle: forward speed held"},
                "w": {"type": "number", "description": "unicycle: turn rate held (rad/s)"},
            },
            turns_frames=True,
        ),
    )
}


def _entry_points() -> dict:
    from importlib.metadata import entry_points

    return {point.name: point for point in entry_points(group=ENTRY_POINT_GROUP)}


def known_plants() -> list[str]:
    """The built-in models, then every registered one, by name."""
    return [*BUILT_IN, *sorted(set(_entry_points()) - set(BUILT_IN))]


def plant_by_name(name: str) -> PlantModel:
    """The model called `name`: built in, or loaded from its `swarm.plants` entry point.
    Raises PlantModelError saying what is wrong."""
    if name in BUILT_IN:
        return BUILT_IN[name]
    point = _entry_points().get(name)
    if point is None:
        raise PlantModelError(f"unknown plant model {name!r} (known: {', '.join(known_plants())})")
    try:
        model = point.load()
    except Exception as error:  # the user's module: any failure is theirs to see
        text = " ".join(str(error).split())
        raise PlantModelError(
            f"cannot load plant model {name!r} from {point.value}: {type(error).__name__}: {text}"
        ) from None
    if not isinstance(model, PlantModel) or model.name != name:
        raise PlantModelError(
            f"entry point {name!r} ({point.value}) is not a formation.plant_models.PlantModel "
            f"named {name!r}"
        )
    return model


def recorded_fields() -> dict:
    """Every known model's `/plant` row fields, for the record's schema (first one wins)."""
    fields: dict = {}
    for name in known_plants():
        try:
            fields.update(
                {k: v for k, v in plant_by_name(name).recorded.items() if k not in fields}
            )
        except PlantModelError:
            continue  # a broken plug-in is reported where it is used, not in every schema
    return fields
