"""The bridge's two time modes, apart: what a wall-clock run and a lockstep run do
differently around the plant step they share (`Bridge.plant_step`).

- `WallDriver`: plant steps on an absolute-deadline schedule; every step takes the
  commands that arrived since the last; it measures the control latency (the wall time
  from measuring a control tick to taking a command computed from that measurement,
  what `swarm bench` reads for `max_agents_50hz`) and warns when the run falls behind.
- `LockstepDriver`: plant steps back to back; at each control tick it publishes the
  tick and waits until every live agent has answered it, or has been silent for
  `lockstep_timeout` wall seconds and is declared dead.

A driver's hooks, in the order of a plant step: `take_commands(t)`; on a control tick
`sense_targets()`, `measuring(tick)` before the measurements go out, `exchange(tick, t)`
after; `forget(agent)` when an agent dies. `realtime()` and `timing()` are its part of
the verdict.
"""

from __future__ import annotations

from itertools import groupby
from typing import TYPE_CHECKING, Optional

from swarm.runtime.clock import FixedRateSchedule, TickBarrier, sleep_until
from swarm.runtime.histogram import LogHistogram
from swarm.runtime.messages import encode_tick, seq_hint
from swarm.sim_bridge import realtime
from swarm.sim_bridge.bridge_bus import Command

if TYPE_CHECKING:
    from swarm.sim_bridge.bridge import Packet

LATENCY_TICKS = 256  # control ticks whose measurement times are kept for `control_latency_us`


class WallDriver:
    mode = "wall"

    def __init__(self, bridge):
        self.bridge = bridge
        self.schedule: Optional[FixedRateSchedule] = None  # the plant steps' deadlines
        self.control_latency = LogHistogram()
        self._measured_at: dict[int, float] = {}  # tick -> wall clock of its measurements
        self._early_warning = realtime.EarlyWarning()

    def run(self) -> None:
        bridge = self.bridge
        schedule = self.schedule = FixedRateSchedule(bridge.config.plant_hz, bridge.clock())
        while not bridge.stopping:
            if not sleep_until(schedule.next_deadline, bridge.clock, lambda: bridge.stopping):
                return
            schedule.begin_tick(bridge.clock())
            latest = schedule.index - 1  # the newest plant step whose time has come
            skipped = latest - bridge.step_index
            if skipped > 0:  # a stall: the world moved on, with the commands it held
                bridge.plant.step(bridge.plant_dt, skipped)
                bridge.step_index = latest
            if bridge.plant_step():
                return

    # ---- the plant step's hooks -----------------------------------------------------------

    def take_commands(self, t: float) -> None:
        bridge = self.bridge
        taken = bridge.bus.take_cmds()
        if not taken:
            return
        if bridge.injector.passthrough and len(taken) > 1:
            packets = self._newest_only(taken, t)
        else:
            packets = bridge.decode_cmds(taken)
        now, measured_at, latency = bridge.clock(), self._measured_at, self.control_latency
        scenario = bridge.scenario
        # Without faults (and without peer links) the commands skip the fault seam: they are
        # held together at this step's `Bridge.deliver`, where the seam would hand them on
        # (`Bridge.takes_direct`), counted as `submit` would count them.
        direct = bridge.takes_direct()
        kept = [item for item in packets if item[1] is not None]
        if scenario is not None:
            ledgers, silenced = bridge.ledger, scenario.silenced
            heard = []
            for agent, packet in kept:
                if silenced(agent):
                    ledgers[agent].cmd_discarded += 1  # sent before its SIGKILL or SIGSTOP
                else:
                    heard.append((agent, packet))
            kept = heard
        # The latency of a run of commands answering the same tick is one value (one `now`,
        # one measurement time): its bucket is found once (`LogHistogram.add_repeated`), the
        # runs in arrival order.
        for sense_seq, run in groupby([packet.cmd.sense_seq for _, packet in kept]):
            measured = measured_at.get(sense_seq)
            if measured is not None:
                latency.add_repeated(now - measured, sum(1 for _ in run))
        if direct:
            bridge.taken.extend(kept)
            bridge.injector.handed_on("cmd", [agent for agent, _ in kept])
        else:
            for agent, packet in kept:
                bridge.submit_cmd(agent, packet, t)

    def _newest_only(self, taken: list[tuple[int, bytes]], t: float) -> list[tuple[int, Packet]]:
        """Of several commands an agent sent since the last plant step, the one with the
        highest seq (the last of equals), decoded: (agent, its packet or None).

        Without faults they would all be delivered at this same plant time, and only
        the newest can be held (`Bridge._hold`). Skipping the others keeps a bridge that
        fell behind (a backlog of every agent's commands) from spending itself on
        commands it would replace at once: parsing them was most of its time in a
        starved 1,000-agent run. So the seq is read from where our agents' encoder
        writes it (`seq_hint`), or from the `Command` a ROS bus decoded, and only a
        command in neither form is parsed to learn it. The highest, not the last: a flood
        of older commands on an agent's key (a replay) must not displace its own. The others still count (received,
        discarded); a recording run parses them anyway, to record the valid ones.
        """
        last = {agent: index for index, (agent, _) in enumerate(taken)}
        bridge = self.bridge
        if len(last) == len(taken):
            return bridge.decode_cmds(taken)
        decoded: dict[int, Optional[Packet]] = {}
        best: dict[int, tuple[int, int]] = {}  # agent -> (seq, index) of its newest
        for index, (agent, payload) in enumerate(taken):
            seq = payload.seq if type(payload) is Command else seq_hint(payload)
            if seq is None:
                packet = decoded[index] = bridge.decode_cmd(agent, payload)
                if packet is None:
                    continue
                seq = packet.seq
            if agent not in best or seq >= best[agent][0]:
                best[agent] = (seq, index)
        chosen = {index for _seq, index in best.values()}
        recorder = bridge.recorder
        kept = []
        for index, (agent, payload) in enumerate(taken):
            if index in chosen:
                packet = decoded[index] if index in decoded else bridge.decode_cmd(agent, payload)
                kept.append((agent, packet))
                continue
            if index in decoded:  # parsed already: counted received (and malformed, if it was)
                if decoded[index] is None:
                    continue
                if recorder.active:
                    recorder.cmd_raw(
                        agent, payload, t, sent_at=t, delivered_at=t, age=0.0, fault=None
                    )
                bridge.ledger[agent].cmd_discarded += 1
                continue
            if not recorder.active:
                bridge.ledger[agent].cmd_received += 1
            else:
                packet = bridge.decode_cmd(agent, payload)  # counts it received (or malformed)
                if packet is None:
                    continue
                recorder.cmd_raw(agent, payload, t, sent_at=t, delivered_at=t, age=0.0, fault=None)
            bridge.ledger[agent].cmd_discarded += 1
        return kept

    def sense_targets(self):
        return self.bridge.ids  # everyone: an agent not yet seen alive may still listen

    def measuring(self, tick: int) -> None:
        measured_at = self._measured_at
        measured_at[tick] = self.bridge.clock()
        while next(iter(measured_at)) <= tick - LATENCY_TICKS:  # also past skipped ticks
            del measured_at[next(iter(measured_at))]

    def exchange(self, tick: int, t: float) -> None:
        pass  # the agents keep their own time

    def forget(self, agent: int) -> None:
        pass

    def falling_behind(self, t: float) -> Optional[dict]:
        """The assessment, the first time it says the run is falling behind, else None."""
        return self._early_warning.check(self, t)

    # ---- the verdict's part -----------------------------------------------------------------

    def realtime(self) -> dict:
        return realtime.assess(realtime.figures_of(self))

    def timing(self) -> dict:
        if not self.control_latency.count:
            return {}
        # from a bounded histogram: within 1 % above the nearest rank (runtime/histogram.py)
        return {"control_latency_us": self.control_latency.summary_us()}


class LockstepDriver:
    mode = "lockstep"

    def __init__(self, bridge):
        self.bridge = bridge
        self.barrier = TickBarrier()
        self.exchanges = LogHistogram()  # wall s from publishing a tick to its last answer

    def run(self) -> None:
        bridge = self.bridge
        while not bridge.stopping:
            if bridge.plant_step():
                return

    # ---- the plant step's hooks -----------------------------------------------------------

    def take_commands(self, t: float) -> None:
        pass  # they answer the tick, in `exchange`

    def sense_targets(self):
        return sorted(self._awaited())  # the live agents, whose answers the tick waits for

    def _awaited(self) -> set[int]:
        bridge = self.bridge
        return bridge.alive if bridge.scenario is None else bridge.scenario.awaited(bridge.alive)

    def measuring(self, tick: int) -> None:
        pass

    def exchange(self, tick: int, t: float) -> None:
        """Publish the tick, take its answers, hand them on in agent order."""
        bridge, barrier = self.bridge, self.barrier
        began = bridge.clock()
        barrier.open(tick, self._awaited(), began)
        bridge.bus.publish_tick(encode_tick(tick, t), (tick, t))
        bridge.sample_verdict()  # while the agents compute
        bridge.record_deferred()  # and what was recorded since the last tick's answers
        answers = {}
        # without faults each wait's answers are held as they are taken, while the last
        # ones are still computed, rather than all after the last came (`Bridge.hold_cmds`)
        hold_as_taken = bridge.holds_as_taken()
        last_apart = True
        while not barrier.complete and not bridge.stopping:
            # no more commands than answers still owed: the tick can complete only with
            # the last one taken, and later ones wait for the next tick, as if one by one.
            # The first wait leaves the last answer out, so that the others are decoded while
            # it is computed rather than after it came.
            owed = len(barrier.missing)
            items = bridge.bus.wait_cmds(owed - 1 if last_apart and owed > 1 else owed, 0.05)
            last_apart = False
            bridge.take_liveliness()
            if not items:
                if barrier.timed_out(bridge.clock(), bridge.options.lockstep_timeout):
                    for agent in sorted(barrier.missing):
                        bridge.died(agent, "no answer")
                    break
                continue
            if bridge.peer is not None:
                bridge.peer.prefetch()  # the broadcasts that came before these answers
            scenario = bridge.scenario
            taken = {}
            for agent, payload in items:
                packet = bridge.decode_cmd(agent, payload)
                if packet is None:
                    continue
                if scenario is not None and scenario.silenced(agent):
                    bridge.ledger[agent].cmd_discarded += 1  # stopped or killed by its word
                    continue
                if barrier.answer(agent, packet.cmd.seq):
                    answers[agent] = taken[agent] = packet
                    if agent not in bridge.alive:  # declared dead after a timeout, but back
                        bridge.joined(agent)
                else:
                    bridge.ledger[agent].cmd_discarded += 1
                    if agent not in bridge.alive and packet.cmd.seq < tick:
                        # an answer to a tick that closed without it: it lives again, and the
                        # next tick measures it and waits for it
                        bridge.joined(agent)
            if hold_as_taken and taken:
                bridge.hold_cmds(taken, t)
        if barrier.complete and barrier.expected:
            self.exchanges.add(bridge.clock() - began)
        # in agent order: arrival order varies between runs
        bridge.hand_on_cmds(answers, t, held=hold_as_taken)

    def forget(self, agent: int) -> None:
        self.barrier.forget(agent)

    def falling_behind(self, t: float) -> None:
        return None  # no real time to keep up with (docs/realtime.md)

    # ---- the verdict's part -----------------------------------------------------------------

    def realtime(self) -> None:
        return None

    def timing(self) -> dict:
        if not self.exchanges.count:
            return {}
        summary = self.exchanges.summary_us()  # within 1 % above the nearest rank, as above
        del summary["samples"]
        return {"tick_exchange_us": summary}
