"""Sensing, dynamics and disturbances through real `swarm up --lockstep` runs and their MCAPs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

import harness
from swarm.tools.recording.reader import read_run

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = ROOT / "configs" / "triangle.yaml"
PAPER = ROOT / "configs" / "paper-fig1.yaml"

pytestmark = [pytest.mark.network, pytest.mark.slow]


def _config(tmp_path: Path, base: Path, name: str, **sections) -> Path:
    data = yaml.safe_load(base.read_text())
    data.update(sections)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _up(config: Path, *args, record: Path | None = None, timeout: float = 120.0) -> dict:
    extra = ["--record", record] if record is not None else []
    result = harness.run_swarm("up", config, "--lockstep", "--json", *extra, *args, timeout=timeout)
    assert result.returncode in (0, 3), result.stderr
    return json.loads(result.stdout)


@pytest.mark.timeout(240)
def test_steady_error_grows_with_sensor_noise():
    medians = []
    for sigma in (0.005, 0.02, 0.08):
        # 8 s: over the last 2 s the noiseless triangle is within 0.01 % (the noise floor dominates)
        verdict = _up(TRIANGLE, "--duration", "8", "--seed", "1", "--noise", str(sigma))
        assert verdict["sensor_samples"] == 400 and verdict["stopped_by"] == "duration"
        medians.append(verdict["steady_error"]["median"])
    assert medians[0] < medians[1] < medians[2], medians
    # roughly linear at small sigma: 4x the noise gives 2x to 8x the error
    assert 2.0 < medians[1] / medians[0] < 8.0 and 2.0 < medians[2] / medians[1] < 8.0, medians


@pytest.mark.timeout(240)
def test_quantisation_and_a_slower_sensor_do_what_docs_realism_says(tmp_path):
    coarse = _config(tmp_path, TRIANGLE, "coarse", sensing={"quantization": 0.05})
    verdict = _up(coarse, "--duration", "4", "--seed", "1")
    assert not verdict["converged"] and 0.01 < verdict["steady_error"]["median"] < 0.04
    slower = _config(tmp_path, TRIANGLE, "slower", sensing={"sensor_hz": 25})
    verdict = _up(slower, "--duration", "4", "--seed", "1")
    assert verdict["converged"] and verdict["sensor_samples"] == 100  # every other tick
    slowest = _config(tmp_path, TRIANGLE, "slowest", sensing={"sensor_hz": 10})
    verdict = _up(slowest, "--duration", "4", "--seed", "1")
    assert not verdict["converged"] and verdict["sensor_samples"] == 40
    assert (
        verdict["final_max_edge_error"] is None or verdict["final_max_edge_error"] > 1.0
    )  # diverged


@pytest.mark.timeout(240)
def test_a_frame_rotation_bias_leaves_the_lockstep_trajectory_unchanged(tmp_path):
    biased = _config(
        tmp_path, TRIANGLE, "biased", sensing={"bias": {"frame_deg": 40.0, "frame_sigma_deg": 30.0}}
    )
    plain, turned = tmp_path / "plain.mcap", tmp_path / "turned.mcap"
    _up(TRIANGLE, "--duration", "3", "--seed", "1", record=plain)
    _up(biased, "--duration", "3", "--seed", "1", record=turned)
    a, b = read_run(plain, agent_messages=True), read_run(turned, agent_messages=True)
    assert np.array_equal(a.times, b.times)
    assert np.max(np.abs(a.positions - b.positions)) < 1e-9
    assert np.max(np.abs(a.positions[-1] - a.positions[0])) > 0.1  # the formation did move
    # what the agents measured did turn: agent 3's first view of agent 1 differs
    assert not np.allclose(a.sense[3][0]["rel"]["1"], b.sense[3][0]["rel"]["1"], atol=1e-3)


@pytest.mark.timeout(240)
def test_agents_out_of_range_hold_still_and_are_counted_and_the_run_ends_cleanly(tmp_path):
    record = tmp_path / "range.mcap"
    # every follower's parents start farther than 0.5: nobody may move
    verdict = _up(TRIANGLE, "--duration", "2", "--range", "0.5", record=record)
    assert verdict["exit_status"] == 3 and verdict["stopped_by"] == "duration"
    assert verdict["agents_alive"] == 3 and verdict["agents_out_of_range"] == [2, 3]
    assert verdict["out_of_range_ticks"] == 2 * 100
    run = read_run(record)
    assert np.array_equal(run.positions[-1], run.positions[0])
    # agent 3 alone lacks a parent (agent 2, 3.55 away) at the start of a range-3 run
    record = tmp_path / "range3.mcap"
    verdict = _up(TRIANGLE, "--duration", "3", "--range", "3.0", record=record)
    assert verdict["agents_out_of_range"] == [3]
    blind = verdict["per_agent"]["3"]["out_of_range_ticks"]
    run = read_run(record, agent_messages=True)
    unseen = [record for record in run.sense[3] if record.get("unseen")]
    assert 0 < blind == len(unseen) < 150
    assert np.array_equal(run.positions[blind, 2], run.positions[0, 2])  # held still while blind
    assert not np.array_equal(run.positions[blind, 1], run.positions[0, 1])  # agent 2 moved
    assert not np.array_equal(run.positions[-1, 2], run.positions[0, 2])  # 3 moves once it sees 2
    assert max(status.get("blind_ticks", 0) for status in run.status if status["id"] == 3) == blind


@pytest.mark.timeout(240)
def test_measurement_error_statistics_match_the_configured_sensor(tmp_path):
    sigma, offset, p, size = 0.02, [0.03, -0.01], 0.05, 2.0
    config = _config(
        tmp_path,
        TRIANGLE,
        "sensor",
        sensing={
            "noise": {"sigma": sigma},
            "bias": {"offset": offset},
            "outliers": {"p": p, "size": size},
        },
    )
    record = tmp_path / "sensor.mcap"
    _up(config, "--duration", "5", "--seed", "2", "--tolerance", "0.2", record=record)
    result = harness.run_swarm("analyze", record, "--json", "--tolerance", "0.2")
    assert result.returncode in (0, 3), result.stderr
    report = json.loads(result.stdout)
    assert report["matches_recorded_verdict"] is True
    error = report["measurement_error"]
    n = error["measurements"]
    assert n == 3 * 250  # agent 2 measures one neighbour, agent 3 two, at every tick
    inliers = n * (1 - error["outlier_rate"])
    assert abs(error["outlier_rate"] - p) < 4 * math.sqrt(p * (1 - p) / n)
    assert np.allclose(error["mean"], offset, atol=4 * sigma / math.sqrt(inliers))
    assert np.allclose(error["std"], sigma, rtol=4 / math.sqrt(2 * inliers))


@pytest.mark.timeout(240)
def test_sensor_draws_are_the_same_in_wall_clock_and_lockstep_and_two_lockstep_runs_agree(tmp_path):
    config = _config(tmp_path, TRIANGLE, "noisy", sensing={"noise": {"sigma": 0.05}})
    one, two, wall = tmp_path / "one.mcap", tmp_path / "two.mcap", tmp_path / "wall.mcap"
    _up(config, "--duration", "2", "--seed", "4", record=one)
    _up(config, "--duration", "2", "--seed", "4", record=two)
    result = harness.run_swarm(
        "up", config, "--duration", "2", "--seed", "4", "--json", "--record", wall, timeout=120
    )
    assert result.returncode in (0, 3), result.stderr
    a, b, w = (read_run(path, agent_messages=True) for path in (one, two, wall))
    assert np.array_equal(a.positions, b.positions)

    def errors(run):
        return {
            (r["seq"], nb): np.subtract(r["rel"][nb], r["true_rel"][nb])
            for r in run.sense[3]
            for nb in r["rel"]
        }

    lock, clock = errors(a), errors(w)
    common = sorted(set(lock) & set(clock))
    assert len(common) > 100
    assert all(np.allclose(lock[key], clock[key], atol=1e-12) for key in common)


@pytest.mark.timeout(300)
@pytest.mark.parametrize(
    "name, v_max, plant",
    [
        ("unicycle", None, {"model": "unicycle", "l": 0.2, "v_max": 2.0, "w_max": 6.0}),
        ("double", 2.0, {"model": "double_integrator", "k_v": 10.0, "a_max": 5.0}),
        ("lag", None, {"model": "first_order", "tau": 0.1}),
    ],
)
def test_robots_with_dynamics_converge_on_the_paper_formation(tmp_path, name, v_max, plant):
    config = _config(tmp_path, PAPER, name, plant=plant, v_max=v_max)
    record = tmp_path / f"{name}.mcap"
    verdict = _up(config, "--duration", "20", "--until-converged", record=record, timeout=200)
    assert verdict["converged"] and verdict["flipped_cliques"] == [], verdict
    run = read_run(record)
    assert run.message_counts.get("/plant", 0) == verdict["samples"]
    from mcap.reader import make_reader

    with open(record, "rb") as handle:
        reader = make_reader(handle)
        last_plant = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/plant"])][-1]
    agents = last_plant["agents"]
    assert last_plant["model"] == plant["model"] and set(agents) == {str(a) for a in range(1, 11)}
    if name == "unicycle":
        assert all(abs(row["v"]) <= 2.0 and abs(row["w"]) <= 6.0 for row in agents.values())
        with open(record, "rb") as handle:
            scene = next(
                json.loads(m.data)
                for _, _, m in make_reader(handle).iter_messages(topics=["/scene"])
            )
        colours = [line["color"] for line in scene["entities"][0]["lines"]]
        assert {"r": 1.0, "g": 0.45, "b": 0.0, "a": 1.0} in colours  # the heading lines
        _measures_in_its_turning_body_frame(record)
    else:
        assert all(len(row["velocity"]) == 2 for row in agents.values())


def _measures_in_its_turning_body_frame(record: Path) -> None:
    """Agent 2's measurement of agent 1 is p1 - p2 turned by minus agent 2's heading then."""
    from mcap.reader import make_reader

    run = read_run(record, agent_messages=True)
    with open(record, "rb") as handle:
        reader = make_reader(handle)
        headings = {
            round(json.loads(m.data)["t"], 9): json.loads(m.data)["agents"]["2"]["heading"]
            for _, _, m in reader.iter_messages(topics=["/plant"])
        }
    rows = {round(t, 9): i for i, t in enumerate(run.times)}
    checked, turned = 0, []
    for sense in run.sense[2]:
        t = round(sense["t"], 9)
        if t not in rows or t not in headings:
            continue
        theta = headings[t]
        world = run.positions[rows[t], 0] - run.positions[rows[t], 1]
        c, s = math.cos(theta), math.sin(theta)
        body = (c * world[0] + s * world[1], -s * world[0] + c * world[1])
        assert np.allclose(sense["rel"]["1"], body, atol=1e-9)
        checked += 1
        turned.append(theta)
    assert checked > 100 and max(turned) - min(turned) > 0.1  # and the frame did turn


@pytest.mark.timeout(240)
def test_a_drift_field_is_applied_and_recorded(tmp_path):
    drift = [0.2, -0.1]
    config = _config(tmp_path, TRIANGLE, "drift", disturbance={"drift": drift, "random_walk": 0.05})
    record = tmp_path / "drift.mcap"
    verdict = _up(config, "--duration", "3", "--seed", "1", record=record)
    run = read_run(record)
    assert run.message_counts["/plant"] == verdict["samples"]
    # the leader commands nothing: it moves with the drift (plus the walk) alone
    moved = run.positions[-1, 0] - run.positions[0, 0]
    assert np.allclose(moved, np.multiply(drift, 3.0), atol=0.15)
    from mcap.reader import make_reader

    with open(record, "rb") as handle:
        records = [
            json.loads(m.data) for _, _, m in make_reader(handle).iter_messages(topics=["/plant"])
        ]
    walk = np.array(records[-1]["agents"]["1"]["disturbance"]) - drift
    assert 0 < np.linalg.norm(walk) < 1.0


@pytest.mark.timeout(300)
def test_a_sweep_over_noise_runs_each_sigma_and_maps_delay_by_sigma(tmp_path):
    out = tmp_path / "sweep"
    result = harness.run_swarm(
        "sweep",
        TRIANGLE,
        "--noise",
        "0,0.05",
        "--delay-ms",
        "0",
        "--drop",
        "0",
        "--lockstep",
        "--duration",
        "3",
        "--jobs",
        "2",
        "--out",
        out,
        "--no-progress",
        "--tolerance",
        "0.05",
        timeout=240,
    )
    assert result.returncode == 0, result.stderr
    rows = {
        row["sensing.noise.sigma"]: row
        for row in json.loads((out / "results.json").read_text())["cells"]
    }
    assert set(rows) == {0.0, 0.05} and all(row["errors"] == 0 for row in rows.values())
    assert rows[0.05]["median_steady_error"] > 2 * rows[0.0]["median_steady_error"]
    written = yaml.safe_load((out / "configs" / "K20_sensing.noise.sigma0.05_r0.yaml").read_text())
    assert written["sensing"]["noise"]["sigma"] == 0.05
    assert (out / "heatmap_K20_drop0_sensing.noise.sigma.png").stat().st_size > 10_000
    assert (out / "results.csv").read_text().startswith("sensing.noise.sigma,K,")
