"""Laws by name (formation/laws.py): the built-in ones on every path that evaluates a law,
the config's `law:`, and users' laws loaded from a `swarm.laws` entry point."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from law_plugins import install_laws

from swarm.agent.law import agent_law, make_local_law
from swarm.formation.config import load_config, parse_config, with_overrides
from swarm.formation.errors import ConfigError
from swarm.formation.graph import Formation
from swarm.formation.law import LayeredLaw, distance_law, triangle_law
from swarm.formation.laws import (
    DISTANCE_ONLY,
    HIERARCHICAL,
    Law,
    LawError,
    distance_only_triangle,
    known_laws,
    law_by_name,
)
from swarm.formation.metrics import edge_errors
from swarm.formation.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper-fig1.yaml"
TRIANGLE = {"name": "tri", "d": 1.0, "K": 20.0, "triangles": [[1, 2, 3]]}


def paper(law: str = "hierarchical", **changes) -> Formation:
    return Formation(with_overrides(load_config(PAPER), law=law, **changes))


# --- the built-in laws ----------------------------------------------------------------


def test_without_law_the_config_runs_the_hierarchical_law():
    config = parse_config(TRIANGLE)
    assert config.law == "hierarchical"
    assert LayeredLaw(Formation(config)).law is HIERARCHICAL
    assert law_by_name("distance_only") is DISTANCE_ONLY
    assert known_laws()[:2] == ["hierarchical", "distance_only"]


def test_distance_only_is_the_triangle_law_without_its_area_term():
    rng = np.random.default_rng(4)
    r_i, r_j = rng.normal(size=(2, 50, 2))
    d_ki, d_kj, area = rng.uniform(0.5, 2, size=(3, 50))
    expected = triangle_law(r_i, r_j, d_ki, d_kj, area, 0.0, 1.3)
    got = distance_only_triangle(r_i, r_j, d_ki, d_kj, area, 20.0, 1.3)
    assert np.allclose(got, expected, rtol=1e-12, atol=1e-12)
    assert np.allclose(got, distance_law(r_i, d_ki, 1.3) + distance_law(r_j, d_kj, 1.3))


def test_the_mirror_image_is_an_equilibrium_of_distance_only_but_not_of_the_paper_law():
    # agent 3 with its parents at (0, 0), (1, 0): its target and that target's reflection
    up, down = np.array([0.5, np.sqrt(3) / 2]), np.array([0.5, -np.sqrt(3) / 2])
    area = np.sqrt(3) / 4
    for law, moves_down in ((DISTANCE_ONLY, False), (HIERARCHICAL, True)):
        at_target = law.triangle(-up, np.array([1.0, 0.0]) - up, 1.0, 1.0, area, 20.0, 1.0)
        at_mirror = law.triangle(-down, np.array([1.0, 0.0]) - down, 1.0, 1.0, area, 20.0, 1.0)
        assert np.allclose(at_target, 0.0, atol=1e-12)
        assert (np.linalg.norm(at_mirror) > 1.0) == moves_down


@pytest.mark.parametrize("law", ["hierarchical", "distance_only"])
@pytest.mark.parametrize("v_max", [None, 0.7])
def test_the_simulators_kernels_and_the_agents_compute_the_laws_own_functions(law, v_max):
    formation = paper(law, v_max=v_max)
    layered = LayeredLaw(formation)
    p = formation.initial_positions(6, 2)
    reference = layered(p)
    x = layered.to_rows(p)
    for compiled in (False, True):
        out = layered.batch(6, compiled=compiled)(x, np.empty_like(x))
        assert np.allclose(layered.from_rows(out), reference, rtol=1e-12, atol=1e-12)
    # each agent in its own frame: rotate the world by a random angle per agent
    config = formation.config
    the_law = law_by_name(law)
    rng = np.random.default_rng(0)
    for agent, role in formation.roles.items():
        c, s = np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a)
        world_to_local = np.array([[c, s], [-s, c]])
        rel = {nb: tuple(world_to_local @ (p[0, nb - 1] - p[0, agent - 1])) for nb in role.parents}
        fast = agent_law(config, role)(rel)
        slow = the_law.local(role, config.K, config.kappa, config.v_max)(rel)
        expected = world_to_local @ reference[0, agent - 1]
        assert np.allclose(fast, expected, rtol=1e-9, atol=1e-12)
        assert np.allclose(slow, expected, rtol=1e-9, atol=1e-12)


def test_the_default_agent_law_is_the_plain_float_code_unchanged():
    formation = paper()
    config = formation.config
    rel = {3: (0.3, 0.9), 2: (-0.7, 0.2)}
    role = formation.roles[5]
    assert agent_law(config, role)(rel) == make_local_law(role, config.K, config.kappa, None)(rel)


@pytest.mark.slow
def test_from_random_starts_distance_only_flips_and_the_paper_law_never_does():
    """docs/laws.md: the share of starts that end flipped, on a few of them."""
    starts = paper().initial_positions(12, 1)
    ends = {law: simulate(paper(law), starts, 20.0) for law in ("hierarchical", "distance_only")}
    flipped = {law: sum(1 for flips in r.flipped_triangles if flips) for law, r in ends.items()}
    assert flipped == {"hierarchical": 0, "distance_only": 12}
    given = simulate(paper(), starts[:2], 20.0, law=DISTANCE_ONLY)  # the config's law overridden
    assert np.allclose(given.final_positions, ends["distance_only"].final_positions[:2], atol=1e-12)
    assert ends["hierarchical"].converged.all()
    # distance-only gets every edge it steers by right: what it misses is the orientation
    # (and so the edge (8, 9) that no agent controls)
    steered = len(paper().control_edges)
    errors = edge_errors(paper(), ends["distance_only"].final_positions)[:, :steered]
    assert errors.max() < 0.01


# --- the config's law: and users' laws ------------------------------------------------


def test_an_unknown_law_is_one_config_error_naming_the_known_ones():
    with pytest.raises(ConfigError) as raised:
        parse_config({**TRIANGLE, "law": "fancy"})
    assert raised.value.lines == ["law: unknown law 'fancy' (known: hierarchical, distance_only)"]


@pytest.fixture
def user_laws(tmp_path, monkeypatch):
    root = install_laws(
        tmp_path,
        slow="tmp_laws:slow",
        number="tmp_laws:not_a_law",
        flat="tmp_laws:wrong_shape",
        missing="tmp_laws_gone:law",
    )
    monkeypatch.syspath_prepend(str(root))
    yield root
    sys.modules.pop("tmp_laws", None)


def test_a_users_law_loads_by_name_and_runs_in_the_simulator_and_the_agents(user_laws):
    assert "slow" in known_laws()
    config = parse_config({**TRIANGLE, "law": "slow"})
    formation = Formation(config)
    law = law_by_name("slow")
    assert isinstance(law, Law) and law.layered_K is None
    p = formation.initial_positions(5, 3)
    assert np.allclose(LayeredLaw(formation)(p), 0.5 * LayeredLaw(formation, law=HIERARCHICAL)(p))
    result = simulate(formation, p, 40.0)
    assert result.converged.all()
    rel = {1: (0.8, 0.3), 2: (-0.2, 0.9)}
    for agent in (2, 3):
        paper_law = make_local_law(formation.roles[agent], config.K, config.kappa, None)(rel)
        mine = agent_law(config, formation.roles[agent])(rel)
        assert np.allclose(mine, 0.5 * np.array(paper_law))


@pytest.mark.parametrize(
    "name, problem",
    [
        (
            "number",
            "law: entry point 'number' (tmp_laws:not_a_law) is a int, not a formation.laws.Law",
        ),
        ("flat", "law: 'flat': its triangle function returns shape () for inputs of shape (2,)"),
        ("missing", "law: cannot load 'missing' from tmp_laws_gone:law: ModuleNotFoundError"),
    ],
)
def test_a_broken_users_law_is_one_clear_config_error(user_laws, name, problem):
    with pytest.raises(ConfigError) as raised:
        parse_config({**TRIANGLE, "law": name})
    (line,) = raised.value.lines
    assert line.startswith(problem)
    with pytest.raises(LawError):
        law_by_name(name)


def test_a_recording_of_a_law_not_installed_here_still_reads():
    config = parse_config({**TRIANGLE, "law": "someone_elses"}, check_law=False)
    assert config.law == "someone_elses"
    assert json.loads(config.model_dump_json())["law"] == "someone_elses"


@pytest.mark.slow
def test_the_example_law_of_the_docs_loads_from_its_entry_point_and_forms_the_paper_shape(
    tmp_path, monkeypatch
):
    text = (ROOT / "docs" / "laws.md").read_text()
    code = text.split("```python\n", 1)[1].split("```", 1)[0]
    entry = text.split('[project.entry-points."swarm.laws"]\n', 1)[1].splitlines()[0]
    assert entry == 'bounded_area = "my_laws:bounded_area"'
    package = tmp_path / "my_laws"
    package.mkdir()
    (package / "__init__.py").write_text(code)
    info = tmp_path / "my_laws-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-laws\nVersion: 0.1\n")
    # what pip writes from that pyproject table (entry_points.txt has no quotes)
    (info / "entry_points.txt").write_text("[swarm.laws]\nbounded_area = my_laws:bounded_area\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        formation = paper("bounded_area")
        starts = formation.initial_positions(6, 1)
        assert simulate(formation, starts, 30.0).converged.all()
    finally:
        sys.modules.pop("my_laws", None)


def test_the_shipped_distance_only_config_is_the_paper_formation_with_that_law():
    shipped = load_config(ROOT / "configs" / "paper-fig1-distance-only.yaml")
    assert shipped.law == "distance_only"
    expected = with_overrides(load_config(PAPER), law="distance_only", name=shipped.name)
    assert shipped == expected


# --- the command line -------------------------------------------------------------------


def invoke(*args):
    from typer.testing import CliRunner

    from swarm.tools.cli.main import app

    return CliRunner().invoke(app, [str(a) for a in args])


def test_swarm_simulate_counts_flipped_samples_under_another_law(tmp_path):
    out = tmp_path / "run.json"
    result = invoke(
        "simulate", PAPER, "--samples", 3, "--seed", 1, "--law", "distance_only", "--out", out
    )
    assert result.exit_code == 3, result.output
    assert "(law distance_only; converged" in result.stdout.splitlines()[0]
    assert "  3 of 3 samples end with flipped triangles" in result.stdout
    report = json.loads(out.read_text())
    assert report["law"] == "distance_only" and report["flipped_samples"] == 3


@pytest.mark.slow
def test_swarm_simulate_draws_both_laws_side_by_side(tmp_path):
    plot = tmp_path / "both.png"
    result = invoke(
        "simulate", PAPER, "--t-end", 2, "--plot", plot, "--plot-compare", "distance_only"
    )
    assert result.exit_code == 3, result.output  # 2 s is too short for the paper's law
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "args, line",
    [
        (
            ("simulate", PAPER, "--law", "fancy"),
            "error: law: unknown law 'fancy' (known: hierarchical, distance_only)",
        ),
        (
            ("simulate", PAPER, "--plot-compare", "distance_only"),
            "error: --plot-compare: needs --plot",
        ),
        (
            ("plot-basin", PAPER, "-o", "x.png", "--law", "fancy"),
            "error: law: unknown law 'fancy' (known: hierarchical, distance_only)",
        ),
        (
            ("certify", ROOT / "configs" / "paper-fig1-distance-only.yaml"),
            "error: certify: certifies the gain K of the hierarchical law only; "
            f"{ROOT / 'configs' / 'paper-fig1-distance-only.yaml'} has law 'distance_only'",
        ),
    ],
)
def test_bad_law_arguments_are_one_line_and_exit_1(args, line):
    result = invoke(*args)
    assert result.exit_code == 1, result.output
    assert result.stderr.splitlines() == [line]
