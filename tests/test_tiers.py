"""The test suite's own rules: a test that starts a process is marked `network`
(tests/spawn_guard.py refuses a process to any other test)."""

from __future__ import annotations

INNER_CONFTEST = """
from spawn_guard import pytest_runtest_makereport, pytest_runtest_protocol


def pytest_configure(config):
    config.addinivalue_line("markers", "network: starts processes")
"""
INNER_TESTS = """
import os
import subprocess
import sys

import pytest


def test_spawns(tmp_path):
    subprocess.run(["touch", str(tmp_path / "started")])


def test_forks():
    os.fork()


def test_catches_the_refusal():
    try:
        subprocess.run([sys.executable, "-c", "pass"])
    except Exception:
        pass


def test_pure():
    assert 1 + 1 == 2


@pytest.mark.network
def test_marked_network_is_not_refused():
    cells = subprocess.Popen._execute_child.__closure__ or ()
    assert not any("test_marked_network" in str(cell.cell_contents) for cell in cells)
"""


def test_a_test_not_marked_network_cannot_start_a_process(pytester):
    pytester.makeconftest(INNER_CONFTEST)
    pytester.makepyfile(test_inner=INNER_TESTS)
    # -p no:benchmark: pytest-benchmark, where installed, runs `git` as its session starts
    result = pytester.runpytest_inprocess(
        "-p", "no:cacheprovider", "-p", "no:benchmark", "-o", "addopts="
    )
    result.assert_outcomes(passed=2, failed=3)
    output = result.stdout.str()
    for name, how in [
        ("test_spawns", "subprocess"),
        ("test_forks", "os.fork"),
        ("test_catches_the_refusal", "subprocess"),
    ]:
        assert f"test_inner.py::{name}" in output and f"({how})" in output
    assert not list(pytester.path.rglob("started"))  # refused before it started anything
