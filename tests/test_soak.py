"""Memory that does not grow with the run: what the bridge keeps per tick, and a soak of real
processes whose resident memory stays bounded."""

from __future__ import annotations

import gc
import json
import os
import time
import tracemalloc

import pytest
import yaml

import harness

WARM_UP = 10.0  # wall s after every process is up: imports, zenoh buffers, first allocations
RUN_S = 28.0  # plant s (wall mode: wall s)
# Many control ticks, so that anything kept per tick shows: about 4500 in the late half of
# the window after warm-up, which is what the growth is measured over (a shorter run at a
# higher rate than the 45 s at 400 Hz it was: 17 s less of the suite; what the bridge keeps
# per tick is counted exactly by the in-process test below, and measured over 7-minute
# windows by `swarm bench`'s bridge_rss).
RATE_HZ = 500.0
# Resident memory also moves with what Python, numpy and zenoh keep in their allocators (a stall
# that queues messages raises the high-water mark once), up to about 2 MB on a loaded machine;
# what the bridge itself keeps per tick is checked exactly by the test below, in-process.
GROWTH_BOUND_MB = 4.0


@pytest.mark.slow
def test_the_bridge_keeps_nothing_per_control_tick():
    from swarm.formation.config import load_config, with_overrides
    from swarm.formation.graph import Formation
    from swarm.runtime.messages import encode_cmd
    from swarm.sim_bridge.bridge import Bridge, BridgeOptions
    from swarm.sim_bridge.testing import FakeBridgeBus

    config = with_overrides(load_config(harness.CONFIGS / "paper-fig1.yaml"), plant_hz=100.0)
    bus = FakeBridgeBus(keep=False)
    bridge = Bridge(Formation(config), bus, BridgeOptions())
    bridge.alive = set(bridge.ids)
    bridge.options.limits.duration = 1e9

    def ticks(count: int) -> None:  # plant_hz = 2 x rate_hz: a command for every tick
        for _ in range(count):
            bridge.plant_step()
            bus.pending = [
                (a, encode_cmd(bridge.last_tick, bridge.t, 0.01, 0.0, bridge.last_tick))
                for a in bridge.ids
            ]
            bridge.plant_step()

    ticks(500)
    tracemalloc.start()
    try:
        gc.collect()
        before = tracemalloc.get_traced_memory()[0]
        ticks(2000)
        gc.collect()
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    # Per tick, the positions and latencies of 10 agents took some 600 bytes (1.2 MB here);
    # now only the steady-error tail grows, by a float every 4 ticks, up to its capacity.
    assert grown < 2000 * 50, f"{grown} bytes in 2000 control ticks"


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
    labels = {pid: label(pid) for pid in pids}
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

    growth, lines = {}, []
    for pid, samples in series.items():
        late = [(t, kb) for t, kb in samples if t >= WARM_UP]
        span = late[-1][0] - late[0][0] if late else 0.0
        assert span > 0.7 * (RUN_S - WARM_UP), f"{labels[pid]}: too few samples"
        half = len(late) // 2
        # the late half of the run after warm-up: anything kept per tick grows there as much as
        # in the early half, while one-off allocations (buffers, caches) happen early. Medians
        # of five samples (5 s), so that a peak a stall makes and then gives back is not growth
        middle = sorted(kb for _, kb in late[half - 2 : half + 3])[2]
        settled = sorted(kb for _, kb in late[-5:])[2]
        growth[pid] = (settled - middle) / 1024
        lines.append(
            f"{labels[pid]}: {samples[0][1] / 1024:.1f} MB at start, "
            f"{late[0][1] / 1024:.1f} after warm-up, {middle / 1024:.1f} half-way, "
            f"{settled / 1024:.1f} at the end, peak "
            f"{max(kb for _, kb in late[half:]) / 1024:.1f} in the late half"
        )
    realtime = (verdict.get("realtime") or {}).get("assessment")
    report = "; ".join(lines) + f"; {verdict['samples']} control ticks, realtime {realtime}"
    print(report)
    assert all(mb < GROWTH_BOUND_MB for mb in growth.values()), report


def label(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as handle:
            args = handle.read().split(b"\0")
    except OSError:
        return str(pid)
    for verb in (b"bridge", b"agent"):
        if verb in args:
            at = args.index(verb)
            return f"{verb.decode()} {args[at + 3].decode() if verb == b'agent' else ''}".strip()
    return str(pid)
