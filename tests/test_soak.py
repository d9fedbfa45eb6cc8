"""A soak: a wall-clock formation for over a minute and a half, every process's memory flat."""

from __future__ import annotations

import json
import os
import time

import pytest
import yaml

import harness

WARM_UP = 30.0  # wall s after every process is up: imports, zenoh buffers, first allocations
RUN_S = 100.0  # plant s (wall mode: wall s)
RATE_HZ = 200.0  # many control ticks, so that anything kept per tick shows
# Kept per tick, the trajectory and latencies took some 300 bytes a tick: about 4 MB over the
# 70 s after warm-up at 200 Hz. Allocator and zenoh noise stay well under this bound.
GROWTH_BOUND_MB = 2.0


def rss_kb(pid: int):
    try:
        with open(f"/proc/{pid}/status") as handle:
            for line in handle:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def children(pid: int) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat", "rb") as handle:
                    ppid = int(handle.read().rsplit(b")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            if ppid == pid:
                found.append(int(entry))
    return found


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(240)
def test_a_long_wall_clock_run_keeps_every_processs_memory_flat(tmp_path):
    config = yaml.safe_load((harness.CONFIGS / "triangle.yaml").read_text())
    config.update(rate_hz=RATE_HZ, plant_hz=2 * RATE_HZ)
    path = tmp_path / "soak.yaml"
    path.write_text(yaml.safe_dump(config))
    up = harness.swarm("up", path, "--duration", repr(RUN_S), "--json", timeout=RUN_S + 90)

    assert harness.wait_for(lambda: len(children(up.pid)) == 4, timeout=60), up.stderr[-1000:]
    pids = children(up.pid)  # the bridge and three agents
    began = time.monotonic()
    series: dict[int, list[tuple[float, int]]] = {pid: [] for pid in pids}
    while up.returncode is None:
        now = time.monotonic() - began
        for pid in pids:
            kb = rss_kb(pid)
            if kb is not None:
                series[pid].append((now, kb))
        time.sleep(1.0)
    assert up.wait(30) in (0, 3), up.stderr[-2000:]
    verdict = json.loads(up.stdout)
    assert verdict["samples"] > RUN_S * RATE_HZ / 4  # a long run, even on a loaded machine

    for pid, samples in series.items():
        late = [(t, kb) for t, kb in samples if t >= WARM_UP]
        assert late and late[-1][0] - late[0][0] > 50, f"process {pid}: too few samples"
        growth_mb = (max(kb for _, kb in late) - late[0][1]) / 1024
        assert growth_mb < GROWTH_BOUND_MB, (
            f"process {pid} grew {growth_mb:.2f} MB after warm-up "
            f"({samples[0][1] / 1024:.1f} MB at start, {late[-1][1] / 1024:.1f} MB at the end; "
            f"realtime {verdict.get('realtime', {}).get('assessment')})")
