"""`swarm sweep --set/--noise/--plant-tau`: parsing, config fields, combinations (no processes)."""

from __future__ import annotations

import pytest

from swarm.tools.errors import UserError
from swarm.tools.sweep.axes import check_combinations, parse_set, products, set_fields
from swarm.tools.sweep.grid import Cell, grid

BASE = {"name": "t", "d": 1.0, "K": 20.0, "triangles": [[1, 2, 3]]}


def test_a_set_axis_is_a_dotted_field_and_yaml_values():
    assert parse_set("sensing.noise.sigma=0,0.01") == ("sensing.noise.sigma", [0.0, 0.01])
    assert parse_set("plant.model=unicycle") == ("plant.model", ["unicycle"])
    assert parse_set("v_max=null,2") == ("v_max", [None, 2.0])
    for bad in ("sigma", "=1", "a..b=1", "x=1,1"):
        with pytest.raises(UserError):
            parse_set(bad)


def test_fields_are_set_in_nested_sections_and_a_tau_makes_a_first_order_plant():
    data = set_fields({**BASE, "sensing": None}, (("sensing.noise.sigma", 0.1), ("plant.tau", 0.2)))
    assert data["sensing"] == {"noise": {"sigma": 0.1}}
    assert data["plant"] == {"tau": 0.2, "model": "first_order"}
    assert "plant" not in BASE  # the base is not changed


def test_combinations_are_the_product_and_each_is_checked():
    extras = products([("v_max", [None, 2.0]), ("sensing.range", [1.0, 2.0])])
    assert len(extras) == 4 and (("v_max", 2.0), ("sensing.range", 1.0)) in extras
    check_combinations(BASE, extras)
    with pytest.raises(UserError, match="sensing.noise.sigma: must be a finite number >= 0"):
        check_combinations(BASE, products([("sensing.noise.sigma", [0.0, -1.0])]))
    with pytest.raises(UserError, match="given twice"):
        products([("v_max", [1.0]), ("v_max", [2.0])])


def test_cells_without_extra_axes_keep_their_keys():
    assert grid([20.0], [0.0], [0.1]) == [Cell(20.0, 0.0, 0.1)]
    assert Cell(20.0, 0.0, 0.1).key == "K20_delay0ms_drop0.1"
    assert Cell(20.0, 0.0, 0.1, (("sensing.noise.sigma", 0.05),)).key == (
        "K20_delay0ms_drop0.1_sensing.noise.sigma0.05"
    )
