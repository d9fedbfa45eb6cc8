"""The bridge loop: plant, sensors, fault seam, watchdog, liveliness, record.

Every plant step (plant time `t = step / plant_hz`, `Bridge.plant_step`):

1. take what arrived: commands (wall mode), statuses, liveliness changes;
2. on a control tick (every `1 / rate_hz`): record `/state`, measure every agent in
   its own frame and submit the measurements; in lockstep mode publish them, then
   the tick, and wait until every live agent has answered;
3. hand on whatever the fault seam says is due now (measurements are published,
   commands rotated into the world frame and held);
4. the watchdog zeroes commands older than `cmd_timeout`; integrate one step.

Every sense and cmd message passes through one object, `sim_bridge.faults.FaultInjector`
(`submit` / `due`, deliver-at times in plant time), so delays, losses and
duplicates mean the same in both time modes. With no faults configured it would hand
everything on at once, unchanged: then the bridge does so itself (`_direct`), and the
seam only counts (`handed_on`).

A config's `sensing:`, `plant:` and `disturbance:` sections (docs/realism.md) swap in a
sensor model and robot dynamics from `sim_bridge.realism`; without them the plant is
the ideal `Plant` and measurements are exact, as before those sections existed.

What differs between the time modes lives in `sim_bridge.drivers`: wall-clock mode
keeps plant steps on an absolute-deadline schedule, lockstep mode runs them back to
back, as fast as the agents answer. The per-agent counts and the verdict live in
`sim_bridge.ledger`; what is recorded goes to a recorder, a live viewer, or
`sim_bridge.sink.NullRecorder`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from swarm.formation.fault_streams import fault_windows
from swarm.formation.graph import Formation
from swarm.formation.leader import drive_for
from swarm.formation.metrics import EDGE_TOL, edge_errors
from swarm.formation.running_verdict import RunningVerdict
from swarm.formation.scenario import timeline_for
from swarm.runtime import bridge_events
from swarm.runtime.messages import (
    Cmd,
    DecodeError,
    StateEncoder,
    decode_cmd,
    decode_status,
    encode_cmd,
)
from swarm.runtime.signals import StopFlag
from swarm.sim_bridge import realism
from swarm.sim_bridge.bridge_bus import BridgeBus, Command
from swarm.sim_bridge.drivers import LockstepDriver, WallDriver
from swarm.sim_bridge.faults import FaultInjector
from swarm.sim_bridge.ledger import Ledger, assemble
from swarm.sim_bridge.plant import Plant
from swarm.sim_bridge.sensors import Sensors
from swarm.sim_bridge.sink import DeferredRecorder, NullRecorder

Report = Callable[[bridge_events.Event], None]  # runtime/bridge_events.py
# Seconds an agent's final status is still waited for once its liveliness token is gone: zenoh
# sends the token's undeclaration at control priority, ahead of the status put queued just
# before it, so on a loaded machine the status can arrive just after (agent/agent_bus.py,
# final_status_put).
FINAL_AFTER_TOKEN = 0.25


@dataclass
class Limits:
    duration: float = 10.0  # plant seconds
    until_converged: bool = False
    hold: float = 1.0  # plant seconds the formation must stay converged before an early stop


@dataclass(slots=True)
class Packet:
    """A message in the fault seam: its payload as on the wire, and its decoded form."""

    seq: int
    payload: bytes
    cmd: Optional[Cmd | Command] = None  # the same fields either way
    note: Optional[bytes] = None  # recorded beside a sense message (its `true_rel`)
    numbers: Optional[tuple] = None  # a sense message's numbers, for a bus that takes them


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
    def __init__(
        self,
        formation: Formation,
        bus: BridgeBus,
        options: BridgeOptions,
        recorder=None,
        report: Report = lambda event: None,
        clock: Callable[[], float] = time.monotonic,
    ):
        """`recorder`: a `sim_bridge.recorder.Recorder`, a `sim_bridge.live.Tee`, or None
        (nothing is recorded). `clock`: the wall clock (seconds)."""
        config = formation.config
        self.formation = formation
        self.config = config
        self.bus = bus
        self.options = options
        self.recorder = NullRecorder() if recorder is None else recorder
        self.report = report
        self.clock = clock
        self.seed = config.seed if options.seed is None else options.seed
        self.ids = formation.ids
        self.sensors = Sensors(formation, self.seed)
        # the ideal world's Plant and no sensor model unless the config asks (docs/realism.md)
        self.plant, self.sensing = realism.build(
            config, formation, self.seed, self.sensors, 1.0 / config.plant_hz
        )
        self.leader = drive_for(formation)  # a leader on a trajectory (formation/leader.py)
        self.timeline = timeline_for(formation)  # the scenario (formation/scenario.py)
        self.peer = None  # peer mode's stage (sim_bridge/peer_channel.py): the sensor's place
        if config.exchange == "peer":
            from swarm.sim_bridge.peer_channel import PeerStage

            self.peer = self.sensing = PeerStage(self)
        # a bus with an encoding of its own (the ROS 2 face's CDR) is handed the numbers too
        self._numbers = bool(getattr(bus, "takes_numbers", False))
        self.injector = FaultInjector(
            config.faults, self.ids, seed=self.seed, windows=fault_windows(config)
        )
        self._passthrough = self.injector.passthrough  # fixed by the config
        self.ledger = {a: Ledger() for a in self.ids}
        self.alive: set[int] = set()
        self.scenario = None  # its events as they happen (sim_bridge/scenario_events.py)
        if self.timeline is not None:
            from swarm.sim_bridge.scenario_events import ScenarioEvents

            self.scenario = ScenarioEvents(self)
        self.state_encoder = StateEncoder(self.ids)  # `state` bytes, as recorded
        self.driver = LockstepDriver(self) if options.lockstep else WallDriver(self)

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
        self._stop = StopFlag()  # set from a signal handler: no locks
        self._last_progress = -math.inf
        self._last_state = -math.inf
        self._unsampled: Optional[tuple[float, np.ndarray]] = None  # see `_sample`
        # wall mode: commands taken this plant step that skip the fault seam (`takes_direct`)
        self.taken: list[tuple[int, Packet]] = []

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
            missing = set(self.ids) - self.alive - self._absent
            self._event(bridge_events.Start(self.t, missing=sorted(missing)))
            self._last_progress = self.clock()
            self.report(self.progress(0.0))  # the start, as the recording's first /state has it
            recorder = self.recorder
            if self._defers_recording():
                self.recorder = DeferredRecorder(recorder)
            try:
                self.driver.run()
            finally:
                deferred, self.recorder = self.recorder, recorder
                if deferred is not recorder:
                    deferred.replay()
        self.sample_verdict()
        if self.running.samples == 0:  # stopped before the first tick: the start is all there is
            self._sample(0.0)
        self.alive_at_end = set(self.alive)  # agents leaving after this are not deaths
        self._event(bridge_events.Stop(self.t, reason=self.stopped_by or "signal"))
        self.report(bridge_events.Finished(self.t, stopped_by=self.stopped_by))
        self._await_final_statuses()
        return self.verdict()

    def _defers_recording(self) -> bool:
        """Whether a lockstep run records while its agents compute (`record_deferred`):
        with a recorder that only writes its file (`deferrable`), and where every record's
        arguments are values nothing changes later (the ideal plant, the sensors' own
        measurements, no peer links, no scenario) and nobody else records (a ROS 2 bus
        records its own messages)."""
        return (
            self.options.lockstep
            and getattr(self.recorder, "deferrable", False)
            and getattr(self.bus, "recorder", None) is None
            and self.peer is None
            and self.sensing is None
            and self.scenario is None
            and self.timeline is None
            and not isinstance(self.plant, realism.DynamicPlant)
        )

    def record_deferred(self) -> None:
        """Make the recorder's calls held since the last tick (sim_bridge/sink.py,
        `DeferredRecorder`), in their order; the lockstep driver calls it once a tick is
        out, while the agents compute."""
        if type(self.recorder) is DeferredRecorder:
            self.recorder.replay()

    def _wait_for_agents(self) -> None:
        began = self.clock()
        deadline = began + self.options.start_timeout
        last_report = -math.inf
        while not self.stopping:
            self.take_liveliness()
            self._take_statuses()
            self.bus.take_cmds()  # commands before the start are not for this plant
            if len(self.alive) == len(self.ids) - len(self._absent):
                return
            now = self.clock()
            if now >= deadline:
                return
            if now - last_report >= 1.0:
                last_report = now
                self.report(bridge_events.Waiting(alive=len(self.alive), n=len(self.ids)))
            # a warm pool's agents are up a few ms after its bridge: polled at 1 ms for the
            # first 50 ms (a 10 ms poll cost a pool run 5 ms on average), then at 10 ms
            time.sleep(0.001 if now - began < 0.05 else 0.01)

    def plant_step(self) -> bool:
        """Work on plant step `step_index`, then integrate it. True when the run is over."""
        step = self.step_index
        t = self.t = step / self.config.plant_hz
        self.driver.take_commands(t)
        if self.peer is not None and not self.options.lockstep:
            self.peer.take_broadcasts(t)  # lockstep: once the tick's answers are in
        self._take_statuses()
        self.take_liveliness()
        if self.scenario is not None:
            self.scenario.step(t)
        tick = math.floor(step * self.config.rate_hz / self.config.plant_hz + 1e-9)
        if tick > self.last_tick:
            if tick > self.last_tick + 1 and self.last_tick >= 0:
                self.bridge_overruns += tick - self.last_tick - 1
            self.last_tick = tick
            if self._control_tick(tick, t):
                return True
        elif t >= self.options.limits.duration - 1e-9:
            # between control ticks (a rate_hz slower than 1 / duration): the run still
            # ends on time, with the positions of now sampled as a tick would have them
            self._sample(t)
            self.stop("duration")
            return True
        self.deliver(t)
        self.plant.watchdog(t, self.config.cmd_timeout)
        self.plant.step(self.plant_dt)
        if self.timeline is not None:
            self.timeline.push(self.plant, self.plant_dt)
        if self.leader is not None:
            self.leader.drive(self.plant, (step + 1) / self.config.plant_hz)
        self.step_index = step + 1
        self._housekeeping()
        return False

    def _control_tick(self, tick: int, t: float) -> bool:
        """Record, measure, exchange (lockstep). True if the run ends at this tick."""
        p = self.plant.p
        # in lockstep the verdict may take its sample once the tick is out (`sample_verdict`),
        # off the path from the last answer to the next tick; not when it decides the stop
        self._sample(t, verdict_later=self.options.lockstep and not self._stops_converged)
        if self._limit_reached(t):
            self.sample_verdict()
            return True
        self.driver.measuring(tick)
        targets = self.driver.sense_targets()
        if self.sensing is None:
            encoded = self.sensors.encode_all(tick, t, p, targets)
            blind = ()
            if self.timeline is not None and self.timeline.blind:
                encoded = self._blind(encoded, tick, t, p)
                blind = self.timeline.blind  # their messages are not the sensors' numbers
            numbers = (
                self.sensors.numbers_of(tick, t, [a for a in encoded if a not in blind])
                if self._numbers
                else {}
            )
            if self.taken:  # the seam would hand them on first
                self._hold_taken(t)
            if self._direct():
                self._hand_on_senses(encoded, t, numbers=numbers)
            else:
                for agent, payload in encoded.items():
                    self._submit_sense(agent, tick, payload, t, numbers=numbers.get(agent))
        else:
            encoded = self.sensing.encode_all(tick, t, p, targets)
            if self.taken:
                self._hold_taken(t)
            if self._direct():
                self._hand_on_senses(encoded, t, notes=True)
            else:
                for agent, (payload, note) in encoded.items():
                    self._submit_sense(agent, tick, payload, t, note)
        self.deliver(t)
        self.driver.exchange(tick, t)
        if self.peer is not None and self.options.lockstep:
            self.peer.take_broadcasts(t)  # each came just before its agent's answer
        return False

    @property
    def _stops_converged(self) -> bool:
        return self.options.limits.until_converged

    def _limit_reached(self, t: float) -> bool:
        limits = self.options.limits
        if limits.until_converged:
            # the sample `_sample` just gave the running verdict: these positions, this tolerance
            if self.running.last_converged:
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

    def _blind(self, encoded: dict, tick: int, t: float, p) -> dict:
        """A failed sensor's measurement: its blind links' parents listed unseen."""
        from swarm.runtime.messages import encode_sense

        for agent, unseen in self.timeline.blind.items():
            if agent in encoded:
                rel = self.sensors.rel(p, agent)
                seen = {nb: value for nb, value in rel.items() if nb not in unseen}
                encoded[agent] = encode_sense(tick, t, seen, unseen)
        return encoded

    @property
    def _absent(self) -> set[int]:
        """Agents the scenario has not started, or has killed."""
        return set() if self.scenario is None else self.scenario.out

    # ---- messages ------------------------------------------------------------------------------

    def _direct(self) -> bool:
        """Whether messages may skip the fault seam: no faults configured (it would hand each
        on at once, unchanged) and nothing waiting in it, so nothing is handed on out of order."""
        return self._passthrough and not self.injector.pending

    def takes_direct(self) -> bool:
        """Whether the wall driver may hand the commands it takes to `taken` instead of the
        fault seam: no faults and nothing waiting in the seam (`_direct`), and no peer
        stage (whose deliveries come first in `deliver`)."""
        return self.peer is None and self._direct()

    def _hold_taken(self, t: float) -> None:
        """Hold the commands in `taken` (distinct agents, in arrival order) at `t`, at the
        point where the seam would have handed them on (`deliver`, or before a tick's
        measurements, which the seam would have queued behind them): the same holds, counts
        and records, in the same order, as `submit_cmd` and `deliver` without faults, with
        one `_hold_all` for the lot instead of a `Delivery` and a `_hold` each."""
        taken = self.taken
        self.taken = []
        order = [agent for agent, _ in taken]
        self._hold_all(order, dict(taken), t)
        recorder = self.recorder
        if recorder.active:
            for agent, packet in taken:
                recorder.cmd_raw(
                    agent, packet.payload, t, sent_at=t, delivered_at=t, age=0.0, fault=None
                )

    def _hand_on_senses(
        self, encoded: dict, t: float, notes: bool = False, numbers: Optional[dict] = None
    ) -> None:
        """Publish measurements sent at `t` as the fault seam would without faults: each at
        once, in order, counted sent and delivered. `notes`: the values are (payload, note).
        `numbers`: agent -> the numbers of its measurement, for a bus that takes them."""
        bus, recorder, ledgers = self.bus, self.recorder, self.ledger
        recording = recorder.active
        if not (recording or notes or numbers):  # a lockstep tick's usual case: counts and puts
            publish = bus.publish_sense
            for agent, payload in encoded.items():
                ledger = ledgers[agent]
                ledger.sense_sent += 1
                publish(agent, payload, None)
                ledger.sense_delivered += 1
            self.injector.handed_on("sense", encoded)
            return
        numbers = numbers or {}
        for agent, payload in encoded.items():
            note = None
            if notes:
                payload, note = payload
            ledger = ledgers[agent]
            ledger.sense_sent += 1
            bus.publish_sense(agent, payload, numbers.get(agent))
            ledger.sense_delivered += 1
            if recording:
                recorder.sense_raw(
                    agent, payload, t, sent_at=t, delivered_at=t, age=0.0, fault=None, extra=note
                )
        self.injector.handed_on("sense", encoded)

    def holds_as_taken(self) -> bool:
        """Whether a lockstep tick's answers may be held as they are taken (`hold_cmds`):
        without faults, where they skip the seam. Each is held once taken, as on the wall
        clock, so an agent declared dead later in the tick stays zeroed; the holds of all
        but the last answers are then made while the last ones are still computed, off the
        path from the last answer to the next tick (benchmarks/README.md)."""
        return self._direct()

    def hold_cmds(self, packets: dict, t: float) -> None:
        """Hold the commands of one wait of a lockstep tick (agent -> its packet) now, in
        agent order; `hand_on_cmds(..., held=True)` records them once the tick is in."""
        self._hold_all(sorted(packets), packets, t)

    def hand_on_cmds(self, packets: dict, t: float, held: bool = False) -> None:
        """Commands sent at `t` (agent -> its packet), in agent order, into the fault seam and
        on to the plant as far as it lets them now. `held`: without faults, already held
        as they were taken (`hold_cmds`): only recorded and counted here."""
        if not held and not self._direct():
            for agent in sorted(packets):
                self.submit_cmd(agent, packets[agent], t)
            self.deliver(t)
            return
        order = sorted(packets)
        if not held:
            self._hold_all(order, packets, t)
        recorder = self.recorder
        if recorder.active:  # after the holds: they record nothing, so the order is the same
            for agent in order:
                recorder.cmd_raw(
                    agent, packets[agent].payload, t, sent_at=t, delivered_at=t, age=0.0, fault=None
                )
        self.injector.handed_on("cmd", packets)

    def _hold_all(self, order: list[int], packets: dict, t: float) -> None:
        """`_hold` of each of `order`'s commands delivered at `t`, for the ideal plant in one
        `Plant.hold_rows`: a lockstep tick's ten holds, on the path from its last command
        to the next tick, 11 us warm against ten `_hold` calls' 15 (cold the two are level:
        benchmarks/README.md, "The bridge's serial part"). The same decisions, counts and
        bits as `_hold` (the rotation is `Sensors.to_world`'s, on the same floats)."""
        plant = self.plant
        if type(plant) is not Plant or len(order) < 2:  # a model's own hold, or nothing to gain
            for agent in order:
                self._hold(agent, packets[agent].cmd, t)
            return
        ledgers, timeout = self.ledger, self.config.cmd_timeout
        since = plant.held_times()
        cos, sin = self.sensors.cosines()
        rows: list[int] = []
        world_x: list[float] = []
        world_y: list[float] = []
        for agent in order:
            cmd = packets[agent].cmd
            ledger = ledgers[agent]
            row = agent - 1
            if cmd.seq > ledger.held_seq or t - since[row] > timeout:  # as in `_hold`
                ux, uy = cmd.u
                c, s = cos[row], sin[row]
                rows.append(row)
                world_x.append(c * ux - s * uy)
                world_y.append(s * ux + c * uy)
                ledger.held_seq = cmd.seq
                ledger.cmd_delivered += 1
            else:
                ledger.cmd_discarded += 1
        if rows:
            plant.hold_rows(rows, world_x, world_y, t)

    def _submit_sense(
        self,
        agent: int,
        seq: int,
        payload: bytes,
        t: float,
        note: Optional[bytes] = None,
        numbers: Optional[tuple] = None,
    ) -> None:
        ledger = self.ledger[agent]
        ledger.sense_sent += 1
        packet = Packet(seq, payload, note=note, numbers=numbers)
        if not self.injector.submit(agent, "sense", packet, t):
            ledger.sense_dropped += 1
            self.recorder.sense_raw(
                agent, payload, t, sent_at=t, delivered_at=None, age=None, fault="drop", extra=note
            )

    def decode_cmd(self, agent: int, payload) -> Optional[Packet]:
        """An agent's command (its JSON, or a bus's `Command`), counted received (and
        malformed: None)."""
        ledger = self.ledger[agent]
        ledger.cmd_received += 1
        if type(payload) is Command:  # decoded by the bus: its JSON is written to record it
            cmd = payload
            if not self.recorder.active:
                return Packet(cmd.seq, b"", cmd)
            return Packet(cmd.seq, encode_cmd(cmd.seq, cmd.t, *cmd.u, cmd.sense_seq), cmd)
        try:
            cmd = decode_cmd(payload)
        except DecodeError:
            ledger.cmd_malformed += 1
            return None
        return Packet(cmd.seq, payload, cmd)

    def decode_cmds(self, taken: list) -> list[tuple[int, Optional[Packet]]]:
        """`(agent, decode_cmd(agent, payload))` of each of `taken`, in order."""
        decode = self.decode_cmd
        return [(agent, decode(agent, payload)) for agent, payload in taken]

    def submit_cmd(self, agent: int, packet: Packet, t: float) -> None:
        """Into the fault seam, at plant time `t`."""
        if not self.injector.submit(agent, "cmd", packet, t):
            self.ledger[agent].cmd_dropped += 1
            self.recorder.cmd_raw(
                agent, packet.payload, t, sent_at=t, delivered_at=None, age=None, fault="drop"
            )

    def deliver(self, t: float) -> None:
        """Hand on what the fault seam says is due at plant time `t`."""
        if self.peer is not None:
            self.peer.deliver(t)
        if self.taken:  # wall mode's commands of this step (`takes_direct`)
            self._hold_taken(t)
        if self._direct():
            return  # nothing waits in it, and without faults it has no records either
        recorder = self.recorder
        recording = recorder.active  # else its calls do nothing: spare them, per message
        for delivery in self.injector.due(t):
            agent, packet = delivery.agent, delivery.msg
            ledger = self.ledger[agent]
            if delivery.direction == "sense":
                self.bus.publish_sense(agent, packet.payload, packet.numbers)
                ledger.sense_delivered += 1
                if recording:
                    recorder.sense_raw(
                        agent,
                        packet.payload,
                        t,
                        sent_at=delivery.sent_at,
                        delivered_at=t,
                        age=t - delivery.sent_at,
                        fault=delivery.tag,
                        extra=packet.note,
                    )
                continue
            self._hold(agent, packet.cmd, t)
            if recording:
                recorder.cmd_raw(
                    agent,
                    packet.payload,
                    t,
                    sent_at=delivery.sent_at,
                    delivered_at=t,
                    age=t - delivery.sent_at,
                    fault=delivery.tag,
                )
        for record in self.injector.take_faults():
            recorder.fault(record, record["t"])

    def _hold(self, agent: int, cmd: Cmd, t: float) -> None:
        """A command delivered at `t`: held by the plant, unless it is older than the held one."""
        ledger = self.ledger[agent]
        if (  # newer, or the held one timed out: an agent that restarted counts from 0 again
            cmd.seq > ledger.held_seq
            or t - self.plant.held_since[agent - 1] > self.config.cmd_timeout
        ):
            ux, uy = self.sensors.to_world(agent, cmd.u[0], cmd.u[1])
            self.plant.hold(agent - 1, ux, uy, t)
            ledger.held_seq = cmd.seq
            ledger.cmd_delivered += 1
        else:
            ledger.cmd_discarded += 1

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
            if self.recorder.active:  # its dump is for the recording alone
                self.recorder.status(status.model_dump(mode="json"), self.t)

    # ---- liveliness ------------------------------------------------------------------------

    def take_liveliness(self) -> None:
        for agent, alive in self.bus.take_liveliness():
            if self.scenario is not None:
                self.scenario.token(agent, alive)
            if alive:
                self.joined(agent)
            else:
                self.died(agent, "liveliness")

    def joined(self, agent: int) -> None:
        if agent in self.alive or agent in self._absent:  # a killed one comes back by restart
            return
        self.alive.add(agent)
        ledger = self.ledger[agent]
        ledger.joins += 1
        ledger.held_seq = -1  # a restarted agent counts its ticks from 0 again
        self._event(bridge_events.Joined(self.t, agent=agent))

    def died(self, agent: int, reason: str) -> None:
        if agent not in self.alive:
            return
        self.alive.discard(agent)
        self.driver.forget(agent)
        self.plant.zero(agent - 1)
        if self.alive_at_end is None:  # leaving after the stop is no death
            self.ledger[agent].deaths += 1
            self._event(bridge_events.Died(self.t, agent=agent, reason=reason))

    def _event(self, event: bridge_events.Event) -> None:
        """An event of the run: recorded on /events as {"t", "kind", ...}, and reported."""
        fields = event.to_dict()
        del fields["event"]
        self.recorder.event({"t": fields.pop("t"), "kind": event.name, **fields}, self.t)
        self.report(event)

    # ---- recording and progress --------------------------------------------------------------

    def _sample(self, t: float, verdict_later: bool = False) -> None:
        """Sample the positions now for the recording and the verdict (with `verdict_later`,
        for the verdict at the next `sample_verdict`, which every control tick calls)."""
        p = self.plant.p.copy()
        if verdict_later:
            self._unsampled = (t, p)
        else:
            self.running.add(t, p)
        if not self.recorder.active:  # the rest is for the records alone (sim_bridge/sink.py)
            return
        self.recorder.state(t, p)
        if self.peer is None:
            self.recorder.scene(t, p, headings=self.plant.headings())
        else:  # the peer links too, computed only when a scene is drawn
            self.recorder.scene(t, p, headings=self.plant.headings(), links=self.peer.scene_links)
        if isinstance(self.plant, realism.DynamicPlant):
            self.recorder.plant(t, self.plant.record(t, self.ids))

    def sample_verdict(self) -> None:
        """Hand the verdict the sample `_sample` kept for later, if any."""
        if self._unsampled is not None:
            t, p = self._unsampled
            self._unsampled = None
            self.running.add(t, p)

    def _housekeeping(self) -> None:
        now = self.clock()
        t = self.step_index / self.config.plant_hz  # the plant has stepped: positions are of now
        if now - self._last_state >= self.options.state_every:
            self._last_state = now
            flat = self.plant.p.ravel().tolist()
            numbers = (t, flat) if self._numbers else None
            self.bus.publish_state(self.state_encoder.encode(t, flat), numbers)
        if now - self._last_progress >= self.options.progress_every:
            self._last_progress = now
            self.report(self.progress(t))
            judged = self.driver.falling_behind(t)
            if judged is not None:
                self._event(bridge_events.FallingBehind(self.t, realtime=judged))
        self.recorder.maybe_flush(now)

    def progress(self, t: Optional[float] = None) -> bridge_events.Progress:
        """Progress at plant time `t` (default: the current step's) of the positions now."""
        errors = edge_errors(self.formation, self.plant.p)
        worst = float(errors.max()) if errors.size else 0.0
        return bridge_events.Progress(
            t=self.t if t is None else t,
            max_edge_error=worst if math.isfinite(worst) else None,
            alive=len(self.alive),
            n=len(self.ids),
        )

    # ---- the end -------------------------------------------------------------------------------

    def _await_final_statuses(self) -> None:
        began = self.clock()
        deadline = began + self.options.finish_grace
        # The statuses come a few ms after the end: polled at 1 ms for the first 20 ms, then
        # backing off to 20 ms, so that a run does not end late for them (a warm pool's run
        # is about 0.25 s: benchmarks/README.md, "sweep_runs_per_min"; doubling from the
        # first ms on still cost it 2-4 ms)
        pause = 0.001
        gone_at: dict[int, float] = {}  # agents whose token went before their final status came
        while self.clock() < deadline:
            self._take_statuses()
            self.take_liveliness()
            self.bus.take_cmds()
            now = self.clock()
            finished = {
                a for a in self.ids if self.ledger[a].status and self.ledger[a].status.final
            }
            for agent in (self.alive_at_end or set()) - self.alive - finished:
                gone_at.setdefault(agent, now)
            waiting = [a for a in self.alive if a not in finished] + [
                a for a, at in gone_at.items() if a not in finished and now - at < FINAL_AFTER_TOKEN
            ]
            if not waiting:
                return
            time.sleep(pause)
            if self.clock() - began >= 0.02:
                pause = min(2 * pause, 0.02)

    def verdict(self) -> dict:
        self.sample_verdict()
        return assemble(self)
