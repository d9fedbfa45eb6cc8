"""The bridge loop: plant, sensors, fault seam, watchdog, liveliness, lockstep, record.

Every plant step (plant time `t = step / plant_hz`):

1. take what arrived: commands (wall mode), statuses, liveliness changes;
2. on a control tick (every `1 / rate_hz`): record `/state`, measure every agent in
   its own frame and submit the measurements; in lockstep mode publish them, then
   the tick, and wait until every live agent has answered;
3. hand on whatever the fault seam says is due now (measurements are published,
   commands rotated into the world frame and held);
4. the watchdog zeroes commands older than `cmd_timeout`; integrate one step.

Every sense and cmd message passes through one object, `sim_bridge.faults.FaultInjector`
(`submit` / `due`, deliver-at times in plant time), so delays, losses and
duplicates mean the same in both time modes. With no faults configured it hands
everything on at once.

A config's `sensing:`, `plant:` and `disturbance:` sections (docs/realism.md) swap in a
sensor model and robot dynamics from `sim_bridge.realism`; without them the plant is
the ideal `Plant` and measurements are exact, as before those sections existed.

Wall-clock mode keeps plant steps on an absolute-deadline schedule; lockstep mode
runs them back to back, as fast as the agents answer. In wall mode the verdict's
`control_latency_us` is the wall time from measuring a control tick to taking a
command computed from that measurement (what `swarm bench` reads for `max_agents_50hz`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from formation.graph import Formation
from formation.metrics import EDGE_TOL, edge_errors, is_converged
from formation.running_verdict import RunningVerdict
from runtime.clock import FixedRateSchedule, TickBarrier, sleep_until
from runtime.exit_codes import EXIT_NOT_CONVERGED, EXIT_OK
from runtime.histogram import LogHistogram
from runtime.messages import (
    Cmd,
    DecodeError,
    StateEncoder,
    Status,
    decode_cmd,
    decode_status,
    encode_tick,
)
from runtime.signals import StopFlag
from sim_bridge import realism, realtime
from sim_bridge.bus import BridgeBus
from sim_bridge.faults import FaultInjector
from sim_bridge.sensors import Sensors

Report = Callable[[dict], None]
LATENCY_TICKS = 256  # control ticks whose measurement times are kept for `control_latency_us`


@dataclass
class Limits:
    duration: float = 10.0  # plant seconds
    until_converged: bool = False
    hold: float = 1.0  # plant seconds the formation must stay converged before an early stop


@dataclass
class Ledger:
    """The bridge's own counts for one agent."""

    cmd_received: int = 0
    cmd_malformed: int = 0
    cmd_dropped: int = 0  # lost by the fault seam
    cmd_delivered: int = 0  # handed to the plant
    cmd_discarded: int = 0  # delivered but older than the held one, or for a past lockstep tick
    sense_sent: int = 0
    sense_dropped: int = 0
    sense_delivered: int = 0
    status_malformed: int = 0
    joins: int = 0
    deaths: int = 0
    held_seq: int = -1
    status: Optional[Status] = None


@dataclass(slots=True)
class Packet:
    """A message in the fault seam: its payload as on the wire, and its decoded form."""

    seq: int
    payload: bytes
    cmd: Optional[Cmd] = None
    note: Optional[bytes] = None  # recorded beside a sense message (its `true_rel`)


@dataclass
class BridgeOptions:
    lockstep: bool = False
    seed: Optional[int] = None  # None: the config's seed
    lockstep_timeout: float = 2.0  # wall s without an answer before an agent is declared dead
    start_timeout: float = 30.0  # wall s to wait for every agent before starting anyway
    finish_grace: float = 0.0  # wall s to wait for the agents' final statuses at the end
    progress_every: float = 0.5  # wall s between progress reports
    state_every: float = 0.1  # wall s between ground-truth publications on `state`
    run: str = ""
    limits: Limits = field(default_factory=Limits)
    tolerance: float = EDGE_TOL  # relative edge error that counts as converged


class Bridge:
    def __init__(self, formation: Formation, bus: BridgeBus, options: BridgeOptions,
                 recorder=None, report: Report = lambda event: None,
                 clock: Callable[[], float] = time.monotonic):
        config = formation.config
        self.formation = formation
        self.config = config
        self.bus = bus
        self.options = options
        self.recorder = recorder
        self.report = report
        self.clock = clock
        self.seed = config.seed if options.seed is None else options.seed
        self.ids = formation.ids
        self.sensors = Sensors(formation, self.seed)
        # the ideal world's Plant and no sensor model unless the config asks (docs/realism.md)
        self.plant, self.sensing = realism.build(config, formation, self.seed, self.sensors,
                                                 1.0 / config.plant_hz)
        self.injector = FaultInjector(config.faults, self.ids, seed=self.seed)
        self.ledger = {a: Ledger() for a in self.ids}
        self.alive: set[int] = set()
        self.barrier = TickBarrier()
        self.state = StateEncoder(self.ids)  # the `state` key's bytes, as recorded

        self.plant_dt = 1.0 / config.plant_hz
        self.step_index = 0  # the next plant step to work on
        self.last_tick = -1
        self.t = 0.0
        # the verdict as the run goes: memory does not grow with the run (docs/realtime.md)
        self.running = RunningVerdict(formation, tol=options.tolerance)
        self.converged_since: Optional[float] = None
        self.stopped_by: Optional[str] = None
        self.started = False
        self.alive_at_end: Optional[set[int]] = None
        self.bridge_overruns = 0  # control ticks the bridge itself missed (wall mode)
        self.exchange = LogHistogram()  # lockstep: wall s from publishing a tick to its last answer
        # wall mode: wall s from measuring a tick to taking a command computed from it
        self.control_latency = LogHistogram()
        self.wall_schedule: Optional[FixedRateSchedule] = None  # the plant steps' deadlines
        self._early_warning = realtime.EarlyWarning()
        self._measured_at: dict[int, float] = {}  # tick -> wall clock of its measurements, recent ticks
        self._stop = StopFlag()  # set from a signal handler: no locks
        self._last_progress = -math.inf
        self._last_state = -math.inf

    # ---- control from outside --------------------------------------------------------------

    def stop(self, reason: str = "signal") -> None:
        """Ask the run to end (safe from a signal handler)."""
        if self.stopped_by is None:
            self.stopped_by = reason
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    # ---- the run ---------------------------------------------------------------------------

    def run(self) -> dict:
        """Wait for the agents, run until a limit or `stop()`, then return the verdict."""
        self._wait_for_agents()
        if not self.stopping:
            self.started = True
            self._event("start", missing=sorted(set(self.ids) - self.alive))
            self._last_progress = self.clock()
            self.report(self.progress(0.0))  # the start, as the recording's first /state has it
            if self.options.lockstep:
                self._run_lockstep()
            else:
                self._run_wall()
        if self.running.samples == 0:  # stopped before the first tick: the start is all there is
            self._sample(0.0)
        self.alive_at_end = set(self.alive)  # agents leaving after this are not deaths
        self._event("stop", reason=self.stopped_by or "signal")
        self.report({"event": "finished", "t": self.t, "stopped_by": self.stopped_by})
        self._await_final_statuses()
        return self.verdict()

    def _wait_for_agents(self) -> None:
        deadline = self.clock() + self.options.start_timeout
        last_report = -math.inf
        while not self.stopping:
            self._take_liveliness()
            self._take_statuses()
            self.bus.take_cmds()  # commands before the start are not for this plant
            if len(self.alive) == len(self.ids):
                return
            now = self.clock()
            if now >= deadline:
                return
            if now - last_report >= 1.0:
                last_report = now
                self.report({"event": "waiting", "alive": len(self.alive), "n": len(self.ids)})
            time.sleep(0.01)

    def _run_wall(self) -> None:
        schedule = self.wall_schedule = FixedRateSchedule(self.config.plant_hz, self.clock())
        while not self.stopping:
            if not sleep_until(schedule.next_deadline, self.clock, self._stop.is_set):
                return
            schedule.begin_tick(self.clock())
            latest = schedule.index - 1  # the newest plant step whose time has come
            skipped = latest - self.step_index
            if skipped > 0:  # a stall: the world moved on, with the commands it held
                self.plant.step(self.plant_dt, skipped)
                self.step_index = latest
            if self._plant_step():
                return

    def _run_lockstep(self) -> None:
        while not self.stopping:
            if self._plant_step():
                return

    def _plant_step(self) -> bool:
        """Work on plant step `step_index`, then integrate it. True when the run is over."""
        step = self.step_index
        t = self.t = step / self.config.plant_hz
        if not self.options.lockstep:
            self._take_cmds(t)
        self._take_statuses()
        self._take_liveliness()
        tick = math.floor(step * self.config.rate_hz / self.config.plant_hz + 1e-9)
        if tick > self.last_tick:
            if tick > self.last_tick + 1 and self.last_tick >= 0:
                self.bridge_overruns += tick - self.last_tick - 1
            self.last_tick = tick
            if self._control_tick(tick, t):
                return True
        self._deliver(t)
        self._watchdog(t)
        self.plant.step(self.plant_dt)
        self.step_index = step + 1
        self._housekeeping(t)
        return False

    def _control_tick(self, tick: int, t: float) -> bool:
        """Record, measure, (lockstep: exchange). True if the run ends at this tick."""
        p = self.plant.p
        self._sample(t)
        if self._limit_reached(t, p):
            return True
        if not self.options.lockstep:
            measured_at = self._measured_at
            measured_at[tick] = self.clock()
            while next(iter(measured_at)) <= tick - LATENCY_TICKS:  # also past skipped ticks
                del measured_at[next(iter(measured_at))]
        targets = self._sense_targets()
        if self.sensing is None:
            for agent, payload in self.sensors.encode_all(tick, t, p, targets).items():
                self._submit_sense(agent, tick, payload, t)
        else:
            for agent, (payload, note) in self.sensing.encode_all(tick, t, p, targets).items():
                self._submit_sense(agent, tick, payload, t, note)
        self._deliver(t)
        if self.options.lockstep:
            self._lockstep_exchange(tick, t)
            self._deliver(t)
        return False

    def _sense_targets(self):
        # Wall mode measures everyone (an agent that is not yet seen alive may still listen);
        # lockstep only the live ones, whose answers the tick waits for.
        return sorted(self.alive) if self.options.lockstep else self.ids

    def _limit_reached(self, t: float, p: np.ndarray) -> bool:
        limits = self.options.limits
        if limits.until_converged:
            if bool(is_converged(self.formation, p, self.options.tolerance)):
                if self.converged_since is None:
                    self.converged_since = t
                if t - self.converged_since >= limits.hold - 1e-9:
                    self.stop("converged")
                    return True
            else:
                self.converged_since = None
        if t >= limits.duration - 1e-9:
            self.stop("duration")
            return True
        return False

    # ---- lockstep ----------------------------------------------------------------------------

    def _lockstep_exchange(self, tick: int, t: float) -> None:
        began = self.clock()
        self.barrier.open(tick, self.alive, began)
        self.bus.publish_tick(encode_tick(tick, t))
        answers: dict[int, Packet] = {}
        while not self.barrier.complete and not self.stopping:
            item = self.bus.wait_cmd(0.05)
            self._take_liveliness()
            if item is None:
                if self.barrier.timed_out(self.clock(), self.options.lockstep_timeout):
                    for agent in sorted(self.barrier.missing):
                        self._died(agent, t, "no answer")
                    break
                continue
            agent, payload = item
            packet = self._decode_cmd(agent, payload, t)
            if packet is None:
                continue
            if self.barrier.answer(agent, packet.cmd.seq):
                answers[agent] = packet
                if agent not in self.alive:  # declared dead after a timeout, but back
                    self._joined(agent, t)
            else:
                self.ledger[agent].cmd_discarded += 1
        if self.barrier.complete and self.barrier.expected:
            self.exchange.add(self.clock() - began)
        for agent in sorted(answers):  # arrival order varies between runs; this order does not
            self._submit_cmd(agent, answers[agent], t)

    # ---- messages ------------------------------------------------------------------------------

    def _submit_sense(self, agent: int, seq: int, payload: bytes, t: float,
                      note: Optional[bytes] = None) -> None:
        ledger = self.ledger[agent]
        ledger.sense_sent += 1
        if not self.injector.submit(agent, "sense", Packet(seq, payload, note=note), t):
            ledger.sense_dropped += 1
            if self.recorder is not None:
                self.recorder.sense_raw(agent, payload, t, sent_at=t, delivered_at=None, age=None,
                                        fault="drop", extra=note)

    def _decode_cmd(self, agent: int, payload: bytes, t: float) -> Optional[Packet]:
        ledger = self.ledger[agent]
        ledger.cmd_received += 1
        try:
            cmd = decode_cmd(payload)
        except DecodeError:
            ledger.cmd_malformed += 1
            return None
        return Packet(cmd.seq, payload, cmd)

    def _take_cmds(self, t: float) -> None:
        taken = self.bus.take_cmds()
        if not taken:
            return
        if self.injector.passthrough and len(taken) > 1:
            taken = self._newest_only(taken, t)
        now, measured_at, latency = self.clock(), self._measured_at, self.control_latency
        for agent, payload in taken:
            packet = self._decode_cmd(agent, payload, t)
            if packet is None:
                continue
            measured = measured_at.get(packet.cmd.sense_seq)
            if measured is not None:
                latency.add(now - measured)
            self._submit_cmd(agent, packet, t)

    def _newest_only(self, taken: list[tuple[int, bytes]], t: float) -> list[tuple[int, bytes]]:
        """Of several commands an agent sent since the last plant step, the last one.

        Without faults they would all be delivered at this same plant time, each
        replacing the one before, so only the last can reach the plant. Skipping the
        others keeps a bridge that fell behind (a backlog of every agent's commands)
        from spending itself on commands it would replace at once: parsing them was
        most of its time in a starved 1,000-agent run. They still count (received,
        discarded); a recording run parses them anyway, to record the valid ones.
        """
        last = {agent: index for index, (agent, _) in enumerate(taken)}
        if len(last) == len(taken):
            return taken
        kept = []
        for index, (agent, payload) in enumerate(taken):
            if last[agent] == index:
                kept.append((agent, payload))
                continue
            if self.recorder is None:
                self.ledger[agent].cmd_received += 1
            else:
                packet = self._decode_cmd(agent, payload, t)  # counts it received (or malformed)
                if packet is None:
                    continue
                self.recorder.cmd_raw(agent, payload, t, sent_at=t, delivered_at=t, age=0.0, fault=None)
            self.ledger[agent].cmd_discarded += 1
        return kept

    def _submit_cmd(self, agent: int, packet: Packet, t: float) -> None:
        if not self.injector.submit(agent, "cmd", packet, t):
            self.ledger[agent].cmd_dropped += 1
            if self.recorder is not None:
                self.recorder.cmd_raw(agent, packet.payload, t, sent_at=t, delivered_at=None, age=None,
                                      fault="drop")

    def _deliver(self, t: float) -> None:
        recorder = self.recorder
        for delivery in self.injector.due(t):
            agent, packet = delivery.agent, delivery.msg
            ledger = self.ledger[agent]
            if delivery.direction == "sense":
                self.bus.publish_sense(agent, packet.payload)
                ledger.sense_delivered += 1
                if recorder is not None:
                    recorder.sense_raw(agent, packet.payload, t, sent_at=delivery.sent_at, delivered_at=t,
                                       age=t - delivery.sent_at, fault=delivery.tag,
                                       extra=packet.note)
                continue
            cmd = packet.cmd
            newer = cmd.seq > ledger.held_seq
            timed_out = t - self.plant.held_since[agent - 1] > self.config.cmd_timeout
            if newer or timed_out:  # an agent that restarted counts from 0 again
                ux, uy = self.sensors.to_world(agent, cmd.u[0], cmd.u[1])
                self.plant.hold(agent - 1, ux, uy, t)
                ledger.held_seq = cmd.seq
                ledger.cmd_delivered += 1
            else:
                ledger.cmd_discarded += 1
            if recorder is not None:
                recorder.cmd_raw(agent, packet.payload, t, sent_at=delivery.sent_at, delivered_at=t,
                                 age=t - delivery.sent_at, fault=delivery.tag)
        if recorder is not None:
            for record in self.injector.take_faults():
                recorder.fault(record, record["t"])
        else:
            self.injector.take_faults()

    def _watchdog(self, t: float) -> None:
        self.plant.watchdog(t, self.config.cmd_timeout)

    def _take_statuses(self) -> None:
        for agent, payload in self.bus.take_statuses():
            ledger = self.ledger[agent]
            try:
                status = decode_status(payload)
            except DecodeError:
                ledger.status_malformed += 1
                continue
            if status.id != agent:
                ledger.status_malformed += 1
                continue
            ledger.status = status
            if self.recorder is not None:
                self.recorder.status(status.model_dump(mode="json"), self.t)

    # ---- liveliness ------------------------------------------------------------------------

    def _take_liveliness(self) -> None:
        for agent, alive in self.bus.take_liveliness():
            if alive:
                self._joined(agent, self.t)
            else:
                self._died(agent, self.t, "liveliness")

    def _joined(self, agent: int, t: float) -> None:
        if agent in self.alive:
            return
        self.alive.add(agent)
        ledger = self.ledger[agent]
        ledger.joins += 1
        ledger.held_seq = -1  # a restarted agent counts its ticks from 0 again
        self._event("joined", agent=agent)

    def _died(self, agent: int, t: float, reason: str) -> None:
        if agent not in self.alive:
            return
        self.alive.discard(agent)
        self.barrier.forget(agent)
        self.plant.zero(agent - 1)
        if self.alive_at_end is None:  # leaving after the stop is no death
            self.ledger[agent].deaths += 1
            self._event("died", agent=agent, reason=reason)

    def _event(self, kind: str, **fields) -> None:
        record = {"t": self.t, "kind": kind, **fields}
        if self.recorder is not None:
            self.recorder.event(record, self.t)
        self.report({"event": kind, **{k: v for k, v in record.items() if k != "kind"}})

    # ---- recording and progress --------------------------------------------------------------

    def _sample(self, t: float) -> None:
        p = self.plant.p.copy()
        self.running.add(t, p)
        if self.recorder is not None:
            self.recorder.state(t, p)
            self.recorder.scene(t, p, headings=self.plant.headings())
            if isinstance(self.plant, realism.DynamicPlant):
                self.recorder.plant(t, self.plant.record(t, self.ids))

    def _housekeeping(self, t: float) -> None:
        now = self.clock()
        t = self.step_index / self.config.plant_hz  # the plant has stepped: positions are of now
        if now - self._last_state >= self.options.state_every:
            self._last_state = now
            self.bus.publish_state(self.state.encode(t, self.plant.p.ravel().tolist()))
        if now - self._last_progress >= self.options.progress_every:
            self._last_progress = now
            self.report(self.progress(t))
            judged = self._early_warning.check(self, t)
            if judged is not None:
                self._event("falling_behind", realtime=judged)
        if self.recorder is not None:
            self.recorder.maybe_flush(now)

    def progress(self, t: Optional[float] = None) -> dict:
        """Progress at plant time `t` (default: the current step's) of the positions now."""
        errors = edge_errors(self.formation, self.plant.p)
        worst = float(errors.max()) if errors.size else 0.0
        return {"event": "progress", "t": self.t if t is None else t,
                "max_edge_error": worst if math.isfinite(worst) else None,
                "alive": len(self.alive), "n": len(self.ids)}

    # ---- the end -------------------------------------------------------------------------------

    def _await_final_statuses(self) -> None:
        deadline = self.clock() + self.options.finish_grace
        while self.clock() < deadline:
            self._take_statuses()
            self._take_liveliness()
            self.bus.take_cmds()
            waiting = [a for a in self.alive if not (self.ledger[a].status and self.ledger[a].status.final)]
            if not waiting:
                return
            time.sleep(0.02)

    def per_agent(self) -> dict[str, dict]:
        table = {}
        alive = self.alive if self.alive_at_end is None else self.alive_at_end
        for agent in self.ids:
            ledger = self.ledger[agent]
            status = ledger.status
            table[str(agent)] = {
                "alive": agent in alive,
                "overruns": None if status is None else status.overruns,
                "late_ticks": None if status is None else status.late_ticks,
                "max_lateness_us": None if status is None else status.max_lateness_us,
                "stale_ticks": None if status is None else status.stale_ticks,
                "sent": None if status is None else status.sent,
                "delivered": ledger.cmd_delivered,
                "dropped": ledger.cmd_dropped + ledger.cmd_discarded,  # kept: lost + superseded
                "lost": ledger.cmd_dropped,  # by the fault seam
                "superseded": ledger.cmd_discarded,  # a newer one was held, or its tick had passed
                "malformed": ledger.cmd_malformed + ledger.status_malformed
                + (0 if status is None else status.malformed),
                "sense_sent": ledger.sense_sent,
                "sense_delivered": ledger.sense_delivered,
                "sense_dropped": ledger.sense_dropped,
                "watchdog": int(self.plant.watchdog_zeroed[agent - 1]),
                "joins": ledger.joins,
                "deaths": ledger.deaths,
            }
        return table

    def verdict(self) -> dict:
        verdict = self.running.result()
        verdict.update({
            "run": self.options.run,
            "mode": "lockstep" if self.options.lockstep else "wall",
            "seed": self.seed,
            "stopped_by": self.stopped_by,
            "agents": len(self.ids),
            "agents_alive": len(self.alive if self.alive_at_end is None else self.alive_at_end),
            "bridge_overruns": self.bridge_overruns,
            "foreign_messages": getattr(self.bus, "foreign", 0),  # on our keys, from ids not in the formation
            "per_agent": self.per_agent(),
            "exit_status": EXIT_OK if verdict["converged"] else EXIT_NOT_CONVERGED,
            # lockstep has no real time to keep up with (docs/realtime.md)
            "realtime": None if self.options.lockstep
            else realtime.assess(realtime.figures_of(self)),
        })
        if self.sensing is not None:
            verdict.update(realism.sensing_verdict(self.sensing, verdict["per_agent"]))
        # from bounded histograms: within 1 % above the nearest rank (runtime/histogram.py)
        if self.exchange.count:
            summary = self.exchange.summary_us()
            del summary["samples"]
            verdict["tick_exchange_us"] = summary
        if self.control_latency.count:
            verdict["control_latency_us"] = self.control_latency.summary_us()
        return verdict
