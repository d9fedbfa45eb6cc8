"""The Dockerfile installs the whole project, checked without a container engine: the
build context (after .dockerignore) is built into a wheel the way `pip install /app` would,
and the wheel holds every module of every package and the `swarm` entry point."""

from __future__ import annotations

import fnmatch
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NO_INDEX = r"No matching distribution found for setuptools|NewConnectionError|Could not fetch URL|Network is unreachable"
PACKAGES = ["formation", "runtime", "agent", "sim_bridge", "tools"]


def dockerfile_instructions() -> list[tuple[str, str]]:
    lines, joined = [], ""
    for raw in (ROOT / "Dockerfile").read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        joined += line.rstrip("\\").strip() + " "
        if not line.endswith("\\"):
            keyword, _, rest = joined.strip().partition(" ")
            lines.append((keyword.upper(), rest.strip()))
            joined = ""
    return lines


def ignore_patterns() -> list[str]:
    patterns = []
    for line in (ROOT / ".dockerignore").read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            patterns.append(line.rstrip("/"))
    return patterns


def ignored(relative: str, patterns: list[str]) -> bool:
    """Docker's rules for the patterns used here: a pattern matches a path or any parent of it."""
    parts = relative.split("/")
    candidates = ["/".join(parts[: i + 1]) for i in range(len(parts))]
    for pattern in patterns:
        for candidate in candidates:
            if fnmatch.fnmatchcase(candidate, pattern):
                return True
            if pattern.startswith("**/") and fnmatch.fnmatchcase(
                candidate.split("/")[-1], pattern[3:]
            ):
                return True
    return False


def build_context_files() -> list[str]:
    patterns = ignore_patterns()
    files = []
    for path in ROOT.rglob("*"):
        relative = path.relative_to(ROOT).as_posix()
        if path.is_file() and not ignored(relative, patterns):
            files.append(relative)
    return sorted(files)


def test_the_image_is_python_3_11_slim_by_default_and_pip_installs_the_copied_project():
    instructions = dockerfile_instructions()
    assert instructions[0] == ("ARG", "BASE_IMAGE=python:3.11-slim")  # docker build --build-arg
    assert instructions[1] == ("FROM", "${BASE_IMAGE}")
    (workdir,) = [rest for keyword, rest in instructions if keyword == "WORKDIR"]
    copies = [rest.split() for keyword, rest in instructions if keyword == "COPY"]
    assert [".", workdir] in copies
    runs = " ".join(rest for keyword, rest in instructions if keyword == "RUN")
    assert f"pip install --no-cache-dir $PIP_OPTIONS {workdir}" in runs
    assert "mkdir -p /data" in runs  # the recordings volume's mount point, writable by the user
    (user,) = [rest for keyword, rest in instructions if keyword == "USER"]
    uid, gid = user.split(":")
    assert uid.isdigit() and int(uid) >= 10000 and gid == "0"  # numeric, outside the host's range
    assert f"chown {user} /data" in runs and "chmod 0775 /data" in runs


def test_dockerignore_keeps_what_pip_install_needs_and_drops_tests_and_recordings():
    patterns = ignore_patterns()
    for needed in [
        "pyproject.toml",
        "README.md",
        "configs/paper-fig1.yaml",
        *(f"{p}/x.py" for p in PACKAGES),
    ]:
        assert not ignored(needed, patterns), needed
    for dropped in [
        ".git/config",
        "tests/test_x.py",
        "runs/a/b.mcap",
        "tools/__pycache__/cli.cpython-311.pyc",
        "x.mcap",
    ]:
        assert ignored(dropped, patterns), dropped


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(180)
def test_the_build_context_installs_every_module_and_the_swarm_command(tmp_path):
    context = tmp_path / "context"
    files = build_context_files()
    for relative in files:
        target = context / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / relative, target)
    wheels = tmp_path / "wheels"
    # Built as `pip install /app` builds it in the image: in an isolated build environment
    # with the build backend pyproject.toml asks for (fetched from the package index).
    result = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(context)],
        capture_output=True,
        text=True,
        timeout=170,
    )
    if result.returncode != 0 and re.search(NO_INDEX, result.stderr):
        pytest.skip(
            f"the build backend cannot be fetched from the package index: {result.stderr.strip()[-200:]}"
        )
    assert result.returncode == 0, result.stderr[-3000:]
    (wheel,) = wheels.glob("*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        (entry_points,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
        assert "swarm = swarm.tools.cli.entry:main" in archive.read(entry_points).decode()
    # each folder installs as swarm/<folder>/ (the namespace of pyproject.toml)
    sources = {f"swarm/{f}" for f in files if f.endswith(".py") and f.split("/")[0] in PACKAGES}
    missing = sorted(sources - names)
    assert not missing, f"modules the image would not have: {missing}"
