"""Bad flags of the runtime verbs (`swarm up`, `swarm bridge`, `swarm agent`): one line, exit 1,
before any process or network is started."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from swarm.tools.cli.main import app

TRIANGLE = str(Path(__file__).resolve().parents[1] / "configs" / "triangle.yaml")


@pytest.mark.slow
@pytest.mark.parametrize("verb", ["up", "bridge"])
@pytest.mark.parametrize(
    "flags, line",
    [
        (["--drop", "1.5"], "error: --drop: 1.5 must be in [0, 1]"),
        (["--drop", "-0.1"], "error: --drop: -0.1 must be in [0, 1]"),
        (["--delay-ms", "-5"], "error: --delay-ms: -5 must be a finite number >= 0"),
        (["--delay-ms", "inf"], "error: --delay-ms: inf must be a finite number >= 0"),
        (["--jitter-ms", "nan"], "error: --jitter-ms: nan must be a finite number >= 0"),
        (
            ["--burst", "storm"],
            "error: --burst: unknown preset 'storm'; choose from light, moderate, heavy",
        ),
        (
            ["--drop", "0.1", "--burst", "light"],
            "error: --drop and --burst both set the loss; give one of them",
        ),
        (["--delay-ms", "soon"], "error: swarm {verb}: Invalid value for '--delay-ms'"),
    ],
)
def test_a_bad_fault_flag_is_one_line_and_exit_1(verb, flags, line):
    result = CliRunner().invoke(app, [verb, TRIANGLE, *flags])
    assert result.exit_code == 1 and "Traceback" not in result.output
    (only,) = result.output.strip().splitlines()
    assert only.startswith(line.format(verb=verb)), only


@pytest.mark.parametrize(
    "args, line",
    [
        (
            ["up", TRIANGLE, "--misbehave", "4:hang"],
            "error: --misbehave: '4:hang' must be ID:KIND with an agent id",
        ),
        (["up", TRIANGLE, "--misbehave", "3:dance"], "error: --misbehave: unknown kind 'dance'"),
        (
            ["agent", TRIANGLE, "--id", "1", "--misbehave", "x"],
            "error: --misbehave: unknown kind 'x'",
        ),
    ],
)
def test_a_bad_misbehave_option_is_one_line_and_exit_1(args, line):
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 1
    (only,) = result.output.strip().splitlines()
    assert only.startswith(line), only
