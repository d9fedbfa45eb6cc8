"""The twin: the sampled-data system a lockstep run executes, offline, for a batch of runs.

A lockstep run (`swarm up --lockstep`) is deterministic: the bridge integrates the
plant, measures, passes every message through its fault seam and waits for every
agent's answer, all on plant time. `run_twin` computes the same thing without
processes or zenoh, for B runs at once (numpy over the batch axis), in the bridge's
order of operations and with the same floating-point operations (docs/twin.md):

    every plant step s, t = s / plant_hz:
      on a control tick (tick = floor(s rate_hz / plant_hz + 1e-9) is new):
        record the state; stop at the duration;
        measure each agent's parents in its rotated frame; submit each sense message
        to the fault seam; deliver what is due; each agent takes the newest delivered
        measurement (the newest-seq rule and the staleness guard of `agent.core`),
        applies its law (v_max saturation) or commands zero, and its command goes
        into the fault seam; deliver what is due;
      deliver what is due; the watchdog zeroes commands older than cmd_timeout;
      p += dt u (zero-order hold of each agent's last delivered command).

Faults draw from the bridge's own streams (`formation.fault_streams`). What is not
modelled: process faults (kills, stalls, restarts), agents that join late, wall-clock
timing, and any sensing or plant model other than ideal relative positions and single
integrators; `unsupported(config)` names a config the twin cannot model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from swarm.formation.config import FormationConfig
from swarm.formation.fault_streams import (
    LinkStream,
    fault_seed,
    fault_windows,
    is_trivial,
    link_rng,
    next_draws,
    window_faults,
    window_rng,
)
from swarm.formation.faults_config import DIRECTIONS
from swarm.formation.frames import frame_angles
from swarm.formation.graph import Formation
from swarm.formation.leader import drive_for
from swarm.formation.scenario import PROCESS, timeline_for
from swarm.formation.twin_plan import due_step, in_delivery_order, plan_or_none

# Mirrors of the runtime's constants (formation/ imports nothing above it);
# tests/test_twin.py checks them against agent.core and runtime.messages.
STALE_TOLERANCE = 1e-9  # agent.core.STALE_TOLERANCE
MAX_ABS = 1e9  # runtime.messages.MAX_ABS: a sense or cmd value beyond it is not sent
TICK_EPS = 1e-9  # sim_bridge.bridge: tick = floor(step * rate_hz / plant_hz + 1e-9)
LIMIT_EPS = 1e-9  # sim_bridge.bridge: a run ends at the first tick with t >= duration - 1e-9
RING_SLOTS = 8  # agent.agent_bus.LOCKSTEP_SLOTS: the lockstep agent's ring of measurements

# The formation config fields the twin models; any other with a non-default value is
# refused. Fields a schema built on FormationConfig adds (the run's `transport:`) say how
# processes talk, not what the plant does, so the twin does not look at them.
MODELLED_FIELDS = frozenset(
    {
        "name",
        "d",
        "K",
        "kappa",
        "v_max",
        "triangles",
        "extra_edges",
        "target",
        "initial",
        "rate_hz",
        "plant_hz",
        "cmd_timeout",
        "stale_after",
        "seed",
        "faults",
        "body",  # bodies and obstacles touch only the verdict (formation/bodies.py)
        "obstacles",
        "scenario",  # gusts, fault windows, sensor failures, waypoint changes; not processes
        "leader",  # the root on its trajectory, as the bridge drives it (formation/leader.py)
    }
)
SENSE, CMD = 0, 1  # direction index, as in formation.faults_config.DIRECTIONS
# a sense payload: its seq and time, the parents' 4 numbers, and whether a parent is unseen
SEQ, SENT, REL, BLIND, SENSE_WIDTH = 0, 1, 2, 6, 7


def control_ticks(rate_hz: float, plant_hz: float, count: int) -> tuple[list, list, list]:
    """The first `count` control ticks of a lockstep run: their plant steps, times and
    tick numbers, as the twin's and the bridge's step loops find them."""
    steps, times, ticks = [], [], []
    last, step = -1, 0
    while len(steps) < count:
        tick = math.floor(step * rate_hz / plant_hz + TICK_EPS)
        if tick > last:
            last = tick
            steps.append(step)
            times.append(step / plant_hz)
            ticks.append(tick)
        step += 1
    return steps, times, ticks


def unsupported(config: FormationConfig) -> Optional[str]:
    """One line saying why the twin cannot model `config`, or None if it can."""
    if config.exchange == "peer":  # its own twin (formation/exchange_twin.py)
        from swarm.formation.exchange_twin import unsupported_peer

        return unsupported_peer(config)
    for k, event in enumerate(config.scenario or []):
        if event.kind in PROCESS:
            return (
                f"scenario[{k}]: {event.kind} events are not modelled by the twin (they act on "
                "real processes: run it with swarm up)"
            )
    fields = type(config).model_fields
    for name in FormationConfig.model_fields:
        if name in MODELLED_FIELDS:
            continue
        default = fields[name].get_default(call_default_factory=True)
        if getattr(config, name) != default:
            return (
                f"the twin models ideal sensing and single-integrator robots only; "
                f"this config sets `{name}:`, which it does not model"
            )
    return None


@dataclass
class TwinBatch:
    """B runs' trajectories as a lockstep run records them on `/state`."""

    formations: list[Formation]
    times: np.ndarray  # (T,) plant time of each control tick, the same for every run
    states: np.ndarray  # (T, B, n, 2) world positions at each control tick
    ends: np.ndarray  # (B,) number of samples of each run (a run stopped early has fewer)

    def positions(self, b: int) -> np.ndarray:
        return self.states[: self.ends[b], b]

    def run_times(self, b: int) -> np.ndarray:
        return self.times[: self.ends[b]]

    def verdict(self, b: int) -> dict:
        from swarm.formation.verdict import verdict_from_states

        return verdict_from_states(self.formations[b], self.run_times(b), self.positions(b))


class _Links:
    """Every (run, agent) link of one direction: its faults, stream and pending messages.

    A pending message has a delivery time, an order (submission order on the link, which
    breaks ties as the bridge's heap does), the message's seq and its payload (a sense
    payload carries its send time). The links no outage or fault window touches have
    theirs planned at the start (`formation.twin_plan.Plan`); the others' wait in a calendar under the plant
    step at which they fall due (the first step whose time reaches their delivery time),
    so a step touches only the messages due in it, not every pending one.
    """

    def __init__(
        self,
        configs: Sequence[FormationConfig],
        seeds: Sequence[int],
        n: int,
        direction: int,
        ticks: tuple[list, list, list],
        plant_hz: float,
        width: int,
    ):
        B = len(configs)
        name = DIRECTIONS[direction]
        messages = len(ticks[0])
        self.direction, self.n, self.plant_hz = direction, n, plant_hz
        self.trivial = np.ones((B, n), dtype=bool)
        self.no_overtaking = np.zeros((B, n), dtype=bool)  # a delay model with reorder: false
        self.lost = np.zeros((B, n, messages), dtype=bool)
        self.delay_s = np.zeros((B, n, messages))
        self.dup = np.zeros((B, n, messages), dtype=bool)
        self.dup_delay_s = np.zeros((B, n, messages))
        # Runs that share a seed share their links' streams (a sweep's cells do, on purpose),
        # so each stream is drawn once and read by every link on it, with its own faults.
        streams: dict[tuple[int, int], list] = {}  # (seed, agent) -> (run, faults) on it
        for b, (config, seed) in enumerate(zip(configs, seeds)):
            faults = config.faults
            for a in range(n):
                link = faults.link(a + 1, name)
                if link.delay is not None and not link.delay.reorder:
                    self.no_overtaking[b, a] = True
                if is_trivial(link):
                    continue
                self.trivial[b, a] = False
                key = (fault_seed(faults, seed) & 0xFFFFFFFF, a + 1)  # link_rng's seed words
                streams.setdefault(key, []).append((b, link))
        for (seed, agent), users in streams.items():
            draws = next_draws(link_rng(seed, agent, name), messages)
            a = agent - 1
            for b, link in users:  # [m]: the m-th message that draws on this link
                fates = LinkStream(link, rng=None).fates_of(draws)
                self.lost[b, a], self.delay_s[b, a] = fates.lost, fates.delay_s
                self.dup[b, a], self.dup_delay_s[b, a] = fates.duplicate, fates.duplicate_delay_s
        self.drawn = np.zeros((B, n), dtype=np.int64)
        # the scenario's fault windows: each its own faults and streams on the links it matches
        self.windows = [
            _Window(B, b, config, fault_seed(config.faults, seed), n, name, window, messages)
            for b, (config, seed) in enumerate(zip(configs, seeds))
            for window in fault_windows(config)
            if any(window[1].matches(a + 1, name) for a in range(n))
        ]
        self.last_deliver_at = np.full((B, n), -np.inf)
        self.outages = _Outages(configs, n, name)
        # step -> messages falling due then: (link, deliver_at, order, seq, payload),
        # link = b * n + a
        self.calendar: dict[int, list[tuple]] = {}
        touched = self.outages.touched()
        for window in self.windows:
            touched |= window.links
        self.plan = plan_or_none(self, ~touched, ticks, width)
        self.sent, self.sent_step = 0, -1  # messages submitted per link; the last one's step

    def submit(self, mask: np.ndarray, t: float, seq: int, payload: np.ndarray) -> None:
        """Messages of the links in `mask` (B, n), sent at `t` with `seq` and payload (B, n, w)."""
        m, self.sent = self.sent, self.sent + 1
        self.sent_step = round(t * self.plant_hz)
        plan = self.plan
        if plan is not None:
            plan.store(m, payload)
            unsent = plan.planned & ~mask
            if unsent.any():  # not sent, so no draw: the plan's later fates are off
                plan.leave(unsent, m)
            mask = mask & ~plan.planned
            if not mask.any():
                return
        mask = mask & ~self.outages.covers(t)  # an outage loses a message before any draw
        for window in self.windows:  # a window open now takes its links' messages
            if window.start <= t < window.end:
                taken = mask & window.links
                if taken.any():
                    mask = mask & ~taken
                    self._submit(window, taken, t, seq, payload)
        self._submit(self, mask, t, seq, payload)

    def _submit(self, source, mask, t, seq, payload) -> None:
        """`mask`'s messages, with the faults and fates of `source` (the links' own, or a
        fault window's)."""
        on_time = mask & source.trivial
        drawing = mask & ~source.trivial
        now = round(t * self.plant_hz)  # t is step / plant_hz
        if drawing.any():
            b, a = np.nonzero(drawing)
            m = source.drawn[b, a]
            source.drawn[b, a] = m + 1
            kept = ~source.lost[b, a, m]
            b, a, m = b[kept], a[kept], m[kept]
            hold_back = source.no_overtaking
            first = self._scheduled_at(b, a, t + source.delay_s[b, a, m], hold_back)
            self._push(now, b, a, first, 2 * seq, seq, payload)
            d = source.dup[b, a, m]
            b, a, m = b[d], a[d], m[d]
            if b.size:
                again = self._scheduled_at(b, a, t + source.dup_delay_s[b, a, m], hold_back)
                self._push(now, b, a, again, 2 * seq + 1, seq, payload)
        if on_time.any():
            b, a = np.nonzero(on_time)
            self.last_deliver_at[b, a] = np.maximum(self.last_deliver_at[b, a], t)
            self._push(now, b, a, np.full(b.size, t), 2 * seq, seq, payload)

    def _scheduled_at(self, b, a, deliver_at, no_overtaking):
        hold_back = no_overtaking[b, a]
        deliver_at = np.where(
            hold_back, np.maximum(deliver_at, self.last_deliver_at[b, a]), deliver_at
        )
        self.last_deliver_at[b, a] = np.maximum(self.last_deliver_at[b, a], deliver_at)
        return deliver_at

    def _push(self, now, b, a, deliver_at, order, seq, payload) -> None:
        if b.size == 0:
            return
        steps = due_step(now, deliver_at, self.plant_hz)
        values = payload[b, a]
        first, last = int(steps.min()), int(steps.max())
        groups = [(first, slice(None))] if first == last else None
        if groups is None:
            groups = [(int(s), steps == s) for s in np.unique(steps).tolist()]
        link = b * self.n + a
        for step, rows in groups:
            part = (link[rows], deliver_at[rows], order, seq, values[rows])
            self.calendar.setdefault(step, []).append(part)

    def take_due(self, t: float):
        """The messages due at `t`, one per link at a time in delivery order:
        yields (link, seq, payload) arrays, link = b * n + a."""
        step = round(t * self.plant_hz)
        plan = self.plan
        planned = [] if plan is None else plan.due(step, self.sent_step == step)
        waiting = self.calendar.pop(step, ())
        if not waiting and len(planned) == 1 and planned[0][0]:  # one message per link
            _, link, m, _, _ = planned[0]
            yield (link, *plan.messages(link, m))
            return
        parts = [
            (link, due, np.full(link.size, order), np.full(link.size, seq), v)
            for link, due, order, seq, v in waiting
        ]
        for _, link, m, kind, due in planned:
            seq, payload = plan.messages(link, m)
            parts.append((link, due, 2 * seq + kind, seq, payload))
        if not parts:
            return
        if len(parts) > 1:
            parts = [tuple(np.concatenate(column) for column in zip(*parts))]
        yield from in_delivery_order(*parts[0])


class _Window:
    """One fault window of run `b` on one direction: the links it matches, and their faults
    and fates while it is open, as `_Links` has them (full (B, n) arrays, row b used)."""

    def __init__(self, B, b, config, seed, n, name, window, messages):
        index, rule, self.start, self.end = window
        self.links = np.zeros((B, n), dtype=bool)
        self.trivial = np.ones((B, n), dtype=bool)
        self.no_overtaking = np.zeros((B, n), dtype=bool)
        self.lost = np.zeros((B, n, messages), dtype=bool)
        self.delay_s = np.zeros((B, n, messages))
        self.dup = np.zeros((B, n, messages), dtype=bool)
        self.dup_delay_s = np.zeros((B, n, messages))
        self.drawn = np.zeros((B, n), dtype=np.int64)
        for a in range(n):
            if not rule.matches(a + 1, name):
                continue
            self.links[b, a] = True
            link = window_faults(config.faults, rule, a + 1, name)
            if link.delay is not None and not link.delay.reorder:
                self.no_overtaking[b, a] = True
            if is_trivial(link):
                continue
            self.trivial[b, a] = False
            fates = LinkStream(link, window_rng(seed, a + 1, name, index)).next_fates(messages)
            self.lost[b, a], self.delay_s[b, a] = fates.lost, fates.delay_s
            self.dup[b, a], self.dup_delay_s[b, a] = fates.duplicate, fates.duplicate_delay_s


class _Outages:
    """The outages of one direction of every run, as arrays: covers(t) -> (B, n)."""

    def __init__(self, configs: Sequence[FormationConfig], n: int, direction: str):
        rows = [
            (b, o)
            for b, c in enumerate(configs)
            for o in c.faults.outages
            if o.direction == direction
        ]
        self.shape = (len(configs), n)
        self.run = np.array([b for b, _ in rows], dtype=np.int64)
        self.agent = np.array([0 if o.agent == "*" else o.agent for _, o in rows], dtype=np.int64)
        self.start = np.array([o.start for _, o in rows], dtype=float)
        self.end = np.array([o.end for _, o in rows], dtype=float)

    def touched(self) -> np.ndarray:
        """(B, n): the links any of the outages can cover."""
        out = np.zeros(self.shape, dtype=bool)
        for b, agent in zip(self.run.tolist(), self.agent.tolist()):
            if agent == 0:
                out[b] = True
            else:
                out[b, agent - 1] = True
        return out

    def covers(self, t: float) -> np.ndarray:
        out = np.zeros(self.shape, dtype=bool)
        active = (self.start <= t) & (t < self.end)
        for b, agent in zip(self.run[active].tolist(), self.agent[active].tolist()):
            if agent == 0:
                out[b] = True
            else:
                out[b, agent - 1] = True
        return out


def _check_batch(configs: Sequence[FormationConfig]) -> None:
    first = configs[0]
    for config in configs:
        problem = unsupported(config)
        if problem:
            raise ValueError(problem)
        for name in ("triangles", "rate_hz", "plant_hz"):
            if getattr(config, name) != getattr(first, name):
                raise ValueError(
                    f"a twin batch shares `{name}`; run configs that differ in it apart"
                )


def run_twin(
    configs: Sequence[FormationConfig],
    duration: float,
    *,
    seeds: Optional[Sequence[int]] = None,
    until_converged: bool = False,
    hold: float = 1.0,
) -> TwinBatch:
    """Run each config as `swarm up CONFIG --lockstep --duration D` would (bridge seed
    `seeds[b]`, default the config's seed), all at once."""
    if not configs:
        raise ValueError("run_twin: no configs")
    if any(c.exchange == "peer" for c in configs):
        from swarm.formation.exchange_twin import run_peer_twin

        if not all(c.exchange == "peer" for c in configs):
            raise ValueError("a twin batch shares `exchange`; run configs that differ in it apart")
        return run_peer_twin(
            configs, duration, seeds=seeds, until_converged=until_converged, hold=hold
        )
    _check_batch(configs)
    seeds = [c.seed for c in configs] if seeds is None else list(seeds)
    formations = [Formation(c) for c in configs]
    return _Twin(configs, formations, seeds, duration).run(until_converged, hold)


class _Twin:
    def __init__(self, configs, formations, seeds, duration):
        first, formation = configs[0], formations[0]
        self.configs, self.formations, self.duration = configs, formations, float(duration)
        self.rate_hz, self.plant_hz = first.rate_hz, first.plant_hz
        self.n = n = formation.n
        B = self.B = len(configs)
        roles = [formation.roles[a] for a in formation.ids]
        self.parents = [role.parents for role in roles]
        self.dist = [k for k, role in enumerate(roles) if role.kind == "distance"]
        self.tri = [k for k, role in enumerate(roles) if role.kind == "triangle"]
        # per-run law constants, computed as agent.law computes them
        per_run = [[f.roles[a] for a in f.ids] for f in formations]
        self.dist_d2 = np.array([[r[k].distances[0] ** 2 for k in self.dist] for r in per_run])
        self.tri_di2 = np.array([[r[k].distances[0] ** 2 for k in self.tri] for r in per_run])
        self.tri_dj2 = np.array([[r[k].distances[1] ** 2 for k in self.tri] for r in per_run])
        self.tri_area = np.array([[r[k].area for k in self.tri] for r in per_run])
        self.half_k = np.array([[0.5 * c.K] for c in configs])
        self.kappa = np.array([[c.kappa] for c in configs])
        self.v_max = np.array([[np.inf if c.v_max is None else c.v_max] for c in configs])
        self.saturating = any(c.v_max is not None for c in configs)
        self.stale_after = np.array([[c.stale_after] for c in configs])
        self.cmd_timeout = np.array([[c.cmd_timeout] for c in configs])
        angles = np.stack([frame_angles(n, seed) for seed in seeds])
        self.cos, self.sin = np.cos(angles), np.sin(angles)
        self.p = np.stack([f.initial_positions()[0] for f in formations]).astype(float)
        self.u = np.zeros((B, n, 2))
        self.held_since = np.full((B, n), -np.inf)
        self.held_seq = np.full((B, n), -1, dtype=np.int64)
        # per link (b * n + a), for the deliveries
        self.link_cos, self.link_sin = self.cos.reshape(-1), self.sin.reshape(-1)
        self.link_cmd_timeout = np.repeat(self.cmd_timeout[:, 0], n)
        # the measurement each agent holds (a sense payload: parent i (x, y), parent j
        # (x, y) in the agent's frame, ...), and whether it holds one
        self.has = np.zeros((B, n), dtype=bool)
        self.fix = np.zeros((B, n, SENSE_WIDTH))
        # the lockstep bus's ring of the newest RING_SLOTS measurements since the last tick:
        # the c-th delivered goes to slot c % RING_SLOTS, over the oldest once it is full
        self.ring_count = np.zeros((B, n), dtype=np.int64)
        self.ring = np.zeros((B, n, RING_SLOTS, SENSE_WIDTH))
        self.ring_rows = np.arange(B * n) * RING_SLOTS  # each link's first row in the ring
        count = math.floor(self.duration * self.rate_hz + 1) + 2
        ticks = control_ticks(self.rate_hz, self.plant_hz, count)
        self.sense = _Links(configs, seeds, n, SENSE, ticks, self.plant_hz, SENSE_WIDTH)
        self.cmd = _Links(configs, seeds, n, CMD, ticks, self.plant_hz, 2)
        pairs = [
            (k, q, parent - 1) for k, ps in enumerate(self.parents) for q, parent in enumerate(ps)
        ]
        self.pair_k = np.array([k for k, _, _ in pairs], dtype=np.int64)
        self.pair_slot = np.array([2 * q for _, q, _ in pairs], dtype=np.int64)
        self.pair_parent = np.array([parent for _, _, parent in pairs], dtype=np.int64)
        self.pair_cos, self.pair_sin = self.cos[:, self.pair_k], self.sin[:, self.pair_k]
        self.leaders = [(b, d) for b, d in enumerate(map(drive_for, formations)) if d is not None]
        self.timelines = [
            (b, line) for b, line in enumerate(map(timeline_for, formations)) if line is not None
        ]

    def run(self, until_converged: bool, hold: float) -> TwinBatch:
        dt = 1.0 / self.plant_hz
        times, states = [], []
        last_tick, step = -1, 0
        with np.errstate(all="ignore"):  # a diverging run overflows, as the bridge's does
            while True:
                t = step / self.plant_hz
                for _, line in self.timelines:  # `Bridge.plant_step`: at the step's start
                    line.changes(t)
                tick = math.floor(step * self.rate_hz / self.plant_hz + TICK_EPS)
                if tick > last_tick:
                    last_tick = tick
                    times.append(t)
                    states.append(self.p.copy())
                    if t >= self.duration - LIMIT_EPS:
                        break
                    self._control_tick(tick, t)
                self._deliver(t)
                silent = (t - self.held_since) > self.cmd_timeout
                self.u[silent] = 0.0
                self.p += dt * self.u
                for (
                    b,
                    line,
                ) in self.timelines:  # `Bridge.plant_step`: after the step, before the leader
                    line.push(self.p[b], dt)
                for b, drive in self.leaders:  # the bridge's `Bridge.plant_step`, same times
                    self.p[b, drive.index] = drive.trajectory.position((step + 1) / self.plant_hz)
                step += 1
        times, states = np.array(times), np.stack(states)
        ends = np.full(self.B, len(times), dtype=np.int64)
        if until_converged:
            ends = _converged_ends(self.formations, times, states, hold)
        return TwinBatch(list(self.formations), times, states, ends)

    # ---- one control tick -------------------------------------------------------------------

    def _control_tick(self, tick: int, t: float) -> None:
        values, sendable = self._measure()
        values[..., SEQ], values[..., SENT] = tick, t
        self.sense.submit(sendable, t, tick, values)
        self._deliver(t)
        u = self._agents_act(t)
        self.cmd.submit(np.ones((self.B, self.n), dtype=bool), t, tick, u)
        self._deliver(t)

    def _measure(self):
        """Every agent's parents in its own frame, as `sim_bridge.sensors.Sensors.measure`."""
        p, k, parent = self.p, self.pair_k, self.pair_parent
        dx = p[:, parent, 0] - p[:, k, 0]
        dy = p[:, parent, 1] - p[:, k, 1]
        c, s = self.pair_cos, self.pair_sin
        x = c * dx + s * dy
        y = -s * dx + c * dy
        values = np.zeros((self.B, self.n, SENSE_WIDTH))
        values[:, k, REL + self.pair_slot] = x
        values[:, k, REL + self.pair_slot + 1] = y
        for b, line in self.timelines:  # a failed sensor: the parents listed unseen
            for agent in line.blind:
                values[b, agent - 1, BLIND] = 1.0
        bad = ~((np.abs(x) <= MAX_ABS) & (np.abs(y) <= MAX_ABS))
        ok = np.ones((self.B, self.n), dtype=bool)
        if bad.any():
            rows, pairs = np.nonzero(bad)
            ok[rows, k[pairs]] = False
        return values, ok

    def _deliver(self, t: float) -> None:
        ring = self.ring.reshape(-1, SENSE_WIDTH)  # views: row link * RING_SLOTS + slot
        count = self.ring_count.reshape(-1)
        for link, _seq, payload in self.sense.take_due(t):  # one per link at a time
            c = count[link]
            ring[link * RING_SLOTS + c % RING_SLOTS] = payload  # full: over the oldest (zenoh)
            count[link] = c + 1
        u, held_seq, held_since = (
            self.u.reshape(-1, 2),
            self.held_seq.reshape(-1),
            self.held_since.reshape(-1),
        )
        for link, seq, payload in self.cmd.take_due(t):
            newer = seq > held_seq[link]
            timed_out = t - held_since[link] > self.link_cmd_timeout[link]
            take = newer | timed_out
            if not take.all():
                link, seq, payload = link[take], seq[take], payload[take]
            c, s = self.link_cos[link], self.link_sin[link]
            ux, uy = payload[:, 0], payload[:, 1]
            u[link, 0] = c * ux - s * uy
            u[link, 1] = s * ux + c * uy
            held_since[link] = t
            held_seq[link] = seq

    def _agents_act(self, t: float) -> np.ndarray:
        """Each agent's tick (`agent.core.Agent.on_tick`): its command, own frame, (B, n, 2)."""
        limit = self.stale_after + STALE_TOLERANCE
        # every measurement since the last tick, oldest first (`Agent.offer`): each is taken
        # if it is newer than the held one, or the held one has gone stale
        count = self.ring_count
        kept = np.minimum(count, RING_SLOTS)
        oldest = count - kept
        ring = self.ring.reshape(-1, SENSE_WIDTH)
        for k in range(int(kept.max(initial=0))):
            rows = self.ring_rows + ((oldest + k) % RING_SLOTS).reshape(-1)
            fix = np.take(ring, rows, axis=0).reshape(self.fix.shape)
            held = self.fix
            accept = (k < kept) & (
                ~self.has | (fix[..., SEQ] > held[..., SEQ]) | (t - held[..., SENT] > limit)
            )
            self.has |= accept
            self.fix = np.where(accept[..., None], fix, held)
        count[:] = 0
        # a parent unseen holds the agent still (`Agent._act`), as a stale measurement does
        fix = self.fix
        fresh = self.has & ~(t - fix[..., SENT] > limit) & ~(fix[..., BLIND] > 0)
        u = self._law(fix[..., REL:])
        ok = fresh & (np.abs(u[..., 0]) <= MAX_ABS) & (np.abs(u[..., 1]) <= MAX_ABS)
        return np.where(ok[..., None], u, 0.0)

    def _law(self, rel: np.ndarray) -> np.ndarray:
        """`agent.law.make_local_law` for every agent of every run, same operations."""
        u = np.zeros((self.B, self.n, 2))
        if self.dist:
            k = self.dist
            x, y = rel[:, k, 0], rel[:, k, 1]
            e = x * x + y * y - self.dist_d2
            u[:, k, 0] = self.kappa * e * x
            u[:, k, 1] = self.kappa * e * y
        if self.tri:
            k = self.tri
            ix, iy, jx, jy = rel[:, k, 0], rel[:, k, 1], rel[:, k, 2], rel[:, k, 3]
            e_i = ix * ix + iy * iy - self.tri_di2
            e_j = jx * jx + jy * jy - self.tri_dj2
            z = self.half_k * (0.5 * (ix * jy - iy * jx) - self.tri_area)
            wx, wy = jx - ix, jy - iy
            ux = e_i * ix + e_j * jx + z * wy
            uy = e_i * iy + e_j * jy - z * wx
            u[:, k, 0] = self.kappa * ux
            u[:, k, 1] = self.kappa * uy
        if self.saturating:
            u = self._saturate(u)
        return u

    def _saturate(self, u: np.ndarray) -> np.ndarray:
        """`agent.law._saturate`: math.hypot (np.hypot differs from it in the last bit)."""
        rough = np.hypot(u[..., 0], u[..., 1])
        near = rough >= self.v_max * (1.0 - 1e-9)
        if not near.any():
            return u
        b, a = np.nonzero(near)
        ux, uy = u[b, a, 0], u[b, a, 1]
        speed = np.array(list(map(math.hypot, ux.tolist(), uy.tolist())))
        v_max = self.v_max[b, 0]
        over = speed > v_max
        scale = v_max[over] / speed[over]
        b, a = b[over], a[over]
        u[b, a, 0] = ux[over] * scale
        u[b, a, 1] = uy[over] * scale
        return u


def _converged_ends(formations, times, states, hold) -> np.ndarray:
    """Samples each run keeps with `--until-converged` (the bridge's `_limit_reached`)."""
    from swarm.formation.metrics import is_converged

    ends = np.full(states.shape[1], len(times), dtype=np.int64)
    for b, formation in enumerate(formations):
        converged = is_converged(formation, states[:, b])
        since = None
        for index, (t, ok) in enumerate(zip(times.tolist(), converged.tolist())):
            if ok:
                since = t if since is None else since
                if t - since >= hold - 1e-9:
                    ends[b] = index + 1
                    break
            else:
                since = None
    return ends
