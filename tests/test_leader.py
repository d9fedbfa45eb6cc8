"""A leader that moves (formation/leader.py): its trajectory, its checks, the verdict's phases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.formation.config import parse_config
from swarm.formation.errors import ConfigError
from swarm.formation.graph import Formation
from swarm.formation.leader import Trajectory
from swarm.formation.twin import run_twin

BASE = {
    "name": "t",
    "d": 1.0,
    "K": 20.0,
    "triangles": [[1, 2, 3]],
    "initial": {"positions": {1: [1.0, 0.0], 2: [2.0, 0.0], 3: [1.5, 0.8]}},
}


def _config(**sections):
    return parse_config({**BASE, **sections})


def _errors(**sections) -> list[str]:
    with pytest.raises(ConfigError) as caught:
        _config(**sections)
    return caught.value.lines


def test_waypoints_are_straight_legs_at_their_speeds_and_the_leader_stops_at_the_last():
    config = _config(
        leader={
            "start": 1.0,
            "waypoints": [{"to": [4, 0], "speed": 1.5}, {"to": [4, 2], "speed": 0.5}],
        }
    )
    path = Trajectory(config.leader, (1.0, 0.0))
    assert path.position(0.5) == (1.0, 0.0)
    assert path.position(2.0) == pytest.approx((2.5, 0.0))
    assert path.position(3.0) == pytest.approx((4.0, 0.0))
    assert path.position(5.0) == pytest.approx((4.0, 1.0))
    assert path.end == pytest.approx(7.0) and path.position(100.0) == (4.0, 2.0)
    assert path.moving(6.9) and not path.moving(7.0)


def test_a_circle_keeps_its_radius_and_speed_and_a_velocity_runs_for_its_duration():
    circle = Trajectory(_config(leader={"circle": {"centre": [0, 0], "speed": 0.5}}).leader, (1, 0))
    for t in (0.3, 2.0, 7.1):
        assert math.hypot(*circle.position(t)) == pytest.approx(1.0)
    assert circle.position(math.pi) == pytest.approx((0.0, 1.0))  # a quarter turn at 0.5
    velocity = _config(leader={"velocity": [0.2, -0.1], "duration": 2.0}).leader
    path = Trajectory(velocity, (1.0, 0.0))
    assert path.position(1.0) == pytest.approx((1.2, -0.1))
    assert path.position(9.0) == pytest.approx((1.4, -0.2))


@pytest.mark.parametrize(
    "sections, line",
    [
        (
            {
                "plant": {"v_max": 1.0},
                "leader": {
                    "waypoints": [{"to": [3, 0], "speed": 0.5}, {"to": [3, 3], "speed": 2.0}]
                },
            },
            "leader.waypoints[1].speed: 2 is above the plant's speed limit plant.v_max = 1",
        ),
        (
            {"leader": {"velocity": [1, 0], "circle": {"centre": [0, 0], "speed": 1}}},
            "leader: give one of waypoints, velocity or circle",
        ),
        (
            {"leader": {"circle": {"centre": [1, 0], "speed": 1}}},
            "leader.circle.centre: is the leader's start; a circle needs a radius",
        ),
        (
            {"leader": {"waypoints": [{"to": [3, 0], "speed": -1}]}},
            "leader.waypoints[0].speed: Input should be greater than 0",
        ),
        (
            {"plant": {"model": "unicycle", "l": 0.2}, "leader": {"velocity": [0.1, 0]}},
            "leader: not yet: a moving leader with plant.model unicycle",
        ),
    ],
)
def test_bad_leaders_are_one_line(sections, line):
    assert _errors(**sections) == [line]


def test_the_verdict_splits_a_run_into_moving_and_stopped():
    config = _config(leader={"start": 0.5, "waypoints": [{"to": [1.6, 0.0], "speed": 0.3}]})
    batch = run_twin([config], 8.0)
    verdict = batch.verdict(0)
    phases = verdict["leader"]
    assert phases["start"] == 0.5 and phases["stop"] == pytest.approx(2.5)
    moving = phases["moving"]
    times = batch.run_times(0)
    assert moving["samples"] == np.count_nonzero((times >= 0.5) & (times < phases["stop"]))
    assert moving["samples"] in (100, 101)  # 2 s at 50 Hz
    assert 0.0 < moving["shape_error"]["mean"] <= moving["shape_error"]["max"]
    # the formation settles after the stop: converged from stop + settling_time on
    assert verdict["converged"]
    assert phases["settling_time"] == pytest.approx(verdict["convergence_time"] - 2.5)
    positions = batch.positions(0)
    assert positions[-1, 0] == pytest.approx([1.6, 0.0])
    assert np.allclose(positions[0], Formation(config).initial_positions()[0])


@pytest.mark.parametrize(
    "scenario, line",
    [
        (
            [{"kind": "kill", "at": 1, "duration": 1, "agent": 2}],
            "scenario[0]: a kill event is an instant: give no duration",
        ),
        (
            [{"kind": "sensor", "at": 1, "duration": 1}],
            "scenario[0]: a sensor event needs an agent",
        ),
        (
            [{"kind": "kill", "at": 1, "agent": 7}],
            "scenario[0].agent: agent 7 is not in the formation",
        ),
        (
            [{"kind": "fault", "at": 1, "duration": 1, "link": {"agent": 8, "loss": {"p": 0.5}}}],
            "scenario[0].link.agent: agent 8 is not in the formation",
        ),
        (
            [{"kind": "sensor", "at": 1, "duration": 1, "agent": 2, "parents": [3]}],
            "scenario[0].parents: agent 2 has no link to agent 3 (it senses 1)",
        ),
        (
            [
                {
                    "kind": "fault",
                    "at": 1,
                    "duration": 2,
                    "link": {"agent": 2, "direction": "sense"},
                },
                {"kind": "fault", "at": 2, "duration": 1, "link": {"loss": {"p": 0.5}}},
            ],
            "scenario[1]: its window [2, 3) overlaps scenario[0]'s [1, 3) on the link agent 2 sense",
        ),
        (
            [
                {"kind": "sensor", "at": 1, "duration": 2, "agent": 3},
                {"kind": "sensor", "at": 2.5, "duration": 1, "agent": 3, "parents": [1]},
            ],
            "scenario[1]: its window [2.5, 3.5) overlaps scenario[0]'s [1, 3) on agent 3",
        ),
        (
            [
                {"kind": "kill", "at": 1, "agent": 3},
                {"kind": "stop", "at": 2, "duration": 1, "agent": 3},
            ],
            "scenario[1]: agent 3 was killed by scenario[0]; it cannot stop at t = 2",
        ),
        (
            [
                {"kind": "restart", "at": 1, "duration": 2, "agent": 3},
                {"kind": "stop", "at": 2, "duration": 1, "agent": 3},
            ],
            "scenario[1]: agent 3's stop at t = 2 falls in its earlier window, which ends at t = 3",
        ),
        (
            [
                {"kind": "stop", "at": 1, "duration": 1, "agent": 3},
                {"kind": "add", "at": 3, "agent": 3},
            ],
            "scenario[1]: agent 3 is added at t = 3, after another of its events; an add comes "
            "first and once",
        ),
        (
            [
                {"kind": "waypoint", "at": 1, "waypoints": [{"to": [3, 0], "speed": 0.5}]},
                {"kind": "waypoint", "at": 1, "waypoints": [{"to": [3, 1], "speed": 0.5}]},
            ],
            "scenario[1]: a second waypoint change at t = 1 (scenario[0])",
        ),
        (
            [{"kind": "gust", "at": 1, "duration": 1, "agents": [9]}],
            "scenario[0].agents: agent 9 is not in the formation",
        ),
        (
            [
                {"kind": "gust", "at": 1, "duration": 2, "agents": [2]},
                {"kind": "gust", "at": 2, "duration": 1},
            ],
            "scenario[1]: its window [2, 3) overlaps scenario[0]'s [1, 3) on agent 2",
        ),
        (
            [{"kind": "gust", "at": -1, "duration": 1}],
            "scenario[0].at: Input should be greater than or equal to 0",
        ),
    ],
)
def test_bad_scenarios_are_one_line(scenario, line):
    assert _errors(scenario=scenario) == [line]


def test_a_gust_pushes_the_formation_and_the_verdict_says_how_it_recovered():
    config = _config(
        scenario=[
            {"kind": "gust", "at": 1.0, "duration": 0.5, "velocity": [0.5, 0.0], "agents": [3]}
        ],
        initial={"positions": {1: [0.0, 0.0], 2: [1.0, 0.0], 3: [0.5, math.sqrt(3) / 2]}},
    )
    batch = run_twin([config], 6.0)
    (event,) = batch.verdict(0)["events"]
    assert event["at"] == 1.0 and event["end"] == 1.5
    assert event["peak_error"] > 0.05  # pushed 0.25 d sideways against its neighbours
    assert event["time_to_recover"] is not None and 0 < event["time_to_recover"] < 4.5
    quiet = run_twin([_config(initial=config.initial.model_dump())], 6.0).positions(0)
    pushed = batch.positions(0)
    index = int(np.searchsorted(batch.run_times(0), 1.0))
    assert (pushed[: index + 1] == quiet[: index + 1]).all() and not (pushed == quiet).all()


@pytest.mark.parametrize(
    "leader",
    [
        {"velocity": [0.2, 0.1], "start": 0.5, "duration": 2.0},
        {"circle": {"centre": [1.0, 1.0], "speed": 0.3}, "duration": 3.0},
    ],
)
def test_simulate_moves_the_leader_and_the_formation_follows_as_in_the_twin(leader):
    """The continuous flow with the root on its trajectory ends where the sampled twin does
    (to the sampling's difference), converged after the stop."""
    from swarm.formation.simulate import simulate

    config = _config(
        leader=leader,
        initial={"positions": {1: [0.0, 0.0], 2: [1.0, 0.0], 3: [0.5, math.sqrt(3) / 2]}},
    )
    formation = Formation(config)
    flow = simulate(formation, formation.initial_positions(), 5.5)
    twin = run_twin([config], 5.5).positions(0)[-1]
    assert flow.converged[0]
    assert np.abs(flow.final_positions[0] - twin).max() < 2e-3
    assert np.abs(flow.final_positions[0, 0] - twin[0]).max() < 1e-5  # the leader, on its path
    assert np.hypot(*(twin[0] - [0.0, 0.0])) > 0.3  # it did move


def test_simulate_drives_the_leader_along_its_waypoints_at_their_speeds_and_the_formation_follows():
    """Each sample's root follows the legs from its own start as the bridge's `Trajectory`
    places it (a leg of length 0 takes no time), at each leg's speed; the formation follows,
    and the flow ends where the sampled twin does."""
    from swarm.formation.simulate import simulate

    legs = [{"to": [1.0, 0.0], "speed": 0.5}, {"to": [1.0, 0.0], "speed": 1.0}]
    legs.append({"to": [1.0, 0.8], "speed": 0.2})
    config = _config(
        leader={"start": 0.5, "waypoints": legs},
        initial={"positions": {1: [0.0, 0.0], 2: [1.0, 0.0], 3: [0.5, math.sqrt(3) / 2]}},
    )
    formation = Formation(config)
    root = formation.ids.index(1)
    p0 = np.repeat(formation.initial_positions(), 2, axis=0)
    p0[1] += [-0.5, 0.0]  # the second sample's leader starts 0.5 farther from the first stop
    times = np.linspace(0.0, 10.0, 201)
    flow = simulate(formation, p0, 10.0, times=times, record=True)
    for b, first_leg in ((0, 2.0), (1, 3.0)):  # 1.0 and 1.5 length at speed 0.5
        trajectory = Trajectory(config.leader, p0[b, root])
        assert trajectory.end == pytest.approx(0.5 + first_leg + 4.0)  # 0.8 at 0.2
        expected = np.array([trajectory.position(t) for t in times])
        assert np.abs(flow.trajectory[:, b, root] - expected).max() < 1e-5
        walked = np.hypot(*np.diff(flow.trajectory[:, b, root], axis=0).T) / np.diff(times)
        on_leg = (times[1:] > 0.5) & (times[1:] < 0.5 + first_leg)
        assert walked[on_leg] == pytest.approx(0.5, abs=1e-4)
        assert walked[times[1:] > trajectory.end + 0.05] == pytest.approx(0.0, abs=1e-6)
        followers = flow.trajectory[-1, b, [k for k in range(3) if k != root]]
        assert np.hypot(*(followers.mean(axis=0) - p0[b, root])) > 1.0  # they came along
    assert flow.converged.all()  # at rest behind the leader after its stop at t = 6.5, 7.0
    twin = run_twin([config], 10.0).positions(0)[-1]
    assert np.abs(flow.final_positions[0] - twin).max() < 2e-3
    assert np.abs(flow.final_positions[0, root] - [1.0, 0.8]).max() < 1e-5
