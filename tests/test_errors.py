"""Errors: one base per layer, and one place (tools/cli/main.py) that reports them as
`error: ...` lines and exit 1 (docs/design.md, "Errors and exit codes")."""

from __future__ import annotations

import pytest
import typer
from typer.testing import CliRunner

from swarm.formation.certify import SolverError
from swarm.formation.errors import ConfigError, FormationError, SimulationError
from swarm.formation.laws import LawError
from swarm.runtime.errors import SwarmRuntimeError
from swarm.runtime.messages import DecodeError, EncodeError
from swarm.runtime.secure import SecureError
from swarm.runtime.session import TransportError
from swarm.sim_bridge.errors import BridgeError
from swarm.sim_bridge.live import LiveError
from swarm.sim_bridge.main import NothingRan
from swarm.tools.bench.procs import BenchError
from swarm.tools.cli.app import OneLineErrors
from swarm.tools.errors import LAYER_ERRORS, ToolError, UserError, cannot_write, fail, user_errors
from swarm.tools.recording.reader import RecordingError


def run(body) -> tuple[int, list[str], BaseException | None]:
    """Run `body` as the verb of a one-verb CLI built like `swarm`'s."""
    app = typer.Typer(cls=OneLineErrors, add_completion=False, pretty_exceptions_enable=False)

    @app.command()
    def verb() -> None:
        body()

    @app.command()
    def other() -> None:  # two verbs, so `verb` is a subcommand as in `swarm`
        pass

    result = CliRunner().invoke(app, ["verb"])
    return result.exit_code, result.output.splitlines(), result.exception


@pytest.mark.parametrize(
    "kind, base",
    [
        (ConfigError, FormationError),
        (SimulationError, FormationError),
        (SolverError, FormationError),
        (LawError, FormationError),
        (DecodeError, SwarmRuntimeError),
        (EncodeError, SwarmRuntimeError),
        (SecureError, SwarmRuntimeError),
        (TransportError, SwarmRuntimeError),
        (LiveError, BridgeError),
        (NothingRan, BridgeError),
        (UserError, ToolError),
        (RecordingError, ToolError),
        (BenchError, ToolError),
    ],
)
def test_every_error_class_derives_from_its_layers_base(kind, base):
    assert issubclass(kind, base) and base in LAYER_ERRORS


def test_a_recording_error_is_a_tools_error_not_a_cli_one():
    assert not issubclass(RecordingError, UserError)
    assert RecordingError("x.mcap: empty file").lines == ["x.mcap: empty file"]


def test_the_old_builtin_bases_still_catch_them():
    assert issubclass(DecodeError, ValueError) and issubclass(SecureError, ValueError)
    assert issubclass(LawError, ValueError) and issubclass(TransportError, RuntimeError)


@pytest.mark.parametrize(
    "error, lines",
    [
        (ConfigError(["d: must be > 0", "K: must be > 0"]), ["d: must be > 0", "K: must be > 0"]),
        (TransportError("cannot open a session"), ["cannot open a session"]),
        (LiveError("--live: cannot serve on 127.0.0.1:1"), ["--live: cannot serve on 127.0.0.1:1"]),
        (RecordingError("x.mcap: empty file"), ["x.mcap: empty file"]),
        (UserError("--a: bad", "--b: bad"), ["--a: bad", "--b: bad"]),
    ],
)
def test_a_layers_error_reaching_the_cli_is_one_error_line_per_line_and_exit_1(error, lines):
    def body():
        raise error

    code, output, _ = run(body)
    assert code == 1
    assert output == [f"error: {line}" for line in lines]


def test_fail_is_reported_by_the_cli_not_printed_where_it_is_raised(capsys):
    with pytest.raises(UserError) as raised:
        fail("--x: must be positive")
    assert raised.value.lines == ["--x: must be positive"]
    assert capsys.readouterr().err == ""


def test_another_exception_is_a_bug_and_is_not_turned_into_a_line():
    def body():
        raise KeyError("a bug")

    code, output, exception = run(body)
    assert code == 1 and isinstance(exception, KeyError)
    assert not any(line.startswith("error: ") for line in output)


def test_user_errors_says_who_failed_and_cannot_write_names_the_file(tmp_path):
    def connect():
        with user_errors(TransportError, prefix="agent 3"):
            raise TransportError("gave up after 0.5 s")

    assert run(connect)[:2] == (1, ["error: agent 3: gave up after 0.5 s"])
    target = tmp_path / "missing" / "out.json"

    def write():
        with cannot_write(target):
            target.write_text("{}")

    assert run(write)[:2] == (1, [f"error: {target}: cannot write (No such file or directory)"])


def test_user_errors_leaves_other_kinds_alone():
    with pytest.raises(KeyError), user_errors(ValueError):
        raise KeyError("not mine")


def test_an_error_text_of_several_lines_gives_as_many_error_lines():
    def body():
        raise SolverError("triangle (1, 2, 3): lost\nthe correct point")

    assert run(body)[:2] == (1, ["error: triangle (1, 2, 3): lost", "error: the correct point"])


def test_every_exception_class_of_the_product_derives_from_a_layers_base():
    """A new error class joins a layer (docs/design.md, "Errors and exit codes"); found by
    reading the source, so that a module nobody imports here is checked too."""
    import importlib
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    header = re.compile(r"^class (\w+)\(([^)]*(?:Error|Exception|Exit|NothingRan)\b[^)]*)\):", re.M)
    found = []
    for package in ("formation", "runtime", "agent", "sim_bridge", "tools"):
        for path in sorted((root / package).rglob("*.py")):
            module = ".".join(("swarm", *path.relative_to(root).with_suffix("").parts))
            found += [(module, match[1]) for match in header.finditer(path.read_text())]
    assert ("swarm.runtime.session", "TransportError") in found  # the scan sees the classes
    strays = []
    for module, name in found:
        kind = getattr(importlib.import_module(module), name)
        if issubclass(kind, BaseException) and not issubclass(kind, LAYER_ERRORS):
            strays.append(f"{module}.{name}")
    assert strays == []
