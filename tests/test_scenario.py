"""The scenario's timeline without processes (formation/scenario.py): fault windows in the
fault seam and the twin, a sensor failure and a waypoint change in the twin, the twin's one
line on process events, the end-of-run check, `--set` list paths and the live view's marks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from swarm.formation.config import parse_config
from swarm.formation.faults_config import FaultsConfig, LinkRule
from swarm.formation.graph import Formation
from swarm.formation.scenario import duration_errors
from swarm.formation.twin import run_twin, unsupported
from swarm.sim_bridge.faults import FaultInjector
from swarm.tools.errors import UserError
from swarm.tools.sweep.axes import parse_set, set_fields

BASE = {
    "name": "t",
    "d": 1.0,
    "K": 20.0,
    "triangles": [[1, 2, 3]],
    "initial": {"positions": {1: [0.0, 0.0], 2: [1.2, 0.1], 3: [0.4, 1.0]}},
}


def _config(**sections):
    return parse_config({**BASE, **sections})


def _fates(injector, times):
    return [bool(injector.submit(2, "cmd", {"seq": k}, t)) for k, t in enumerate(times)]


def test_a_fault_window_takes_its_links_messages_on_a_stream_of_its_own():
    """Base loss p = 0.3 on agent 2's commands; a window [1, 2) with p = 1. Inside it every
    message is lost; outside, the fates are those of the same seam without the window (the
    base stream does not draw for the window's messages)."""
    faults = FaultsConfig(links=[LinkRule(agent=2, direction="cmd", loss={"p": 0.3})])
    window = (0, LinkRule(agent=2, direction="cmd", loss={"p": 1.0}), 1.0, 2.0)
    times = [k * 0.02 for k in range(150)]
    with_window = _fates(FaultInjector(faults, [1, 2, 3], seed=4, windows=[window]), times)
    inside = [ok for ok, t in zip(with_window, times) if 1.0 <= t < 2.0]
    assert inside and not any(inside)
    outside = [ok for ok, t in zip(with_window, times) if not 1.0 <= t < 2.0]
    plain = _fates(
        FaultInjector(faults, [1, 2, 3], seed=4), [t for t in times if not 1.0 <= t < 2.0]
    )
    assert outside == plain and not all(plain)


def test_the_twin_models_a_fault_window_a_blind_agent_and_a_waypoint_change():
    quiet = run_twin([_config()], 2.0).positions(0)
    blind = _config(scenario=[{"kind": "sensor", "at": 0.5, "duration": 0.4, "agent": 3}])
    held = run_twin([blind], 2.0)
    times, p = held.run_times(0), held.positions(0)
    window = (times >= 0.55) & (times < 0.9)  # its last command (0.48 s) is held till 0.5
    assert np.ptp(p[window, 2], axis=0).max() == 0.0  # agent 3 holds still
    assert not (p[:, 2] == quiet[:, 2]).all()
    cut = _config(  # every message lost: the watchdog zeroes the held commands after 0.1 s
        cmd_timeout=0.1,
        scenario=[{"kind": "fault", "at": 0.2, "duration": 0.5, "link": {"loss": {"p": 1.0}}}],
    )
    lost = run_twin([cut], 2.0).positions(0)
    window = (times >= 0.35) & (times < 0.7)
    assert (np.ptp(lost[window], axis=0) == 0).all()  # nothing arrives, nobody moves
    assert np.ptp(lost[times >= 0.7], axis=0).max() > 0  # and after it, they move again
    turn = _config(
        scenario=[{"kind": "waypoint", "at": 1.0, "waypoints": [{"to": [0.0, 0.5], "speed": 0.5}]}]
    )
    moved = run_twin([turn], 2.2)
    assert moved.positions(0)[-1, 0] == pytest.approx([0.0, 0.5])
    assert moved.verdict(0)["leader"]["start"] == 1.0


def test_the_twin_says_in_one_line_that_it_does_not_model_process_events():
    config = _config(scenario=[{"kind": "restart", "at": 1.0, "duration": 0.5, "agent": 2}])
    line = unsupported(config)
    assert line.startswith("scenario[0]: restart events are not modelled by the twin")
    with pytest.raises(ValueError, match="not modelled"):
        run_twin([config], 2.0)


def test_an_event_at_or_after_the_runs_end_is_one_line():
    config = _config(scenario=[{"kind": "kill", "at": 12, "agent": 2}])
    assert duration_errors(config, 10.0) == [
        "scenario[0].at: 12 is not before the run's end (--duration 10): the event would "
        "never happen"
    ]
    assert duration_errors(config, 20.0) == []


def test_set_paths_index_lists():
    assert parse_set("scenario.0.at=1,2") == ("scenario.0.at", [1.0, 2.0])
    data = {"scenario": [{"kind": "kill", "at": 1.0, "agent": 2}]}
    assert set_fields(data, (("scenario.0.at", 3.0),))["scenario"][0]["at"] == 3.0
    with pytest.raises(UserError, match=r"scenario has 1 entries \(no \[1\]\)"):
        set_fields(data, (("scenario.1.at", 3.0),))
    with pytest.raises(UserError, match="not a dotted config field"):
        parse_set("0.at=1")


def test_the_live_scene_writes_each_event_beside_its_agent():
    from swarm.sim_bridge.foxglove_scene import SceneEncoder
    from swarm.sim_bridge.scene_events import EventMarks

    formation = Formation(_config(scenario=[{"kind": "stop", "at": 1, "duration": 1, "agent": 2}]))
    marks = EventMarks(formation)
    p = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.8]])

    def texts():
        scene = json.loads(SceneEncoder(formation)(1.0, p, marks=marks))
        return [text["text"] for text in scene["entities"][0]["texts"]][3:]

    marks.note({"t": 1.0, "kind": "agent_stop", "index": 0, "agent": 2})
    assert texts() == ["stopped", "t = 1.00 s: scenario[0] agent_stop"]
    marks.note({"t": 2.0, "kind": "agent_continue", "index": 0, "agent": 2})
    assert texts() == ["t = 2.00 s: scenario[0] agent_continue"]


@pytest.mark.parametrize(
    "scenario, args, expected",
    [
        (
            [{"kind": "kill", "at": 12, "agent": 2}],
            ["up", "--lockstep", "--duration", "10"],
            "error: scenario[0].at: 12 is not before the run's end (--duration 10): the event "
            "would never happen",
        ),
        (
            [{"kind": "kill", "at": 1, "agent": 2}],
            ["up", "--hosts", "1"],
            "error: --hosts: not yet with the scenario's process events (one process per agent)",
        ),
        (
            [{"kind": "gust", "at": 1, "duration": 1}],
            ["simulate"],
            "error: scenario: not yet in swarm simulate",
        ),
        (
            [{"kind": "gust", "at": 1, "duration": 1}],
            [
                "sweep",
                "--lockstep",
                "--engine",
                "twin",
                "--duration",
                "2",
                "--set",
                "scenario.0.at=1,3",
            ],
            "error: scenario[0].at: 3 is not before the run's end (--duration 2): the event would "
            "never happen (with scenario.0.at=3.0)",
        ),
    ],
)
def test_bad_scenario_input_at_the_command_line_is_one_line(tmp_path, scenario, args, expected):
    """Refused before any process starts (swarm up checks its flags first)."""
    import yaml
    from typer.testing import CliRunner

    from swarm.tools.cli.main import app

    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump({**BASE, "scenario": scenario}))
    verb, *rest = args
    extra = ["--out", str(tmp_path / "sweep")] if verb == "sweep" else []
    result = CliRunner().invoke(app, [verb, str(path), *rest, *extra])
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    (line,) = result.output.strip().splitlines()
    assert line.startswith(expected), line
