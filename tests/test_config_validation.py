"""`swarm validate`: every violation is one `place: problem` line on stderr, exit 1.

Each case is a small config that breaks exactly one rule (or, where one mistake
necessarily breaks two rules, both lines are expected).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from swarm.formation.config import load_config, parse_config, with_overrides
from swarm.formation.errors import ConfigError
from swarm.tools.cli.main import app

ROOT = Path(__file__).resolve().parents[1]
BASE = {"name": "t", "d": 1.0, "K": 20.0, "triangles": [[1, 2, 3]]}
PAPER = yaml.safe_load((ROOT / "configs" / "paper-fig1.yaml").read_text())


def validate(tmp_path: Path, document) -> tuple[int, list[str], str]:
    path = tmp_path / "f.yaml"
    path.write_text(document if isinstance(document, str) else yaml.safe_dump(document))
    result = CliRunner().invoke(app, ["validate", str(path)])
    return result.exit_code, result.stderr.splitlines(), result.stdout


CASES = {
    "a parent not yet placed": (
        {**BASE, "triangles": [[1, 2, 3], [3, 4, 5], [3, 5, 4]]},
        ["triangles[1]: agent 5 joins agent 4, which is not yet placed"],
    ),
    "both parents not yet placed": (
        {**BASE, "triangles": [[1, 2, 3], [4, 5, 6], [1, 2, 4], [4, 2, 5]]},
        ["triangles[1]: agent 6 joins agent 4 and agent 5, which are not yet placed"],
    ),
    "parents not adjacent": (
        {**PAPER, "triangles": PAPER["triangles"][:6] + [[4, 9, 7]], "extra_edges": []},
        ["triangles[6]: agent 7 joins agents 4 and 9, which are not adjacent"],
    ),
    "an agent added twice": (
        {**BASE, "triangles": [[1, 2, 3], [3, 2, 4], [3, 2, 4]]},
        ["triangles[2]: agent 4 is added twice (first in triangles[1])"],
    ),
    "missing ids": (
        {**BASE, "triangles": [[1, 2, 3], [3, 2, 5]]},
        ["triangles: agent ids must run 1..5 with none missing; missing 4"],
    ),
    "ids far from consecutive": (
        {**BASE, "triangles": [[1, 2, 3], [3, 2, 10**12]]},
        ["triangles: agent ids must run 1..1000000000000 with none missing; "
         "missing 4, 5, 6, 7, 8, 9, 10, 11, 12, 13 (999999999996 in all)"],
    ),
    "an id below 1": (
        {**BASE, "triangles": [[0, 1, 2]]},
        ["triangles[0]: agent id 0 is not positive (ids run 1..n)"],
    ),
    "a triangle with a repeated agent": (
        {**BASE, "triangles": [[1, 2, 3], [3, 2, 3]]},
        ["triangles[1]: a triangle needs three different agents, got [3, 2, 3]"],
    ),
    "a degenerate target triangle": (
        {**BASE, "target": {1: [0, 0], 2: [1, 0], 3: [2, 0]}},
        ["triangles[0]: target triangle (1, 2, 3) is degenerate (zero area)"],
    ),
    "a clockwise target triangle": (
        {**BASE, "target": {1: [0, 0], 2: [1, 0], 3: [0.5, -0.8]}},
        ["triangles[0]: target triangle (1, 2, 3) is clockwise; its signed area must be positive "
         "(swap i and j, or fix the target)"],
    ),
    "coinciding target agents": (
        {**BASE, "triangles": [[1, 2, 3], [1, 2, 4]]},
        ["target: agents 3 and 4 coincide"],
    ),
    "a target that misses an agent": (
        {**BASE, "target": {1: [0, 0], 2: [1, 0]}},
        ["target: missing agent 3"],
    ),
    "a target for an unknown agent": (
        {**BASE, "target": {1: [0, 0], 2: [1, 0], 3: [0.5, 0.8], 7: [5, 5]}},
        ["target: unknown agent 7"],
    ),
    "d = 0": ({**BASE, "d": 0}, ["d: Input should be greater than 0"]),
    "d < 0": ({**BASE, "d": -1.5}, ["d: Input should be greater than 0"]),
    "d infinite": ({**BASE, "d": float("inf")}, ["d: Input should be a finite number"]),
    "K = 0": ({**BASE, "K": 0}, ["K: Input should be greater than 0"]),
    "K < 0": ({**BASE, "K": -20}, ["K: Input should be greater than 0"]),
    "an unknown key": ({**BASE, "colour": "red"}, ["colour: unknown key"]),
    "an unknown nested key": ({**BASE, "initial": {"sed": 3}}, ["initial.sed: unknown key; did you mean 'seed'?"]),
    "a misspelt key": ({**BASE, "trianlges": [[1, 2, 3]]}, ["trianlges: unknown key; did you mean 'triangles'?"]),
    "a misspelt key in a section": (
        {**BASE, "faults": {"links": [{"agent": 1, "dely": {"ms": 5}}]}},
        ["faults.links[0].dely: unknown key; did you mean 'delay'?"],
    ),
    "a triangle of agents not yet placed": (
        {**BASE, "triangles": [[1, 2, 3], [4, 5, 6]]},
        ["triangles[1]: agent 6 joins agent 4 and agent 5, which are not yet placed"],
    ),
    "a triangle with two agents": ({**BASE, "triangles": [[1, 2]]}, ["triangles[0][2]: Field required"]),
    "no triangles": ({**BASE, "triangles": []}, ["triangles: List should have at least 1 item after validation, not 0"]),
    "an extra edge to nobody": ({**BASE, "extra_edges": [[1, 4]]}, ["extra_edges[0]: agent 4 is not in any triangle"]),
    "an extra edge already controlled": (
        {**BASE, "extra_edges": [[2, 1]]},
        ["extra_edges[0]: (2, 1) is already an edge of the triangles"],
    ),
    "an extra edge listed twice": (
        {**PAPER, "extra_edges": [[8, 9], [9, 8]]},
        ["extra_edges[1]: (9, 8) is listed twice (first in extra_edges[0])"],
    ),
    "an initial box upside down": (
        {**BASE, "initial": {"box": [0, 0, -1, 1]}},
        ["initial: box must be [x_min, y_min, x_max, y_max] with max > min"],
    ),
    "a key with a newline": ({**BASE, "a\nb": 1}, ["a\\nb: unknown key"]),
    "not a mapping": ("- 1\n- 2\n", ["{path}: expected a mapping of config fields"]),
    "broken YAML": ("name: [t\n", ["{path}:2: expected ',' or ']', but got '<stream end>'"]),
}  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("document, expected", CASES.values(), ids=CASES.keys())
def test_validate_reports_each_violation_as_one_line_and_exits_1(tmp_path, document, expected):
    code, lines, stdout = validate(tmp_path, document)
    path = tmp_path / "f.yaml"
    assert code == 1
    assert lines == ["error: " + line.format(path=path) for line in expected]
    assert stdout == ""


def test_validate_lists_every_problem_of_a_config_at_once(tmp_path):
    code, lines, _ = validate(tmp_path, {**BASE, "d": 0, "K": -1, "colour": 1})
    assert code == 1
    assert lines == ["error: d: Input should be greater than 0", "error: K: Input should be greater than 0",
                     "error: colour: unknown key"]  # fmt: skip


@pytest.mark.parametrize("name", ["paper-fig1.yaml", "triangle.yaml"])
def test_the_shipped_configs_validate(name):
    result = CliRunner().invoke(app, ["validate", str(ROOT / "configs" / name)])
    assert result.exit_code == 0, result.output
    assert result.stdout.strip().endswith("cliques)")


def test_the_paper_config_has_the_papers_graph():
    from swarm.formation.graph import Formation

    formation = Formation(load_config(ROOT / "configs" / "paper-fig1.yaml"))
    assert formation.n == 10 and len(formation.edges) == 18
    assert formation.config.K == 20
    assert [list(t) for t in formation.triangles] == [
        [1, 2, 3], [3, 2, 5], [5, 2, 4], [3, 5, 6], [5, 4, 8], [6, 5, 9], [8, 4, 7], [6, 9, 10]
    ]  # fmt: skip
    # section II's clique list, as sets of agents
    assert {frozenset(c) for c in formation.cliques} == {
        frozenset(c) for c in [(1, 2, 3), (2, 3, 5), (2, 4, 5), (3, 5, 6), (4, 7, 8), (4, 5, 8),
                               (5, 8, 9), (5, 6, 9), (6, 9, 10)]
    }  # fmt: skip
    assert all(formation.clique_areas > 0)
    assert sorted(r.agent for r in formation.roles.values() if r.kind == "triangle") == list(
        range(3, 11)
    )


def test_with_overrides_validates_the_new_value():
    config = parse_config(BASE)
    assert with_overrides(config, K=1.4).K == 1.4
    with pytest.raises(ConfigError) as caught:
        with_overrides(config, K=-1)
    assert caught.value.lines == ["K: Input should be greater than 0"]
