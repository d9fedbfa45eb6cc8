"""A test that starts a process is marked `network` (README, "Tests"): enforced, not hoped.

While a test that is not marked `network` runs (its setup, call and teardown), every way
this process starts another is refused: `subprocess` (and what builds on it), `os.fork`
(and `multiprocessing`, `concurrent.futures`' process pools, the agent fork) and
`os.posix_spawn`. The test fails with one line naming the call, and nothing is started,
so the quick tier never starts a process. A test that catches the refusal fails all the
same. The cost is swapping five attributes per test.

conftest.py imports the two hooks; tests/test_tiers.py checks that they refuse.
"""

from __future__ import annotations

import os
import subprocess

import pytest

SPAWNS = (
    (subprocess.Popen, "_execute_child", "subprocess"),
    (os, "fork", "os.fork"),
    (os, "forkpty", "os.forkpty"),
    (os, "posix_spawn", "os.posix_spawn"),
    (os, "posix_spawnp", "os.posix_spawnp"),
)
_KEY = pytest.StashKey[list]()


class NotMarkedNetwork(RuntimeError):
    """A test not marked `network` tried to start a process."""


def _refusing(what: str, seen: list, nodeid: str):
    def refuse(*args, **kwargs):
        seen.append(what)
        raise NotMarkedNetwork(
            f"{nodeid} starts a process ({what}) but is not marked network (README, Tests)"
        )

    return refuse


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    if item.get_closest_marker("network") is not None:
        yield
        return
    seen = item.stash[_KEY] = []
    saved = [
        (owner, name, owner.__dict__[name]) for owner, name, _ in SPAWNS if hasattr(owner, name)
    ]
    for owner, name, what in SPAWNS:
        if name in vars(owner):
            setattr(owner, name, _refusing(what, seen, item.nodeid))
    try:
        yield
    finally:
        for owner, name, original in saved:
            setattr(owner, name, original)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    seen = item.stash.get(_KEY, None)
    if seen:
        if report.passed:  # the test caught the refusal: it fails all the same
            report.outcome = "failed"
            report.longrepr = (
                f"{item.nodeid} tried to start a process ({seen[0]}) but is not marked network"
            )
        seen.clear()  # one failed report per refusal
