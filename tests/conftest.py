"""Shared fixtures. Markers live in pyproject.toml only."""

from __future__ import annotations

import pytest
from hypothesis import settings

import harness
from tiers import CI, CI_EXAMPLES, examples

settings.register_profile("ci", max_examples=CI_EXAMPLES, deadline=None)
settings.register_profile("local", max_examples=examples(CI_EXAMPLES), deadline=None)
settings.load_profile("ci" if CI else "local")


@pytest.fixture(autouse=True)
def _kill_leftover_processes():
    """After every test: kill whatever processes it started through `harness` (by pgid / pid)."""
    yield
    harness.kill_leftovers()


@pytest.fixture
def no_leftovers():
    """Use in a test that must leave no process behind: call it at the end of the test body."""

    def check(timeout: float = 10.0) -> list[int]:
        harness.wait_for(lambda: not harness.leftovers(), timeout)
        return harness.leftovers()

    return check
