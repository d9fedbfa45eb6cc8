"""Bodies and obstacles in the verdict (formation/bodies.py, formation/bodies_config.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.formation.config import parse_config
from swarm.formation.errors import ConfigError
from swarm.formation.graph import Formation
from swarm.formation.running_verdict import RunningVerdict
from swarm.formation.verdict import verdict_from_states

BASE = {"name": "t", "d": 1.0, "K": 20.0, "triangles": [[1, 2, 3]]}
TARGET = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, math.sqrt(3) / 2]])


def _formation(**sections) -> Formation:
    return Formation(parse_config({**BASE, **sections}))


def _errors(**sections) -> list[str]:
    with pytest.raises(ConfigError) as caught:
        parse_config({**BASE, **sections})
    return caught.value.lines


def _crossing(steps: int = 11, offset: float = 0.05):
    """Agent 3 moves along y = offset from x = -1 to x = 2, passing agent 1 at the origin
    halfway between two samples; agent 2 stays far away."""
    times = np.linspace(0.0, 1.0, steps)
    positions = np.repeat(np.array([[[0.0, 0.0], [0.0, 5.0], [0.0, offset]]]), steps, axis=0)
    positions[:, 2, 0] = -1.0 + 3.0 * times
    return times, positions


def test_two_bodies_passing_through_each_other_between_samples_collide_once():
    formation = _formation(body={"radius": 0.1, "margin": 0.05})
    times, positions = _crossing(steps=4)  # samples at x = -1, 0, 1, 2: agent 3 at x = 0 too
    times, positions = times[[0, 2, 3]], positions[[0, 2, 3]]  # ... drop x = 0: between samples
    verdict = verdict_from_states(formation, times, positions)
    bodies = verdict["bodies"]
    assert verdict["converged"] is False and verdict["reason"] == "collided"
    assert bodies["collisions"]["count"] == 1 and bodies["collisions"]["pairs"] == [[1, 3]]
    # |(-1 + 3t, 0.05)| = 0.2 first at 3t - 1 = -sqrt(0.04 - 0.0025)
    assert bodies["collisions"]["first_t"] == pytest.approx((1 - math.sqrt(0.0375)) / 3)
    assert bodies["min_separation"]["gap"] == pytest.approx(0.05 - 0.2)
    assert bodies["min_separation"]["t"] == pytest.approx(1 / 3)
    assert bodies["min_separation"]["pair"] == [1, 3]
    # closer than 0.2 + 0.05 while |3t - 1| < sqrt(0.25^2 - 0.05^2)
    assert bodies["time_within_margin"] == pytest.approx(2 * math.sqrt(0.0625 - 0.0025) / 3)


def test_a_near_miss_is_no_collision_and_the_running_verdict_gives_the_same_block():
    formation = _formation(body={"radius": 0.02, "radii": {3: 0.025}, "margin": 0.01})
    times, positions = _crossing(offset=0.05)
    verdict = verdict_from_states(formation, times, positions)
    running = RunningVerdict(formation)
    for t, p in zip(times, positions):
        running.add(float(t), p)
    assert running.result() == verdict
    bodies = verdict["bodies"]
    assert bodies["collisions"] == {"count": 0, "first_t": None, "pairs": []}
    assert bodies["min_separation"]["gap"] == pytest.approx(0.05 - 0.045)
    assert "reason" not in verdict
    assert bodies["time_within_margin"] == pytest.approx(2 * math.sqrt(0.055**2 - 0.05**2) / 3)


def test_without_bodies_the_verdict_has_no_bodies_block():
    formation = _formation()
    times, positions = _crossing()
    assert "bodies" not in verdict_from_states(formation, times, positions)


def test_overlap_that_lasts_counts_once_and_a_second_contact_counts_again():
    formation = _formation(body={"radius": 0.1})
    positions = np.array([[[0, 0], [5, 0], [x, 0]] for x in (1, 0.1, 0.1, 1, 0.1)], float)
    verdict = verdict_from_states(formation, np.arange(5.0), positions)
    assert verdict["bodies"]["collisions"]["count"] == 2


def test_obstacles_discs_and_polygons_are_counted_like_bodies():
    obstacles = [
        {"disc": {"centre": [0.0, -3.0], "radius": 0.5}},
        {"polygon": [[2.0, -1.0], [3.0, -1.0], [3.0, 1.0], [2.0, 1.0]]},
    ]
    formation = _formation(body={"radius": 0.1}, obstacles=obstacles)
    # agent 2 sweeps through the polygon between two samples; agent 1 stays clear of the disc
    positions = np.array([[[0, 0], [1.5, 0], [0, 5]], [[0, 0], [3.5, 0], [0, 5]]], float)
    verdict = verdict_from_states(formation, np.array([0.0, 1.0]), positions)
    hits = verdict["bodies"]["obstacle_collisions"]
    assert hits["count"] == 1 and hits["pairs"] == [[2, 1]]
    assert hits["first_t"] == pytest.approx(0.2)  # its edge reaches x = 2 at x = 1.9
    assert verdict["reason"] == "collided"
    clearance = verdict["bodies"]["min_obstacle_clearance"]
    assert clearance["agent"] == 2 and clearance["obstacle"] == 1 and clearance["gap"] < 0
    # a point agent (no body) inside a disc obstacle
    formation = _formation(obstacles=obstacles[:1])
    positions = np.array([[[0, -3.2], [5, 0], [0, 5]]], float)
    verdict = verdict_from_states(formation, np.array([0.0]), positions)
    assert verdict["bodies"]["obstacle_collisions"]["pairs"] == [[1, 0]]
    assert verdict["bodies"]["collisions"]["count"] == 0  # points do not collide


@pytest.mark.parametrize(
    "sections, line",
    [
        (
            {"body": {"radius": 0.6}},
            "body.radius: 0.6 is more than half the length (1) of the desired edge (1, 2): "
            "two bodies cannot keep it",
        ),
        (
            {"body": {"radius": 0.3, "radii": {3: 0.8}}},
            "body.radii: the radii of 1 (0.3) and 3 (0.8) add up to more than the length (1) "
            "of the desired edge (1, 3): two bodies cannot keep it",
        ),
        (
            {"body": {"radius": 0.1, "radii": {7: 0.1}}},
            "body.radii: agent 7 is not in the formation",
        ),
        ({"body": {"radius": -1}}, "body.radius: Input should be greater than 0"),
        (
            {"obstacles": [{"polygon": [[0, 0], [1, 1]]}]},
            "obstacles[0]: polygon needs at least 3 vertices",
        ),
        ({"obstacles": [{"disc": None}]}, "obstacles[0]: give either disc or polygon"),
    ],
)
def test_bad_bodies_are_one_line_naming_what_is_wrong(sections, line):
    assert _errors(**sections) == [line]


def test_a_radius_that_fits_every_edge_but_not_the_shape_names_the_pair():
    # a square with one diagonal as the graph: the other diagonal is no edge, but 0.7 > 1.41/2
    target = {1: [0, 0], 2: [1, 0], 3: [1, 1], 4: [0, 1]}
    sections = {"triangles": [[1, 2, 3], [1, 3, 4]], "target": target}
    assert parse_config({**BASE, **sections, "body": {"radius": 0.49}})
    (line,) = _errors(**sections, body={"radius": 0.71})
    assert line.startswith("body.radius: 0.71 is more than half the ")


def test_the_scene_draws_bodies_at_their_size_and_marks_what_overlaps():
    import json

    import jsonschema

    from swarm.sim_bridge.foxglove_scene import SCENE_UPDATE_SCHEMA, SceneEncoder
    from swarm.sim_bridge.scene_bodies import COLLISION, OBSTACLE

    obstacles = [
        {"disc": {"centre": [3.0, 3.0], "radius": 0.5}},
        {"polygon": [[5.0, 0.0], [6.0, 0.0], [6.0, 1.0]]},
    ]
    formation = _formation(body={"radius": 0.2, "radii": {3: 0.1}}, obstacles=obstacles)
    encode = SceneEncoder(formation)
    apart = json.loads(encode(0.0, TARGET))
    jsonschema.validate(apart, SCENE_UPDATE_SCHEMA)
    spheres = apart["entities"][0]["spheres"]
    assert [s["size"]["x"] for s in spheres] == [0.4, 0.4, 0.2, 1.0]  # 3 agents, the disc
    assert spheres[3]["color"] == OBSTACLE
    assert COLLISION not in [s["color"] for s in spheres]
    touching = json.loads(encode(0.5, np.array([[0.0, 0.0], [0.3, 0.0], [5.8, 0.2]])))
    entity = touching["entities"][0]
    assert [s["color"] == COLLISION for s in entity["spheres"]] == [True, True, True, False]
    assert [t["text"] for t in entity["texts"]][-1] == "collision 1-2"
    assert any(line["color"] == OBSTACLE for line in entity["lines"])  # the polygon


def test_without_bodies_the_scene_is_what_it_was():
    from swarm.sim_bridge.foxglove_scene import SceneEncoder

    plain = SceneEncoder(_formation())(0.0, TARGET)
    assert '"size":{"x":0.12,"y":0.12,"z":0.12}' in plain and "collision" not in plain


def test_offline_starts_with_bodies_never_overlap_and_the_count_finds_the_crossings():
    from swarm.formation.bodies import BodyMonitor, separated_starts
    from swarm.formation.simulate import simulate
    from swarm.tools.recording.mission_lines import offline_collisions

    formation = _formation(body={"radius": 0.2}, initial={"box": [-1, -1, 2, 2]})
    starts = separated_starts(formation, 6, seed=3)
    assert (starts == separated_starts(formation, 6, seed=3)).all()
    for p in starts:
        monitor = BodyMonitor(formation, formation.config.body, [])
        monitor.add(0.0, p)
        assert monitor.result()["min_separation"]["gap"] >= 0.0
    found = offline_collisions(simulate, formation, starts, 2.0)
    assert found.report["collided_samples"] == sum(found.report["collided"])
    # each sample's count agrees with the verdict of its own trajectory on the same grid
    times = np.linspace(0.0, 2.0, 201)
    result = simulate(formation, starts, 2.0, times=times, record=True)
    for b in range(len(starts)):
        verdict = verdict_from_states(formation, times, result.trajectory[:, b])
        assert found.report["collided"][b] == (verdict["bodies"]["collisions"]["count"] > 0)
