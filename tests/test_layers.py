"""Imports only go down the layers (docs/design.md#the-layers); the pure core has no zenoh.

    formation  <-  runtime  <-  agent, sim_bridge  <-  tools

and inside tools, its subpackages and shared modules go down their own layers:

    errors, wording  <-  processes, flags  <-  recording, plots, deploy  <-  launch
        <-  sweep, conformance, bench  <-  cli

Read from the source with `ast`, so an import inside a function, or under
`TYPE_CHECKING`, counts as much as one at the top of a module.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Iterator

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = {"formation", "runtime", "agent", "sim_bridge", "tools"}
# What each layer may import of the project's packages (besides itself).
ALLOWED = {
    "formation": set(),
    "runtime": {"formation"},
    "agent": {"formation", "runtime"},
    "sim_bridge": {"formation", "runtime"},
}
NO_ZENOH = {"formation"}

# What each part of tools/ (a subpackage, or a shared module at its top) may import of the
# others; `cli`, the typer faces, is the top and may import any of them.
TOOLS_ALLOWED = {
    "errors": set(),
    "wording": set(),
    "processes": {"errors"},
    "flags": {"errors"},
    "recording": {"errors", "wording"},
    "plots": {"errors", "wording", "recording"},
    "deploy": {"errors", "processes", "flags"},
    "launch": {"errors", "wording", "processes", "flags", "deploy", "recording"},
    "sweep": {"errors", "wording", "processes", "flags", "deploy", "recording", "launch", "plots"},
    "conformance": {"errors", "wording", "processes", "flags", "launch"},
    "bench": {"errors", "wording", "processes", "flags", "recording", "launch", "sweep"},
}


def statements(nodes: list) -> Iterator[ast.AST]:
    """Every statement, nested ones too (imports are statements: no need to visit expressions)."""
    for node in nodes:
        yield node
        for field in ("body", "orelse", "finalbody", "handlers", "cases"):
            yield from statements(getattr(node, field, None) or [])


def package_of(module: str) -> str:
    """`swarm.runtime.keys` -> `runtime` (the project installs under `swarm`); `zenoh.ext` -> `zenoh`."""
    parts = module.split(".")
    return parts[1] if parts[0] == "swarm" and len(parts) > 1 else parts[0]


def imported_packages(path: Path, package: str) -> set[str]:
    """The packages `path` imports (a relative import is its own package)."""
    found = set()
    for node in statements(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)).body):
        if isinstance(node, ast.Import):
            found |= {package_of(alias.name) for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            found.add(package if node.level else package_of(node.module or ""))
    return found


def wrong_imports(package: str) -> list[str]:
    forbidden = PROJECT - ALLOWED[package] - {package}
    if package in NO_ZENOH:
        forbidden.add("zenoh")
    return [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in sorted((ROOT / package).rglob("*.py"))
        for name in sorted(imported_packages(path, package) & forbidden)
    ]


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_a_layer_imports_only_the_layers_below_it(package):
    assert (ROOT / package / "__init__.py").exists()
    assert wrong_imports(package) == []


def test_the_check_sees_imports_inside_functions_and_type_checking_blocks(tmp_path):
    source = tmp_path / "probe.py"
    source.write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from swarm.runtime.run_config import RunConfig\n"
        "def f():\n    try:\n        import zenoh.ext\n    except ImportError:\n"
        "        from . import sibling\n"
    )
    assert imported_packages(source, "formation") == {"typing", "runtime", "zenoh", "formation"}


def test_no_code_imports_the_folders_by_their_bare_names():
    """The folders install as `swarm.<folder>` (docs/design.md, "The package's names"): a bare
    `from tools...`, even inside a `python -c` string, works only where the checkout is the
    working directory."""
    import re

    bare = re.compile(r"\b(?:from|import) (?:formation|runtime|agent|sim_bridge|tools)[. ]\w")
    found = [
        f"{path.relative_to(ROOT)}:{number}"
        for folder in (*sorted(PROJECT), "tests", "benchmarks", "examples")
        for path in sorted((ROOT / folder).rglob("*.py"))
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        if bare.search(line) and "bare" not in line
    ]
    assert found == []


def tools_part(path: Path) -> str:
    """tools/launch/up.py -> `launch`; tools/errors.py -> `errors`."""
    relative = path.relative_to(ROOT / "tools")
    return relative.parts[0] if len(relative.parts) > 1 else relative.stem


def tools_parts_imported(path: Path) -> set[str]:
    """The parts of tools/ that `path` imports (`swarm.tools.launch.up` -> `launch`)."""
    found = set()
    for node in statements(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)).body):
        names = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module == "swarm.tools":
            names = [f"swarm.tools.{alias.name}" for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        found |= {name.split(".")[2] for name in names if name.startswith("swarm.tools.")}
    return found


def test_every_part_of_tools_has_its_place_in_the_layers():
    parts = {tools_part(path) for path in (ROOT / "tools").rglob("*.py")} - {"__init__"}
    assert parts - {"cli"} == set(TOOLS_ALLOWED)


@pytest.mark.parametrize("part", sorted(TOOLS_ALLOWED))
def test_a_part_of_tools_imports_only_the_parts_below_it(part):
    wrong = [
        f"{path.relative_to(ROOT)} imports tools' {name}"
        for path in sorted((ROOT / "tools").rglob("*.py"))
        if tools_part(path) == part
        for name in sorted(tools_parts_imported(path) - TOOLS_ALLOWED[part] - {part})
    ]
    assert wrong == []


def test_every_package_of_the_tree_is_installed():
    """A subpackage missing from pyproject's list is left out of a wheel and an image
    (the editable install of a checkout hides that)."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+

    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {
        "swarm." + ".".join(init.parent.relative_to(ROOT).parts)
        for folder in PROJECT
        for init in (ROOT / folder).rglob("__init__.py")
    }
    assert found - listed == set()
