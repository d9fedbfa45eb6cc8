"""Errors: one base per layer, and one place (tools/cli/main.py) that reports them as
`error: ...` lines and exit 1 (docs/design.md, "Errors and exit codes")."""

from __future__ import annotations

import re
from pathlib import Path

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


ROOT = Path(__file__).resolve().parents[1]


def error_classes() -> list[tuple[str, str]]:
    """(module, class) of every exception class of the product, read from the source: a
    class whose base is a builtin exception, or another class found so."""
    import ast
    import builtins

    classes = []
    for package in ("formation", "runtime", "agent", "sim_bridge", "tools"):
        for path in sorted((ROOT / package).rglob("*.py")):
            module = ".".join(("swarm", *path.relative_to(ROOT).with_suffix("").parts))
            for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
                if isinstance(node, ast.ClassDef):
                    bases = {
                        b.id if isinstance(b, ast.Name) else getattr(b, "attr", "")
                        for b in node.bases
                    }
                    classes.append((module, node.name, bases))
    known = {
        name
        for name in dir(builtins)
        if isinstance(getattr(builtins, name), type)
        and issubclass(getattr(builtins, name), BaseException)
    }
    found: dict[tuple[str, str], None] = {}
    grew = True
    while grew:
        grew = False
        for module, name, bases in classes:
            if (module, name) not in found and bases & known:
                found[(module, name)] = None
                known.add(name)
                grew = True
    return list(found)


def test_every_exception_class_of_the_product_derives_from_a_layers_base():
    """A new error class joins a layer (docs/design.md, "Errors and exit codes"); found by
    reading the source, so that a module nobody imports here is checked too."""
    import importlib

    found = error_classes()
    assert ("swarm.runtime.session", "TransportError") in found  # the scan sees the classes
    assert ("swarm.tools.sweep.warm_pool", "PoolError") in found
    strays = []
    for module, name in found:
        kind = getattr(importlib.import_module(module), name)
        if issubclass(kind, BaseException) and not issubclass(kind, LAYER_ERRORS):
            strays.append(f"{module}.{name}")
    assert strays == []


def test_the_design_lists_every_error_class_in_its_table_of_errors():
    design = (ROOT / "docs" / "design.md").read_text()
    section = design.split("## Errors and exit codes", 1)[1].split("\n## ", 1)[0]
    table = "\n".join(line for line in section.splitlines() if line.startswith("|"))
    missing = sorted(
        {name for _, name in error_classes()} - set(re.findall(r"`(?:\w+\.)*(\w+)`", table))
    )
    assert missing == []


def test_one_reporter_turns_layer_errors_into_lines():
    """Only tools/errors.py catches LAYER_ERRORS to report them (one_line_errors); the
    typer path and the lean path both go through it."""
    catching = sorted(
        str(path.relative_to(ROOT))
        for path in (ROOT / "tools").rglob("*.py")
        if "except LAYER_ERRORS" in path.read_text()
    )
    assert catching == ["tools/errors.py"]


def test_the_lean_path_reports_a_layers_error_as_typer_does(tmp_path, capsys):
    from swarm.tools.launch.lean_entry import run_lean

    missing = tmp_path / "none.yaml"
    args = [str(missing), "--id", "1", "--run", "r", "--connect", "tcp/127.0.0.1:9"]
    with pytest.raises(SystemExit) as stop:
        run_lean("agent", args)
    assert stop.value.code == 1
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and str(missing) in err[0]
