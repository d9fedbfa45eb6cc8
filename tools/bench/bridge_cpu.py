"""The bridge's own CPU per agent and control tick, without a network.

The real `sim_bridge.bridge.Bridge` (wall-clock mode, no faults) on a fake bus: every
control tick it measures and "publishes" N measurements, and one plant step later N
commands answering them arrive (`--backlog B`: B commands per agent, as when the
bridge has fallen behind). Process CPU time over `--ticks` control ticks; the
commands are encoded beforehand, so only the bridge's work is timed. zenoh's own
costs (publishing, taking samples off the bus) are not in this figure.

    python -m swarm.tools.bench.bridge_cpu [--n 1000] [--backlog 1] [--record FILE.mcap] [--profile]

The heap is frozen for the run as the bridge process freezes it (`runtime/heap.py`);
`--unfrozen`: not, as this figure was taken before 2026-12-24 16:40 UTC.

`--lockstep`: the paper formation at `lockstep_rtf`'s rates (100 Hz control, 200 Hz plant)
in lockstep mode instead, every agent answering each tick the moment it is published;
the figure is the bridge's CPU per control tick (best of 7 rounds of `--ticks`).

    python -m swarm.tools.bench.bridge_cpu --lockstep [--ticks 1500] [--profile]

`--lockstep --serial`: the same run, timed (`perf_counter_ns`) only over the bridge's serial
part of each tick, from the last command's `wait_cmds` return to the next tick's put (decode,
hand-on, two plant steps, the verdict's sample, targets, `encode_all`, the measurement puts,
the tick's put: what the agents wait for), median over `--ticks` ticks, with the pieces' own
medians (each wrapped in a timer, about 0.1 us each). The fake bus's puts cost nothing:
zenoh's (some 4 us each) are not in it.

    python -m swarm.tools.bench.bridge_cpu --lockstep --serial [--ticks 1500] [--flush-mb 2]
"""

from __future__ import annotations

import argparse
import time


def bridge_cpu_us(
    n: int = 1000,
    backlog: int = 1,
    ticks: int = 30,
    record: str | None = None,
    rate_hz: float = 20.0,
    frozen: bool = True,
) -> float:
    """Bridge CPU (us) per agent and control tick. `frozen`: the heap frozen for the run, as
    the bridge process freezes it (`runtime/heap.py`)."""
    from swarm.formation.config import parse_config
    from swarm.formation.graph import Formation
    from swarm.runtime.messages import encode_cmd
    from swarm.sim_bridge.bridge import Bridge, BridgeOptions
    from swarm.sim_bridge.testing import FakeBridgeBus
    from swarm.tools.bench.max_agents import lattice

    config = parse_config(lattice(n, rate_hz))
    formation = Formation(config)
    recorder = None
    if record:
        from swarm.sim_bridge.recorder import Recorder

        recorder = Recorder(
            record, {"run": "bridge-cpu", "mode": "wall", "seed": 0, "started_at": "-"}, formation
        )
    bus = FakeBridgeBus(keep=False)
    bridge = Bridge(formation, bus, BridgeOptions(), recorder=recorder)
    bridge.alive = set(formation.ids)
    bridge.options.limits.duration = 1e9
    steps_per_tick = round(config.plant_hz / config.rate_hz)
    warmup = 5
    answers = [
        [
            (agent, encode_cmd(tick + backlog - b, tick / rate_hz, 0.01, -0.02, tick + backlog - b))
            for b in range(backlog, 0, -1)
            for agent in formation.ids
        ]
        for tick in range(warmup + ticks + 1)
    ]

    def run(count: int) -> None:
        for _ in range(count):
            for step in range(steps_per_tick):
                if step == 1:  # the answers to this tick arrive one plant step later
                    bus.pending = answers[bridge.last_tick]
                bridge.plant_step()

    from contextlib import nullcontext

    from swarm.runtime.heap import frozen_heap

    try:
        # as `swarm bridge` runs (sim_bridge/main.py): the start-up heap, here with the
        # answers made beforehand, frozen out of the collector's sight; without it the
        # full collections' scans of those answers were 1.5 us of 6.4 an agent at 1,000
        with frozen_heap() if frozen else nullcontext():
            run(warmup)
            began = time.process_time()
            run(ticks)
            return (time.process_time() - began) / ticks / n * 1e6
    finally:
        if recorder is not None:
            recorder.close()


LOCKSTEP_RATE_HZ = 100.0  # `lockstep_rtf`'s control rate, the plant at twice it


def _lockstep_formation():
    """The paper formation at `lockstep_rtf`'s rates."""
    from swarm.formation.config import with_overrides
    from swarm.formation.graph import Formation
    from swarm.tools.bench.settings import paper_config

    rate_hz = LOCKSTEP_RATE_HZ
    return Formation(with_overrides(paper_config(), rate_hz=rate_hz, plant_hz=2 * rate_hz))


def _lockstep_answers(formation, ticks: int) -> list:
    """Every agent's command for each of `ticks` ticks, encoded beforehand: the agents' work
    is not the bridge's."""
    from swarm.runtime.messages import encode_cmd

    rate_hz = LOCKSTEP_RATE_HZ
    return [
        [(a, encode_cmd(tick, tick / rate_hz, 0.01 * a, -0.02, tick)) for a in formation.ids]
        for tick in range(ticks)
    ]


def _lockstep_bridge(formation, bus):
    """A lockstep bridge on `bus` that runs until stopped, every agent joined."""
    from swarm.sim_bridge.bridge import Bridge, BridgeOptions

    options = BridgeOptions(lockstep=True)
    options.limits.duration = 1e9
    bridge = Bridge(formation, bus, options)
    for agent in formation.ids:
        bridge.joined(agent)
    return bridge


def lockstep_bridge_cpu_us(ticks: int = 1500, rounds: int = 7) -> float:
    """Lockstep bridge CPU (us) per control tick of the paper formation, best of `rounds`."""
    from swarm.sim_bridge.testing import FakeBridgeBus

    formation = _lockstep_formation()
    config = formation.config
    bus = FakeBridgeBus(formation.ids, keep=False)
    bridge = _lockstep_bridge(formation, bus)
    warmup = 100
    answers = _lockstep_answers(formation, warmup + ticks * rounds + 1)
    bus.on_tick = lambda payload: setattr(bus, "pending", answers[bridge.last_tick])
    steps_per_tick = round(config.plant_hz / config.rate_hz)
    for _ in range(warmup * steps_per_tick):
        bridge.plant_step()
    best = float("inf")
    for _ in range(rounds):
        began = time.process_time()
        for _ in range(ticks * steps_per_tick):
            bridge.plant_step()
        best = min(best, time.process_time() - began)
    return best / ticks * 1e6


def lockstep_serial_us(ticks: int = 1500, pieces: bool = True, flush_mb: float = 0.0) -> dict:
    """Median us of the lockstep bridge's serial part per tick (`serial`), and with `pieces`
    of its pieces (their timers are in `serial` then). `flush_mb`: that many MB of memory
    written just before each tick's last command is handed over, as the agents' processes
    do to the bridge's caches while they compute (2 MB: this machine's L2 per core)."""
    import statistics

    import numpy as np

    from swarm.sim_bridge.testing import FakeBridgeBus

    clock = time.perf_counter_ns
    formation = _lockstep_formation()
    config = formation.config
    warmup = 100
    answers = _lockstep_answers(formation, warmup + ticks + 1)
    stamps: dict[str, list[int]] = {"serial": []}
    last_in = [0]
    flush = np.zeros(int(flush_mb * 2**20 / 8))

    class Bus(FakeBridgeBus):
        def wait_cmds(self, count, timeout):
            out = super().wait_cmds(count, timeout)
            if not self.pending:  # the tick's last command
                if flush.size:
                    np.add(flush, 1.0, out=flush)
                last_in[0] = clock()
            return out

        def publish_tick(self, payload, numbers=None):
            stamps["serial"].append(clock() - last_in[0])
            self.pending = answers[bridge.last_tick]

    bus = Bus(formation.ids, keep=False)
    bridge = _lockstep_bridge(formation, bus)

    def timed(owner, name: str, label: str) -> None:
        inner = getattr(owner, name)
        stamps[label] = []
        times = stamps[label]

        def wrapper(*args, **kwargs):
            began = clock()
            try:
                return inner(*args, **kwargs)
            finally:
                times.append(clock() - began)

        setattr(owner, name, wrapper)

    if pieces:
        time_pieces(bridge, timed)
    steps_per_tick = round(config.plant_hz / config.rate_hz)
    for _ in range((warmup + ticks) * steps_per_tick):
        bridge.plant_step()
    out = {}
    for label, times in stamps.items():
        kept = times[len(times) * warmup // (warmup + ticks) :] or times
        out[label] = statistics.median(kept) / 1e3
    return out


def time_pieces(bridge, timed) -> None:
    """Each piece of a lockstep tick's serial part in a timer of its own."""
    timed(bridge, "decode_cmd", "decode_cmd (each)")
    timed(bridge, "hand_on_cmds", "hand_on_cmds")
    if hasattr(bridge, "_hold_all"):
        timed(bridge, "_hold_all", "  _hold_all")
    if hasattr(bridge.plant, "hold_rows"):
        timed(bridge.plant, "hold_rows", "    plant.hold_rows")
    timed(bridge.injector, "handed_on", "handed_on (each call)")
    timed(bridge, "_take_statuses", "_take_statuses (each step)")
    timed(bridge, "take_liveliness", "take_liveliness (each call)")
    timed(bridge, "deliver", "deliver (each call)")
    timed(bridge.plant, "watchdog", "plant.watchdog (each step)")
    timed(bridge.plant, "step", "plant.step (each step)")
    timed(bridge, "_housekeeping", "_housekeeping (each step)")
    timed(bridge, "_sample", "_sample")
    timed(bridge.driver, "sense_targets", "sense_targets")
    timed(bridge.sensors, "encode_all", "encode_all")
    if getattr(bridge.sensors, "_links", None) is not None:
        timed(bridge.sensors, "_measured", "  sensors._measured")
    timed(bridge.sensors._batch, "encode", "  SenseBatchEncoder.encode")
    timed(bridge, "_hand_on_senses", "_hand_on_senses (fake puts)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--backlog", type=int, default=1)
    parser.add_argument("--ticks", type=int, default=30)
    parser.add_argument("--record", help="also record to this MCAP file")
    parser.add_argument(
        "--unfrozen",
        action="store_true",
        help="wall figure without the bridge process's frozen heap (runtime/heap.py)",
    )
    parser.add_argument(
        "--lockstep", action="store_true", help="the paper formation in lockstep (see above)"
    )
    parser.add_argument(
        "--serial", action="store_true", help="with --lockstep: the serial part (see above)"
    )
    parser.add_argument(
        "--flush-mb",
        type=float,
        default=0.0,
        help="with --serial: MB written before each tick's last command (cold caches)",
    )
    parser.add_argument(
        "--profile", action="store_true", help="cProfile the run, top 20 by own time"
    )
    args = parser.parse_args()
    if args.lockstep:
        ticks = 1500 if args.ticks == 30 else args.ticks  # 30: the wall figure's default
        if args.serial:
            alone = lockstep_serial_us(ticks, False, args.flush_mb)["serial"]
            print(f"{'serial, no timers inside':32s} {alone:7.2f} us (median)")
            for label, us in lockstep_serial_us(ticks, True, args.flush_mb).items():
                print(f"{label:32s} {us:7.2f} us (median)")
        elif args.profile:
            import cProfile
            import pstats

            profile = cProfile.Profile()
            profile.runcall(lockstep_bridge_cpu_us, ticks)
            pstats.Stats(profile).sort_stats("tottime").print_stats(20)
        else:
            us = lockstep_bridge_cpu_us(ticks)
            print(f"lockstep, paper formation: bridge CPU {us:.1f} us per control tick")
    elif args.profile:
        import cProfile
        import pstats

        profile = cProfile.Profile()
        profile.runcall(
            bridge_cpu_us, args.n, args.backlog, args.ticks, args.record, frozen=not args.unfrozen
        )
        pstats.Stats(profile).sort_stats("tottime").print_stats(20)
    else:
        us = bridge_cpu_us(args.n, args.backlog, args.ticks, args.record, frozen=not args.unfrozen)
        print(
            f"n={args.n} backlog={args.backlog}: bridge CPU {us:.1f} us per agent and control tick"
        )
