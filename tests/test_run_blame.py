"""Runs that blamed the wrong thing, or disagreed with `swarm validate` (issue 26), through
real `swarm up` processes on loopback."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

import harness

pytestmark = [pytest.mark.network, pytest.mark.slow]

TRIANGLE = harness.CONFIGS / "triangle.yaml"
NOTHING_RAN = "error: up: interrupted before the run started: nothing ran, nothing was recorded"


def config(tmp_path: Path, **changes) -> Path:
    document = yaml.safe_load(TRIANGLE.read_text())
    document.update(changes)
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def errors(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("error:")]


@pytest.mark.timeout(60)
def test_an_agent_that_dies_before_the_start_ends_the_run_at_once_naming_it(tmp_path):
    """Before: the run waited out the 30 s start timeout, ran, and said NOT converged (3)."""
    result = harness.run_swarm(
        "up",
        TRIANGLE,
        "--lockstep",
        "--duration",
        "5",
        "--agent-cmd-for",
        "3=python3 -c 'import sys; sys.exit(2)'",
        timeout=50,
    )
    assert result.returncode == 1, result.stderr
    (line,) = errors(result.stderr)
    assert line.startswith(
        "error: up: agent 3 exited with status 2 before the run started; its log: "
    ), line
    assert Path(line.rsplit("its log: ", 1)[1]).exists()
    assert "up: plant started" not in result.stderr and result.stdout == ""
    assert result.seconds < 20  # not the start timeout (30 s)


@pytest.mark.timeout(60)
def test_a_name_of_100_characters_runs_as_validate_says(tmp_path):
    path = config(tmp_path, name="n" * 100)
    assert harness.run_swarm("validate", path, timeout=30).returncode == 0
    result = harness.run_swarm("up", path, "--lockstep", "--duration", "1", "--json", timeout=50)
    assert result.returncode in (0, 3), result.stderr
    assert len(json.loads(result.stdout)["run"]) == 100
    # the line beside the verdict says which window its error is of
    assert "max edge error over the last 25 % of the run (t = 0.75 to 1.00 s" in result.stderr


@pytest.mark.timeout(90)
@pytest.mark.parametrize(
    "rate_hz, lockstep", [(1e-300, True), (0.05, False)], ids=["1e-300-lockstep", "0.05-wall"]
)
def test_a_duration_ends_the_run_on_time_whatever_the_rate(tmp_path, rate_hz, lockstep):
    """Before: `rate_hz: 1e-300` never ended; 0.05 with --duration 2 ran 20 s of plant time."""
    path = config(tmp_path, rate_hz=rate_hz)
    mode = ["--lockstep"] if lockstep else []
    result = harness.run_swarm("up", path, *mode, "--duration", "2", "--json", timeout=60)
    assert result.returncode in (0, 3), result.stderr
    verdict = json.loads(result.stdout)
    assert verdict["stopped_by"] == "duration"
    assert verdict["duration"] == pytest.approx(2.0, abs=0.01)


@pytest.mark.timeout(60)
def test_a_run_whose_plant_blows_up_prints_no_numpy_warning(tmp_path):
    path = config(tmp_path, disturbance={"random_walk": 1e300})  # relative positions overflow
    result = harness.run_swarm("up", path, "--lockstep", "--duration", "1", timeout=50)
    assert result.returncode == 3, result.stderr
    assert "RuntimeWarning" not in result.stderr, result.stderr


@pytest.mark.timeout(60)
def test_the_verdict_to_a_closed_pipe_is_no_traceback_and_the_runs_status(tmp_path):
    """`swarm up ... | head -1`: before, a BrokenPipeError traceback."""
    up = subprocess.Popen(
        [*harness.SWARM, "up", str(TRIANGLE), "--lockstep", "--until-converged"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
        env={**__import__("os").environ, harness.TAG_ENV: harness.TAG},
    )
    try:
        first = up.stdout.readline()
        up.stdout.close()  # as `head -1` does
        code = up.wait(timeout=50)
        stderr = up.stderr.read().decode()
    finally:
        if up.poll() is None:
            __import__("os").killpg(up.pid, signal.SIGKILL)
    assert first.startswith(b"converged at t = ")
    assert code == 0, stderr
    assert "Traceback" not in stderr and errors(stderr) == [], stderr


def _loaded(pid: int, library: str) -> bool:
    try:
        return library in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.timeout(90)
@pytest.mark.parametrize("verb", ["up", "bridge"])
def test_two_sigints_while_the_process_starts_exit_1_not_130(tmp_path, verb):
    """A second SIGINT while the first is being reported must not kill Python (exit 130,
    seen 0.3-0.8 s after the start with two SIGINTs 20 ms apart). The moment here: once
    the process loads pydantic's core (reading the config, inside the CLI's error
    handling); it guards the fix but did not hit the 130 window on main when tried."""
    proc = harness.swarm(verb, TRIANGLE, "--lockstep", "--duration", "5", timeout=80)
    assert harness.wait_for(lambda: _loaded(proc.pid, "pydantic_core"), timeout=30, interval=0.002)
    proc.signal_leader(signal.SIGINT)
    time.sleep(0.02)
    proc.signal_leader(signal.SIGINT)
    assert proc.wait(60) == 1, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    assert len(errors(proc.stderr)) == 1, proc.stderr


@pytest.mark.timeout(90)
def test_two_sigints_once_the_bridge_runs_are_nothing_ran_and_exit_1(tmp_path):
    line = "up: bridge process running, opening its zenoh session"
    up = harness.swarm("up", TRIANGLE, "--lockstep", "--duration", "5", timeout=80)
    up.wait_for_line(lambda text: text.strip() == line, timeout=60, stream="stderr")
    up.signal_leader(signal.SIGINT)
    time.sleep(0.02)
    up.signal_leader(signal.SIGINT)
    assert up.wait(60) == 1, up.stderr
    assert errors(up.stderr) == [NOTHING_RAN], up.stderr


@pytest.mark.timeout(90)
def test_a_secured_run_interrupted_while_its_router_starts_says_nothing_ran(tmp_path):
    from test_secure import init

    out = tmp_path / "secure"
    init(TRIANGLE, out)
    up = harness.swarm("up", TRIANGLE, "--secure", out, "--lockstep", timeout=80)

    def router_started() -> bool:  # a `swarm router` child of our `swarm up`
        from test_chaos import _children, _cmdline

        return any("router" in _cmdline(pid) for pid in _children(up.pid))

    assert harness.wait_for(router_started, timeout=30)
    up.signal_leader(signal.SIGINT)
    assert up.wait(60) == 1, up.stderr
    assert errors(up.stderr) == [NOTHING_RAN], up.stderr
    assert harness.wait_for(lambda: not harness.leftovers(), 10), harness.leftovers()
