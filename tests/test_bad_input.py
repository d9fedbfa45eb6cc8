"""Bad input at the command line: one `error: ...` line per problem, exit 1, no traceback."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from swarm.tools.cli.main import app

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


@pytest.mark.slow
@pytest.mark.parametrize(
    "document, expected",
    [
        ("name: [unclosed\n", ["bad.yaml:2: expected ',' or ']', but got '<stream end>'"]),
        ("- just\n- a list\n", ["bad.yaml: expected a mapping of config fields"]),
        ({**TRIANGLE, "Kappa": 2}, ["Kappa: unknown key; did you mean 'kappa'?"]),
        (
            {**TRIANGLE, "faults": {"links": [{"loss": {"p": 2}}]}},
            ["faults.links[0].loss.p: must be in [0, 1]"],
        ),
        (
            {
                **TRIANGLE,
                "faults": {
                    "links": [{"agent": 4}],
                    "outages": [{"agent": 2, "kind": "deaf", "start": 3, "end": 1}],
                },
            },
            ["faults.outages[0]: end must be after start"],
        ),
        (
            {**TRIANGLE, "faults": {"links": [{"agent": 4}]}},
            ["faults.links[0].agent: no agent 4 in this formation"],
        ),
        (
            {
                **TRIANGLE,
                "faults": {
                    "outages": [{"agent": 1, "kind": "deaf", "start": 0, "end": 1, "why": 1}]
                },
            },
            ["faults.outages[0].why: unknown key"],
        ),
    ],
)
def test_a_bad_config_is_reported_one_line_per_problem(tmp_path, document, expected):
    lines = error_lines(invoke("validate", write(tmp_path, document)))
    assert [
        line.removeprefix("error: ").replace(str(tmp_path) + "/", "") for line in lines
    ] == expected


def test_a_missing_config_file_is_one_line(tmp_path):
    (line,) = error_lines(invoke("validate", tmp_path / "nope.yaml"))
    assert line == f"error: {tmp_path / 'nope.yaml'}: cannot read (No such file or directory)"


@pytest.mark.parametrize(
    "args, expected",
    [
        (["frobnicate"], "error: swarm: No such command 'frobnicate'."),
        (["validate"], "error: swarm validate: Missing argument 'config'."),
        (
            ["validate", "configs/triangle.yaml", "--strict"],
            "error: swarm validate: No such option: --strict",
        ),
        (
            ["sweep", "configs/triangle.yaml", "--out", "x", "--jobs", "two"],
            "error: swarm sweep: Invalid value for '--jobs'",
        ),
    ],
)
def test_a_usage_error_is_one_line_and_exit_1(args, expected):
    (line,) = error_lines(invoke(*args))
    assert line.startswith(expected), line


# -- damaged recordings ------------------------------------------------------


def damaged_recordings(tmp_path: Path) -> dict[str, Path]:
    from recording_helpers import record_synthetic_run

    good = tmp_path / "good.mcap"
    record_synthetic_run(good, seconds=1.0)
    data = good.read_bytes()
    cases = {
        "empty": b"",
        "not mcap": b"hello, I am a text file\n",
        "magic only": data[:8],
        "cut in the middle": data[: len(data) // 2],
        "garbage in the middle": data[: 2 * len(data) // 3]
        + bytes(range(256)) * 8
        + data[2 * len(data) // 3 + 2048 :],
    }
    paths = {}
    for name, content in cases.items():
        path = tmp_path / (name.replace(" ", "_") + ".mcap")
        path.write_bytes(content)
        paths[name] = path
    return paths


@pytest.mark.parametrize("verb", ["analyze", pytest.param("plot", marks=pytest.mark.slow)])
def test_a_damaged_recording_gives_a_clear_message_and_never_a_traceback(tmp_path, verb):
    for name, path in damaged_recordings(tmp_path).items():
        args = [verb, path] + (["-o", tmp_path / "out.png"] if verb == "plot" else [])
        result = invoke(*args)
        assert "Traceback" not in result.output, (name, result.output)
        assert result.exception is None or isinstance(result.exception, SystemExit), (
            name,
            result.exception,
        )
        if result.exit_code == 1:  # unreadable: exactly one error line naming the file
            lines = [
                line for line in result.output.strip().splitlines() if line.startswith("error: ")
            ]
            assert len(lines) == 1 and str(path) in lines[0], (name, result.output)
        else:  # readable up to the damage: it says the recording is incomplete
            assert result.exit_code in (0, 3), (name, result.output)
            assert "incomplete" in result.output or "truncated" in result.output, (
                name,
                result.output,
            )
