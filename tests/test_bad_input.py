"""Bad input at the command line: one `error: ...` line per problem, exit 1, no traceback."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from tools.cli import app

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = yaml.safe_load((ROOT / "configs" / "triangle.yaml").read_text())


def invoke(*args: str):
    return CliRunner().invoke(app, [str(a) for a in args])


def error_lines(result) -> list[str]:
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    lines = result.output.strip().splitlines()
    assert all(line.startswith("error: ") for line in lines), lines
    return lines


def write(tmp_path: Path, document, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(document if isinstance(document, str) else yaml.safe_dump(document))
    return path


@pytest.mark.parametrize(
    "document, expected",
    [
        ("name: [unclosed\n", ["bad.yaml:2: expected ',' or ']', but got '<stream end>'"]),
        ("- just\n- a list\n", ["bad.yaml: expected a mapping of config fields"]),
        ({**TRIANGLE, "Kappa": 2}, ["Kappa: unknown key"]),
        ({**TRIANGLE, "faults": {"links": [{"loss": {"p": 2}}]}}, ["faults.links[0].loss.p: must be in [0, 1]"]),
        (
            {**TRIANGLE, "faults": {"links": [{"agent": 4}], "outages": [{"agent": 2, "kind": "deaf", "start": 3, "end": 1}]}},
            ["faults.outages[0]: end must be after start"],
        ),
        ({**TRIANGLE, "faults": {"links": [{"agent": 4}]}}, ["faults.links[0].agent: no agent 4 in this formation"]),
        ({**TRIANGLE, "faults": {"outages": [{"agent": 1, "kind": "deaf", "start": 0, "end": 1, "why": 1}]}},
         ["faults.outages[0].why: unknown key"]),
    ],
)
def test_a_bad_config_is_reported_one_line_per_problem(tmp_path, document, expected):
    lines = error_lines(invoke("validate", write(tmp_path, document)))
    assert [line.removeprefix("error: ").replace(str(tmp_path) + "/", "") for line in lines] == expected


def test_a_missing_config_file_is_one_line(tmp_path):
    (line,) = error_lines(invoke("validate", tmp_path / "nope.yaml"))
    assert line == f"error: {tmp_path / 'nope.yaml'}: cannot read (No such file or directory)"


@pytest.mark.parametrize(
    "args, expected",
    [
        (["frobnicate"], "error: swarm: No such command 'frobnicate'."),
        (["validate"], "error: swarm validate: Missing argument 'config'."),
        (["validate", "configs/triangle.yaml", "--strict"], "error: swarm validate: No such option: --strict"),
        (["sweep", "configs/triangle.yaml", "--out", "x", "--jobs", "two"], "error: swarm sweep: Invalid value for '--jobs'"),
    ],
)
def test_a_usage_error_is_one_line_and_exit_1(args, expected):
    (line,) = error_lines(invoke(*args))
    assert line.startswith(expected), line
