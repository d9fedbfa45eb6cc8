"""Shared fixtures. Markers live in pyproject.toml only."""

from __future__ import annotations

import signal

import pytest
from hypothesis import settings
from spawn_guard import pytest_runtest_makereport, pytest_runtest_protocol  # noqa: F401

import harness
from tiers import CI, CI_EXAMPLES, examples

pytest_plugins = ["pytester"]  # tests/test_tiers.py runs a small suite of its own

settings.register_profile("ci", max_examples=CI_EXAMPLES, deadline=None)
settings.register_profile("local", max_examples=examples(CI_EXAMPLES), deadline=None)
settings.load_profile("ci" if CI else "local")

# A suite started in the background of a script (`cmd &`, as a CI runner may) inherits
# SIGINT ignored, and so would every process it starts: the tests that press Ctrl-C on
# `swarm up`, `bridge` or `sweep` would then wait for nothing. Python's own handler here
# becomes the default again in each child at exec, as in a shell's foreground.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(autouse=True)
def _kill_leftover_processes():
    """After every test: kill whatever processes it started through `harness` (by pgid / pid)."""
    yield
    harness.kill_leftovers()


# Variables that change how every process a later test spawns runs: a test that sets one
# in this process without restoring it fails, rather than changing the tests after it.
PROCESS_WIDE = ("ZENOH_RUNTIME", "SWARM_AGENT_START", "RUST_LOG")


@pytest.fixture(autouse=True)
def _environment_left_as_found():
    import os

    before = {name: os.environ.get(name) for name in PROCESS_WIDE}
    yield
    after = {name: os.environ.get(name) for name in PROCESS_WIDE}
    for name, value in before.items():  # restore first, so the next test starts clean
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value
    changed = {name: after[name] for name in PROCESS_WIDE if after[name] != before[name]}
    assert not changed, f"the test left the environment changed: {changed}"


@pytest.fixture
def no_leftovers():
    """Use in a test that must leave no process behind: call it at the end of the test body."""

    def check(timeout: float = 10.0) -> list[int]:
        harness.wait_for(lambda: not harness.leftovers(), timeout)
        return harness.leftovers()

    return check
