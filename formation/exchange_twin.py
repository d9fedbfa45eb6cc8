"""The twin of a lockstep peer-mode run (`exchange: peer`), offline and exact.

What the bridge and the agents of `swarm up CONFIG --lockstep` do in peer mode, in their
order and with their floating-point operations, one run at a time (docs/exchange.md):

    every plant step s, t = s / plant_hz:
      on a control tick (new tick = floor(s rate_hz / plant_hz + 1e-9)):
        record the state; stop at the duration;
        each agent's fix (`Localiser`) goes into the fault seam on its `sense` link;
        the channel and the seam deliver what is due;
        each agent takes the newest of the fixes delivered since its last tick and the
        broadcasts heard since then
        (`NeighbourTable`: newest seq, staleness per neighbour), broadcasts its own
        estimate (seq = the tick, t = its fix's time), and commands its law on its
        parents' positions relative to its own, in its estimated frame (zero while its
        fix or a parent's broadcast is stale or missing);
        its command goes into the seam on its `cmd` link; deliver what is due (the
        bridge holds a delivered command, rotated by the true frame, if its seq is newer
        or the held one timed out); each broadcast goes on the links to the sender's
        children (`kind: link` outages cut them); deliver what is due;
      deliver what is due; the watchdog zeroes commands older than cmd_timeout;
      p += dt u.

A broadcast answers the tick it was sent at, so a child uses it at the next tick at the
earliest: one control period old plus its link's delay. The seam on the localisation
and command links is `sim_bridge.faults.FaultInjector`'s, one message at a time with the
bridge's streams (`formation.fault_streams`): outages first (they draw nothing), then one
fate per message on a link with faults. What is not modelled: sensing and plant models,
disturbances, laws other than the layered ones; `unsupported_peer(config)` says so.
"""

from __future__ import annotations

import heapq
import itertools
import math
from typing import Optional, Sequence

import numpy as np

from swarm.formation.exchange import (
    Heard,
    Localiser,
    NeighbourTable,
    PeerChannel,
    relative_in_frame,
)
from swarm.formation.fault_streams import TIME_EPS, LinkStream, fault_seed, is_trivial, link_rng
from swarm.formation.faults_config import DIRECTIONS
from swarm.formation.frames import frame_angles
from swarm.formation.graph import Formation

MAX_ABS = 1e9  # runtime.messages.MAX_ABS
TICK_EPS = 1e-9
LIMIT_EPS = 1e-9
HEARD_SLOTS = 64  # agent.peer.HEARD_SLOTS
LOC_SLOTS = 8  # agent.agent_bus.LOCKSTEP_SLOTS: the fixes an agent holds between two ticks
STALE_TOLERANCE = 1e-9  # agent.core.STALE_TOLERANCE


def unsupported_peer(config) -> Optional[str]:
    """One line saying why the peer twin cannot model `config`, or None if it can."""
    from swarm.formation.laws import law_by_name

    if config.exchange != "peer":
        return "the peer twin models exchange: peer only"
    if law_by_name(config.law).layered_K is None:
        return f"the peer twin models layered laws only, not law: {config.law}"
    if not config.plant.is_default:
        return "the peer twin models single-integrator robots only; this config sets plant:"
    if config.disturbance is not None and not config.disturbance.empty:
        return "the peer twin does not model disturbance:"
    return None


class _Seam:
    """The bridge's fault seam on the localisation (`sense`) and command links, as
    `sim_bridge.faults.FaultInjector` runs it: per (agent, direction) its faults and
    stream; an outage loses a message before any draw; a trivial link delivers at once."""

    def __init__(self, faults, ids, seed: int):
        fseed = fault_seed(faults, seed)
        self.links = {}
        for agent in ids:
            for direction in DIRECTIONS:
                lf = faults.link(agent, direction)
                stream = (
                    None if is_trivial(lf) else LinkStream(lf, link_rng(fseed, agent, direction))
                )
                self.links[(agent, direction)] = [lf, stream, -math.inf]  # + last deliver_at
        self.outages = [o for o in faults.outages if o.kind != "link"]
        self.queue: list = []
        self.order = itertools.count()

    def submit(self, agent: int, direction: str, msg, now: float) -> None:
        if self.outages and any(o.covers(agent, direction, now) for o in self.outages):
            return
        link = self.links[(agent, direction)]
        stream = link[1]
        if stream is None:
            self._schedule(link, agent, direction, msg, now)
            return
        fate = stream.next_fate()
        if fate.lost:
            return
        self._delayed(link, agent, direction, msg, now, fate.delay_s)
        if fate.duplicate:
            self._delayed(link, agent, direction, msg, now, fate.duplicate_delay_s)

    def _delayed(self, link, agent, direction, msg, now, seconds) -> None:
        delay = link[0].delay
        deliver_at = now + seconds
        if delay is not None and not delay.reorder:
            deliver_at = max(deliver_at, link[2])
        self._schedule(link, agent, direction, msg, deliver_at)

    def _schedule(self, link, agent, direction, msg, deliver_at) -> None:
        link[2] = max(link[2], deliver_at)
        heapq.heappush(self.queue, (deliver_at, next(self.order), agent, direction, msg))

    def due(self, now: float):
        queue = self.queue
        while queue and queue[0][0] <= now + TIME_EPS:
            yield heapq.heappop(queue)[2:]


def _layered_law(role, K: float, kappa: float, v_max: Optional[float]):
    """`agent.law.make_local_law`, the same operations (formation/ cannot import agent/)."""
    if role.kind == "leader":
        return lambda rel: (0.0, 0.0)
    if role.kind == "distance":
        (i,) = role.parents
        d2 = role.distances[0] ** 2

        def distance(rel):
            x, y = rel[i]
            e = x * x + y * y - d2
            return _saturate(kappa * e * x, kappa * e * y, v_max)

        return distance
    i, j = role.parents
    di2, dj2 = role.distances[0] ** 2, role.distances[1] ** 2
    area = role.area
    half_k = 0.5 * K

    def triangle(rel):
        ix, iy = rel[i]
        jx, jy = rel[j]
        e_i = ix * ix + iy * iy - di2
        e_j = jx * jx + jy * jy - dj2
        z = half_k * (0.5 * (ix * jy - iy * jx) - area)
        wx, wy = jx - ix, jy - iy
        ux = e_i * ix + e_j * jx + z * wy
        uy = e_i * iy + e_j * jy - z * wx
        return _saturate(kappa * ux, kappa * uy, v_max)

    return triangle


def _saturate(ux, uy, v_max):
    if v_max is None:
        return ux, uy
    speed = math.hypot(ux, uy)
    if speed > v_max:
        scale = v_max / speed
        return ux * scale, uy * scale
    return ux, uy


def _finite(*values: float) -> bool:
    return all(-MAX_ABS <= v <= MAX_ABS for v in values)


class _PeerRun:
    def __init__(self, config, seed: int, duration: float):
        from swarm.formation.laws import law_by_name

        problem = unsupported_peer(config)
        if problem:
            raise ValueError(problem)
        formation = self.formation = Formation(config)
        self.config, self.duration = config, float(duration)
        n = self.n = formation.n
        self.ids = formation.ids
        angles = frame_angles(n, seed)
        self.angles = angles
        self.cos, self.sin = np.cos(angles).tolist(), np.sin(angles).tolist()
        self.p = np.array(formation.initial_positions()[0], dtype=float, copy=True)
        self.u = np.zeros((n, 2))
        self.held_since = np.full(n, -np.inf)
        self.held_seq = [-1] * n
        self.localiser = Localiser(config.localisation, n, seed, 1.0 / config.rate_hz)
        self.channel = PeerChannel(config, formation, seed)
        K = law_by_name(config.law).layered_K(config.K)
        self.laws = {
            a: _layered_law(formation.roles[a], K, config.kappa, config.v_max) for a in self.ids
        }
        self.tables = {
            a: NeighbourTable(formation.roles[a].parents, config.stale_after) for a in self.ids
        }
        self.fix: dict[int, Optional[tuple]] = {a: None for a in self.ids}  # seq, t, x, y, h
        self.inbox: dict[int, list] = {a: [] for a in self.ids}
        self.fixes: dict[int, list] = {a: [] for a in self.ids}  # delivered since its tick
        self.seam = _Seam(config.faults, self.ids, seed)

    def run(self):
        config = self.config
        dt = 1.0 / config.plant_hz
        times, states = [], []
        last_tick, step = -1, 0
        with np.errstate(all="ignore"):
            while True:
                t = step / config.plant_hz
                tick = math.floor(step * config.rate_hz / config.plant_hz + TICK_EPS)
                if tick > last_tick:
                    last_tick = tick
                    times.append(t)
                    states.append(self.p.copy())
                    if t >= self.duration - LIMIT_EPS:
                        break
                    self._control_tick(tick, t)
                self._deliver(t)
                silent = (t - self.held_since) > config.cmd_timeout
                self.u[silent] = 0.0
                self.p += dt * self.u
                step += 1
        return np.array(times), np.stack(states)

    def _deliver(self, t: float) -> None:
        for delivery in self.channel.due(t):
            self.inbox[delivery.receiver].append(delivery.msg)
        for agent, direction, msg in self.seam.due(t):
            if direction == "sense":
                self.fixes[agent].append(msg)
            else:
                self._hold(agent, msg, t)

    def _hold(self, a: int, cmd: tuple, t: float) -> None:
        """`sim_bridge.bridge._hold`: a newer seq, or the held one timed out."""
        seq, ux, uy = cmd
        i = a - 1
        if seq > self.held_seq[i] or t - self.held_since[i] > self.config.cmd_timeout:
            c, s = self.cos[i], self.sin[i]
            self.u[i, 0] = c * ux - s * uy
            self.u[i, 1] = s * ux + c * uy
            self.held_since[i] = t
            self.held_seq[i] = seq

    def _control_tick(self, tick: int, t: float) -> None:
        positions, headings = self.localiser.fix(self.p, self.angles)
        flat, heads = positions.tolist(), headings.tolist()
        seam = self.seam
        for index, a in enumerate(self.ids):
            x, y = flat[index]
            h = heads[index]
            if _finite(x, y, h):
                seam.submit(a, "sense", (tick, t, x, y, h), t)
        self._deliver(t)
        commands, broadcasts = {}, []
        for a in self.ids:
            self._take_fixes(a, t)
            commands[a], broadcast = self._act(a, t)
            if broadcast is not None:
                broadcasts.append((a, broadcast))
        for a in self.ids:
            ux, uy = commands[a]
            seam.submit(a, "cmd", (tick, ux, uy), t)
        self._deliver(t)
        slot = [(a, (a, Heard(tick, *heard)), tick) for a, heard in broadcasts]
        self.channel.submit_slot(t, slot, self.p.tolist())
        self._deliver(t)

    def _take_fixes(self, a: int, t: float) -> None:
        """`agent.peer.PeerAgent.offer` over the fixes delivered since its last tick (its
        ring keeps the newest): a higher seq, or any once the held one is stale."""
        for fix in self.fixes[a][-LOC_SLOTS:]:
            held = self.fix[a]
            if held is not None and fix[0] <= held[0]:
                age = t - held[1]
                stale = age < -STALE_TOLERANCE or age > self.config.stale_after + STALE_TOLERANCE
                if not stale:
                    continue
            self.fix[a] = fix
        self.fixes[a] = []

    def _act(self, a: int, t: float):
        table = self.tables[a]
        for sender, heard in self.inbox[a][-HEARD_SLOTS:]:  # the agent's ring keeps the newest
            table.offer(sender, heard, t)
        self.inbox[a] = []
        fix = self.fix[a]
        if fix is None:
            return (0.0, 0.0), None
        _, fix_t, x, y, h = fix
        broadcast = (fix_t, x, y)
        if table.stale(Heard(0, fix_t, x, y), t):
            return (0.0, 0.0), broadcast
        parents = table.fresh(t)
        if parents is None:
            return (0.0, 0.0), broadcast
        rel = {
            parent: relative_in_frame(x, y, h, heard.x, heard.y)
            for parent, heard in zip(table.parents, parents)
        }
        ux, uy = self.laws[a](rel)
        if not _finite(ux, uy):
            return (0.0, 0.0), broadcast
        return (ux, uy), broadcast


def run_peer_twin(
    configs: Sequence,
    duration: float,
    *,
    seeds: Optional[Sequence[int]] = None,
    until_converged: bool = False,
    hold: float = 1.0,
):
    """Each config as `swarm up CONFIG --lockstep --duration D` runs it in peer mode; the
    result is a `formation.twin.TwinBatch`, as `run_twin` gives."""
    from swarm.formation.twin import TwinBatch, _converged_ends

    if not configs:
        raise ValueError("run_peer_twin: no configs")
    seeds = [c.seed for c in configs] if seeds is None else list(seeds)
    runs = [_PeerRun(c, s, duration) for c, s in zip(configs, seeds)]
    results = [r.run() for r in runs]
    times = results[0][0]
    for other, _ in results[1:]:
        if len(other) != len(times):
            raise ValueError("a twin batch shares rate_hz and plant_hz; run others apart")
    states = np.stack([s for _, s in results], axis=1)
    formations = [r.formation for r in runs]
    ends = np.full(len(runs), len(times), dtype=np.int64)
    if until_converged:
        ends = _converged_ends(formations, times, states, hold)
    return TwinBatch(formations, times, states, ends)
