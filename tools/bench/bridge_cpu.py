"""The bridge's own CPU per agent and control tick, without a network.

The real `sim_bridge.bridge.Bridge` (wall-clock mode, no faults) on a fake bus: every
control tick it measures and "publishes" N measurements, and one plant step later N
commands answering them arrive (`--backlog B`: B commands per agent, as when the
bridge has fallen behind). Process CPU time over `--ticks` control ticks; the
commands are encoded beforehand, so only the bridge's work is timed. zenoh's own
costs (publishing, taking samples off the bus) are not in this figure.

    python -m swarm.tools.bench.bridge_cpu [--n 1000] [--backlog 1] [--record FILE.mcap] [--profile]

`--lockstep`: the paper formation at `lockstep_rtf`'s rates (100 Hz control, 200 Hz plant)
in lockstep mode instead, every agent answering each tick the moment it is published;
the figure is the bridge's CPU per control tick (best of 7 rounds of `--ticks`).

    python -m swarm.tools.bench.bridge_cpu --lockstep [--ticks 1500] [--profile]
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
) -> float:
    """Bridge CPU (us) per agent and control tick."""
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

    try:
        run(warmup)
        began = time.process_time()
        run(ticks)
        return (time.process_time() - began) / ticks / n * 1e6
    finally:
        if recorder is not None:
            recorder.close()


def lockstep_bridge_cpu_us(ticks: int = 1500, rounds: int = 7) -> float:
    """Lockstep bridge CPU (us) per control tick of the paper formation, best of `rounds`."""
    from swarm.formation.config import with_overrides
    from swarm.formation.graph import Formation
    from swarm.runtime.messages import encode_cmd
    from swarm.sim_bridge.bridge import Bridge, BridgeOptions
    from swarm.sim_bridge.testing import FakeBridgeBus
    from swarm.tools.bench.settings import paper_config

    rate_hz = 100.0
    config = with_overrides(paper_config(), rate_hz=rate_hz, plant_hz=2 * rate_hz)
    formation = Formation(config)
    bus = FakeBridgeBus(formation.ids, keep=False)
    options = BridgeOptions(lockstep=True)
    options.limits.duration = 1e9
    bridge = Bridge(formation, bus, options)
    for agent in formation.ids:
        bridge.joined(agent)
    warmup = 100
    answers = [  # encoded beforehand: the agents' work is not the bridge's
        [(a, encode_cmd(tick, tick / rate_hz, 0.01 * a, -0.02, tick)) for a in formation.ids]
        for tick in range(warmup + ticks * rounds + 1)
    ]
    bus.on_tick = lambda payload: setattr(bus, "pending", answers[bridge.last_tick])
    steps_per_tick = round(config.plant_hz / rate_hz)
    for _ in range(warmup * steps_per_tick):
        bridge.plant_step()
    best = float("inf")
    for _ in range(rounds):
        began = time.process_time()
        for _ in range(ticks * steps_per_tick):
            bridge.plant_step()
        best = min(best, time.process_time() - began)
    return best / ticks * 1e6


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--backlog", type=int, default=1)
    parser.add_argument("--ticks", type=int, default=30)
    parser.add_argument("--record", help="also record to this MCAP file")
    parser.add_argument(
        "--lockstep", action="store_true", help="the paper formation in lockstep (see above)"
    )
    parser.add_argument(
        "--profile", action="store_true", help="cProfile the run, top 20 by own time"
    )
    args = parser.parse_args()
    if args.lockstep:
        ticks = 1500 if args.ticks == 30 else args.ticks  # 30: the wall figure's default
        if args.profile:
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
        profile.runcall(bridge_cpu_us, args.n, args.backlog, args.ticks, args.record)
        pstats.Stats(profile).sort_stats("tottime").print_stats(20)
    else:
        us = bridge_cpu_us(args.n, args.backlog, args.ticks, args.record)
        print(
            f"n={args.n} backlog={args.backlog}: bridge CPU {us:.1f} us per agent and control tick"
        )
