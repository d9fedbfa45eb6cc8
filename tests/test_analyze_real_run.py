"""`swarm analyze` on the recording of a real `swarm up` run gives that run's verdict."""

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from tools.recording import read_run
from recording_helpers import PAPER

SWARM = [sys.executable, "-c", "from tools.cli import main; main()"]


def run_swarm(args, timeout: float):
    """Run `swarm ARGS` in its own process group; on timeout, end the whole group."""
    process = subprocess.Popen(SWARM + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    try:
        out, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(process.pid, sig)
            except ProcessLookupError:
                break
            try:
                process.wait(timeout=5)
                break
            except subprocess.TimeoutExpired:
                continue
        out, err = process.communicate()
        pytest.fail(f"swarm {' '.join(args)} did not finish in {timeout} s:\n{err[-2000:]}")
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=5)
    return process.returncode, out, err


@pytest.mark.network
@pytest.mark.timeout(180)
def test_analyze_on_the_recording_of_the_networked_paper_formation_reproduces_its_json_verdict(tmp_path):
    recording = tmp_path / "paper.mcap"
    code, out, err = run_swarm(["up", str(PAPER), "--lockstep", "--duration", "10", "--record", str(recording),
                                "--json"], timeout=150)
    assert code == 0, err[-2000:]
    verdict = json.loads(out)
    assert verdict["converged"] is True

    code, out, err = run_swarm(["analyze", "--json", str(recording)], timeout=60)
    assert code == 0, err
    report = json.loads(out)
    recomputed = {k: v for k, v in report.items()
                  if k not in ("file", "run", "truncated", "truncation", "matches_recorded_verdict")}
    assert recomputed == {k: verdict[k] for k in recomputed}  # exactly, floats included
    assert report["truncated"] is False and report["matches_recorded_verdict"] is True
    assert report["run"] == verdict["run"]

    run = read_run(recording, agent_messages=True)
    # the whole verdict, per-agent counts included; `interrupted` is added by `swarm up`
    # itself after the bridge has closed the recording
    assert run.verdict == {k: v for k, v in verdict.items() if k != "interrupted"}
    assert run.info["mode"] == "lockstep" and run.config.name == "paper-fig1"
    assert run.positions.shape == (verdict["samples"], 10, 2)
    assert np.all(np.diff(run.times) > 0)
    assert run.message_counts["/scene"] > 0 and "/faults" not in run.message_counts  # no faults injected
    for agent, counts in verdict["per_agent"].items():  # every message the bridge handled is recorded
        assert len(run.cmd[int(agent)]) == counts["delivered"] + counts["dropped"] > 0
        assert len(run.sense[int(agent)]) == counts["sense_delivered"] + counts["sense_dropped"] > 0
    joined = {e["agent"] for e in run.events if e["kind"] == "joined"}
    assert joined == set(range(1, 11))

    code, out, err = run_swarm(["plot", str(recording), "-o", str(tmp_path / "paper.png")], timeout=60)
    assert code == 0, err
    assert (tmp_path / "paper.png").read_bytes()[:4] == b"\x89PNG"
