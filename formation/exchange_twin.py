"""The twin of a lockstep peer-mode run (`exchange: peer`), offline and exact.

What the bridge and the agents of `swarm up CONFIG --lockstep` do in peer mode, in their
order and with their floating-point operations, one run at a time (docs/exchange.md):

    every plant step s, t = s / plant_hz:
      on a control tick (new tick = floor(s rate_hz / plant_hz + 1e-9)):
        record the state; stop at the duration;
        each agent's fix (`Localiser`) goes to it; the channel delivers what is due;
        each agent takes its fix and the broadcasts heard since its last tick
        (`NeighbourTable`: newest seq, staleness per neighbour), broadcasts its own
        estimate (seq = the tick, t = its fix's time), and commands its law on its
        parents' positions relative to its own, in its estimated frame (zero while its
        fix or a parent's broadcast is stale or missing);
        the bridge holds the commands (rotated by the true frames) and puts each
        broadcast on the links to the sender's children; deliver what is due;
      deliver what is due; the watchdog zeroes commands older than cmd_timeout;
      p += dt u.

A broadcast answers the tick it was sent at, so a child uses it at the next tick at the
earliest: one control period old plus its link's delay. What is not modelled:
faults on the localisation and command links (peer links only), sensing and plant models,
disturbances, laws other than the layered ones; `unsupported_peer(config)` says so.
"""

from __future__ import annotations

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
from swarm.formation.fault_streams import is_trivial
from swarm.formation.faults_config import DIRECTIONS
from swarm.formation.frames import frame_angles
from swarm.formation.graph import Formation

MAX_ABS = 1e9  # runtime.messages.MAX_ABS
TICK_EPS = 1e-9
LIMIT_EPS = 1e-9
HEARD_SLOTS = 64  # agent.peer.HEARD_SLOTS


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
    faults = config.faults
    if faults.outages:
        return "the peer twin models faults on the peer links only, not outages"
    for agent in config.agent_ids:
        for direction in DIRECTIONS:
            if not is_trivial(faults.link(agent, direction)):
                return (
                    "the peer twin models faults on the peer links only, not on the "
                    f"localisation and command links ({direction} of agent {agent})"
                )
    return None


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

    def _control_tick(self, tick: int, t: float) -> None:
        positions, headings = self.localiser.fix(self.p, self.angles)
        flat, heads = positions.tolist(), headings.tolist()
        for index, a in enumerate(self.ids):
            x, y = flat[index]
            h = heads[index]
            if _finite(x, y, h):
                self.fix[a] = (tick, t, x, y, h)
        self._deliver(t)
        commands, broadcasts = {}, []
        for a in self.ids:
            commands[a], broadcast = self._act(a, t)
            if broadcast is not None:
                broadcasts.append((a, broadcast))
        for a in self.ids:
            ux, uy = commands[a]
            if tick > self.held_seq[a - 1]:
                c, s = self.cos[a - 1], self.sin[a - 1]
                self.u[a - 1, 0] = c * ux - s * uy
                self.u[a - 1, 1] = s * ux + c * uy
                self.held_since[a - 1] = t
                self.held_seq[a - 1] = tick
        slot = [(a, (a, Heard(tick, *heard)), tick) for a, heard in broadcasts]
        self.channel.submit_slot(t, slot, self.p.tolist())
        self._deliver(t)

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
