"""A real recording process killed with SIGKILL leaves a file readable up to its last flush."""

import json
import signal
import sys

import numpy as np
import pytest

import harness
from recording_helpers import PAPER
from swarm.tools.recording.reader import read_run

# Records /state at 200 Hz in real time (plant time = wall time since start), flushing
# through maybe_flush like the bridge, and prints each recorded time once it is recorded.
WRITER = r"""
import sys, time
import numpy as np
from swarm.formation.config import load_config
from swarm.formation.graph import Formation
from swarm.sim_bridge.recorder import Recorder

formation = Formation(load_config(sys.argv[1]))
rec = Recorder(sys.argv[2], {"run": "killed", "mode": "wall"}, formation, flush_interval=float(sys.argv[3]))
base = formation.initial_positions()[0]
dt = 0.005
start = time.monotonic()
step = 0
while True:
    t = step * dt
    delay = start + t - time.monotonic()
    if delay > 0:
        time.sleep(delay)
    rec.state(t, base + t)
    rec.sense(1, {"v": 1, "seq": step, "t": t, "rel": {}, "sent_at": t, "delivered_at": t, "age": 0.0,
                  "fault": None}, t)
    rec.maybe_flush(time.monotonic())
    print(repr(t), flush=True)
    step += 1
"""


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(60)
def test_kill_9_mid_run_loses_at_most_the_last_second_and_analyze_reports_the_cut(tmp_path):
    path = tmp_path / "killed.mcap"
    writer = harness.spawn([sys.executable, "-c", WRITER, PAPER, path, "0.5"], timeout=60)
    # let it record for a while, across several flushes
    writer.wait_for_line(lambda line: float(line) >= 2.3, timeout=30)
    writer.kill()
    assert writer.wait(timeout=10) == -signal.SIGKILL
    recorded = max(float(line) for line in writer.stdout.split())  # the last /state it recorded

    run = read_run(path)
    assert run.truncated and ("no footer" in run.reason or "cut off" in run.reason)
    assert run.verdict is None
    last = run.times[-1]
    assert recorded - 1.0 <= last <= recorded, (recorded, last)
    print(f"lost {recorded - last:.3f} s of plant time")
    # what was kept is the exact beginning of what was recorded
    steps = np.arange(len(run.times))
    assert np.array_equal(run.times, steps * 0.005)
    base = run.formation.initial_positions()[0]
    assert np.array_equal(run.positions, base[None] + run.times[:, None, None])
    assert run.message_counts["/agent/1/sense"] == len(run.times)

    done = harness.run_swarm("analyze", "--json", path, timeout=60)
    assert done.returncode in (0, 3), done.stderr
    assert "Traceback" not in done.stderr
    assert "incomplete recording" in done.stderr
    report = json.loads(done.stdout)
    assert report["truncated"] is True and report["samples"] == len(run.times)
