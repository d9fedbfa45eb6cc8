"""Configs that gave a traceback, or ran for minutes, instead of one line (issue 26)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from swarm.tools.cli.main import app

GOOD = "name: tri\nd: 1.0\nK: 20\ntriangles: [[1, 2, 3]]\n"


def one_line_errors(*args) -> list[str]:
    result = CliRunner().invoke(app, [str(a) for a in args])
    assert result.exit_code == 1, result.output
    assert isinstance(result.exception, SystemExit), repr(result.exception)  # not a crash
    lines = result.output.strip().splitlines()
    assert lines and all(line.startswith("error: ") for line in lines), lines
    return lines


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "verb",
    [["validate"], ["simulate", "--samples", "2"], ["up", "--lockstep"], ["secure", "init"]],
    ids=lambda verb: verb[0],
)
def test_a_huge_edge_length_is_one_line_in_every_verb(tmp_path, verb):
    config = write(tmp_path, GOOD.replace("d: 1.0", "d: 1.0e155"))  # d**2 overflowed
    args = [*verb, config]
    if verb[0] == "secure":
        args = ["secure", "init", config, "--out", tmp_path / "out"]
    assert one_line_errors(*args) == ["error: d: Input should be less than or equal to 1000000"]


def test_yaml_nested_a_thousand_levels_deep_is_one_line(tmp_path):
    config = write(tmp_path, GOOD + "x: " + "[" * 1000 + "]" * 1000 + "\n")
    assert one_line_errors("validate", config) == [f"error: {config}: nested too deeply"]


def test_a_key_given_twice_is_refused_with_its_line(tmp_path):
    config = write(tmp_path, GOOD + "K: 3\n")
    assert one_line_errors("validate", config) == [
        f"error: {config}:5: duplicate key 'K' (first on line 3)"
    ]
    nested = write(tmp_path, GOOD + "target:\n  1: [0, 0]\n  2: [1, 0]\n  1: [0, 1]\n")
    assert one_line_errors("validate", nested) == [
        f"error: {nested}:8: duplicate key 1 (first on line 6)"
    ]


def test_problems_past_the_hundredth_are_counted_not_listed(tmp_path):
    config = write(tmp_path, GOOD.replace("[[1, 2, 3]]", "[[1, 2, 3]" + ", [1, 2, 3]" * 150 + "]"))
    lines = one_line_errors("validate", config)
    assert len(lines) == 101
    assert lines[0] == "error: triangles[1]: agent 3 is added twice (first in triangles[0])"
    assert lines[-1] == "error: ... and 50 more problems (the first 100 shown)"


def test_a_config_file_past_the_size_bound_is_refused_unread(tmp_path):
    from swarm.formation.config_loading import MAX_CONFIG_BYTES

    config = write(tmp_path, GOOD + "#" * MAX_CONFIG_BYTES + "\n")
    assert one_line_errors("validate", config) == [
        f"error: {config}: larger than 8 MiB; not a config this reads"
    ]


TRIANGLE = Path(__file__).resolve().parents[1] / "configs" / "triangle.yaml"


def test_more_hosts_than_agents_is_refused(tmp_path):
    assert one_line_errors("up", TRIANGLE, "--hosts", "7") == [
        "error: --hosts: 7 hosts for 3 agents; at most one host per agent"
    ]


def test_a_record_path_that_cannot_be_written_is_refused_before_anything_starts(tmp_path):
    (tmp_path / "file").write_text("")
    assert one_line_errors("up", TRIANGLE, "--record", tmp_path) == [
        f"error: --record {tmp_path}: is a directory; give a file name"
    ]
    inside_a_file = tmp_path / "file" / "runs" / "run.mcap"
    assert one_line_errors("up", TRIANGLE, "--record", inside_a_file) == [
        f"error: --record {inside_a_file}: {tmp_path / 'file'} is not a directory"
    ]


@pytest.mark.parametrize("flag", ["--agent-cmd", "--agent-cmd-for"])
def test_compose_v1_with_your_own_agents_needs_a_file_and_then_writes_beside_it(tmp_path, flag):
    """Compose v1 has no inline configs (the KeyError of issue 26): the agents' JSON
    config is written beside the compose file, so without -o it is one line, exit 1."""
    template = "python3 agent.py --id {id}" if flag == "--agent-cmd" else "3=python3 agent.py"
    lines = one_line_errors("compose", TRIANGLE, "--compat", "v1", flag, template)
    assert len(lines) == 1 and lines[0].startswith("error: --compat v1 with --agent-cmd: give -o")
    out = tmp_path / "compose.yaml"
    result = CliRunner().invoke(
        app, ["compose", str(TRIANGLE), "--compat", "v1", flag, template, "-o", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert out.exists() and (tmp_path / "compose.formation-json.json").exists()
