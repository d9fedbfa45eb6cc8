"""Laws in real agent processes (`swarm up --lockstep`): distance-only control ends with
flipped triangles where the paper's law does not, from the same start, and a user's law
registered through a `swarm.laws` entry point runs in the agents and the simulator."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import yaml
from law_plugins import install_laws

import harness
from harness import CONFIGS
from swarm.formation.config import load_config, with_overrides
from swarm.formation.graph import Formation
from swarm.formation.simulate import simulate

pytestmark = pytest.mark.network

PAPER = CONFIGS / "paper-fig1.yaml"
TRIANGLE = CONFIGS / "triangle.yaml"


def with_law(tmp_path, source, law: str):
    config = yaml.safe_load(source.read_text())
    config["law"] = law
    path = tmp_path / f"{source.stem}-{law}.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def up(*args, env=None):
    result = harness.run_swarm("up", *map(str, args), "--lockstep", "--json", timeout=120, env=env)
    assert result.stdout.strip(), result.stderr
    return result.returncode, json.loads(result.stdout.strip().splitlines()[-1])


def flipped_offline(law: str, t_end: float) -> set[tuple[int, ...]]:
    formation = Formation(with_overrides(load_config(PAPER), law=law))
    result = simulate(formation, formation.initial_positions(1), t_end)
    return {tuple(c) for c in result.flipped_triangles[0]}


@pytest.mark.slow
def test_distance_only_agents_end_flipped_and_the_paper_laws_do_not_from_the_same_start(tmp_path):
    # the paper formation from its config's start (initial.seed 1), as in docs/laws.md
    code, verdict = up(with_law(tmp_path, PAPER, "distance_only"), "--duration", 10)
    assert code == 3 and not verdict["converged"]
    flipped = {tuple(c) for c in verdict["flipped_cliques"]}
    assert flipped and flipped == flipped_offline("distance_only", 10.0)
    assert verdict["final_max_edge_error"] is not None

    code, verdict = up(with_law(tmp_path, PAPER, "hierarchical"), "--until-converged")
    assert code == 0 and verdict["converged"]
    assert verdict["flipped_cliques"] == [] and flipped_offline("hierarchical", 20.0) == set()


@pytest.mark.slow
def test_agents_and_the_simulator_load_a_users_law_from_its_entry_point(tmp_path):
    plugins = install_laws(tmp_path, mirrored="tmp_laws:mirrored")
    path = os.pathsep.join(filter(None, [str(plugins), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "PYTHONPATH": path}
    config = with_law(tmp_path, TRIANGLE, "mirrored")
    # the triangle's start converges under the paper's law; the mirrored law turns it over
    code, verdict = up(config, "--duration", 6, env=env)
    assert code == 3 and verdict["flipped_cliques"] == [[1, 2, 3]]
    assert verdict["final_max_edge_error"] < 0.01
    code, verdict = up(TRIANGLE, "--duration", 6)
    assert code == 0 and verdict["flipped_cliques"] == []

    out = tmp_path / "offline.json"
    result = harness.run_swarm("simulate", config, "--t-end", 6, "--out", out, env=env)
    assert result.returncode == 3, result.stderr
    report = json.loads(out.read_text())
    assert report["law"] == "mirrored" and report["flipped_triangles"] == [[[1, 2, 3]]]
    assert np.max(report["max_edge_error"]) < 0.01


def test_an_unknown_law_stops_swarm_up_with_one_line_before_anything_starts(tmp_path):
    config = with_law(tmp_path, TRIANGLE, "fancy")
    result = harness.run_swarm("up", config, "--lockstep", timeout=60)
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        "error: law: unknown law 'fancy' (known: hierarchical, distance_only)"
    ]
