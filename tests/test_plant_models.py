"""The plant models' registry (formation/plant_models.py) and the actuator limits."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from swarm.formation.config import parse_config
from swarm.formation.errors import ConfigError
from swarm.formation.graph import Formation
from swarm.formation.plant_models import BUILT_IN, known_plants
from swarm.sim_bridge import realism
from swarm.sim_bridge.record_schemas import plant_schema
from swarm.sim_bridge.sensors import Sensors

ROOT = Path(__file__).resolve().parents[1]
BASE = {"name": "t", "d": 1.0, "K": 20.0, "triangles": [[1, 2, 3]]}


def _plant(plant: dict, dt: float = 0.01):
    config = parse_config({**BASE, "plant": plant})
    formation = Formation(config)
    plant, _ = realism.build(config, formation, 0, Sensors(formation, 0), dt)
    return plant


def _errors(plant: dict) -> list[str]:
    with pytest.raises(ConfigError) as caught:
        parse_config({**BASE, "plant": plant})
    return caught.value.lines


@pytest.fixture
def slippy(tmp_path, monkeypatch):
    """The docs' example model, installed from docs/realism.md through its entry point."""
    text = (ROOT / "docs" / "realism.md").read_text()
    section = text.split("### Your own plant model", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    entry = section.split('[project.entry-points."swarm.plants"]\n', 1)[1].splitlines()[0]
    assert entry == 'slippy = "my_plants:slippy"'
    assert len(code.splitlines()) <= 40
    package = tmp_path / "my_plants"
    package.mkdir()
    (package / "__init__.py").write_text(code)
    info = tmp_path / "my_plants-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-plants\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[swarm.plants]\nslippy = my_plants:slippy\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield
    sys.modules.pop("my_plants", None)


def test_the_docs_example_model_loads_by_name_and_the_bridge_plant_drives_it(slippy):
    assert known_plants()[: len(BUILT_IN)] == list(BUILT_IN) and "slippy" in known_plants()
    plant = _plant({"model": "slippy", "efficiency": 0.5})
    start = plant.p.copy()
    plant.hold(0, 2.0, 0.0, t=0.0)
    plant.step(0.1)
    assert plant.p[0] - start[0] == pytest.approx([0.1, 0.0])  # half of 2 m/s for 0.1 s
    assert (plant.p[1:] == start[1:]).all()
    row = plant.record(0.1, [1, 2, 3])["agents"]["1"]
    assert row == {"disturbance": [0.0, 0.0], "efficiency": 0.5}
    schema = plant_schema()
    assert "slippy" in schema["properties"]["model"]["enum"]
    agent_row = schema["properties"]["agents"]["patternProperties"]["^[1-9][0-9]*$"]
    assert agent_row["properties"]["efficiency"] == {"type": "number"}


def test_a_users_model_checks_its_own_parameters(slippy):
    assert _errors({"model": "slippy"}) == ["plant: slippy needs efficiency"]
    assert _errors({"model": "slippy", "efficiency": 0.5, "tau": 1}) == [
        "plant: tau is not a parameter of slippy"
    ]
    assert _errors({"model": "slippy", "efficiency": -1}) == [
        "plant: efficiency must be a finite number > 0"
    ]


def test_an_unknown_model_names_the_registered_ones(slippy):
    (line,) = _errors({"model": "boat"})
    assert line.startswith("plant.model: unknown plant model 'boat'") and "slippy" in line


@pytest.mark.parametrize("model", ["single_integrator", "first_order", "double_integrator"])
def test_every_model_clips_a_huge_command_to_its_speed_limit_and_counts_the_steps(model):
    extra = {"first_order": {"tau": 0.05}, "double_integrator": {"k_v": 20.0}}.get(model, {})
    plant = _plant({"model": model, "v_max": 2.0, **extra})
    start = plant.p.copy()
    plant.hold(1, 1e9, 0.0, t=0.0)  # an outsider's command on agent 2's key
    plant.hold(2, 0.3, 0.4, t=0.0)  # within the limit
    plant.step(0.01, steps=100)
    moved = np.linalg.norm(plant.p - start, axis=1)
    assert moved[1] <= 2.0 * 1.0 + 1e-9 and moved[1] > 1.0
    assert moved[2] == pytest.approx(0.5, rel=0.2)
    per_agent = {str(a): {} for a in (1, 2, 3)}
    fields = plant.verdict_fields(per_agent)
    assert [per_agent[a]["clipped_steps"] for a in "123"] == [0, 100, 0]
    assert fields == {"clipped_steps": 100}


def test_the_watchdog_ends_a_clipped_command_and_its_count():
    plant = _plant({"model": "single_integrator", "v_max": 1.0})
    plant.hold(0, 50.0, 0.0, t=0.0)
    plant.step(0.01, steps=10)
    plant.watchdog(t=1.0, cmd_timeout=0.5)
    plant.step(0.01, steps=10)
    assert plant.clipped_steps.tolist() == [10, 0, 0]


def test_the_unicycle_counts_clipped_turns_and_the_double_integrator_its_acceleration_limit():
    unicycle = _plant({"model": "unicycle", "l": 0.2, "w_max": 1.0})
    heading = unicycle.model.theta[0]
    sideways = (-np.sin(heading), np.cos(heading))  # all turn: w = 1 / l = 5 rad/s > w_max
    unicycle.hold(0, *sideways, t=0.0)
    unicycle.step(0.001)
    assert unicycle.clipped_steps.tolist() == [1, 0, 0]
    loop = _plant({"model": "double_integrator", "k_v": 10.0, "a_max": 1.0})
    loop.hold(2, 1.0, 0.0, t=0.0)  # k_v |u - v| = 10 > a_max: the limit binds at first
    loop.step(0.01, steps=200)
    binding = int(loop.clipped_steps[2])
    assert 0 < binding < 200 and loop.clipped_steps[:2].tolist() == [0, 0]


def test_a_speed_limit_makes_the_ideal_plant_a_dynamic_one_and_none_keeps_it_ideal():
    assert type(_plant({})) is realism.Plant
    assert isinstance(_plant({"v_max": 1.0}), realism.DynamicPlant)
    assert _errors({"model": "single_integrator", "v_max": 0}) == [
        "plant: v_max must be a finite number > 0"
    ]
