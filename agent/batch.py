"""A host's pass over its agents: every due agent's law at once, then every command.

A host (`swarm host`) gets its agents' measurements in bursts: the bridge measures
every agent at the same control tick, and zenoh carries the burst in a few batches.
Ticking the agents one after the other, each its own decode, law and put, made the
last agents of a burst wait for all their siblings. A pass instead takes every agent
of the burst (`Agent.sensed(now, batch)`, or `Agent.answer_tick(tick, batch)` in
lockstep), which does each agent's own bookkeeping (its measurement, schedule,
staleness and statistics) and leaves its command here; `flush` then evaluates the laws
of all of them in one vectorised pass (`formation.law.MeasuredBatchLaw`) and publishes
the commands one after the other, all but the last with `more` (`AgentBus.publish_cmd`),
so that zenoh sends the pass in one batch.

    batch = LawBatch(agents)
    for agent in due: agent.sensed(now, batch)
    batch.flush()                         # the commands, then the statuses that fell due

Only plain `Agent`s of the layered laws are computed vectorised, and only in passes of
at least `VECTORISED_FROM` agents; any other law, and a smaller pass, runs each agent's
own per-agent function in the same pass (`batchable` says which agents may join a pass
at all: a peer-mode agent acts on its own broadcasts and is not one).
"""

from __future__ import annotations

from typing import Optional

from swarm.agent.core import Agent

# Passes of fewer agents than this run each agent's own plain-float law. The numpy pass
# costs about 80 µs of fixed work (some 20 ufuncs on small arrays and their conversions)
# and the plain law about 1 µs an agent, so numpy wins only from a few hundred agents a
# pass (CPU time per pass on lattice(500), 2026-12-23: 8 agents 84 against 10 µs, 100
# agents 113-166 against 75-123 µs, 500 agents 390-620 against 390-730 µs), while a
# host at 50 Hz sees bursts of tens. Both give the same bits (tests/test_host_batch.py).
VECTORISED_FROM = 256


def batchable(agents) -> bool:
    """Whether these agents can be ticked in passes: plain `Agent`s, more than one."""
    return len(agents) > 1 and all(type(agent) is Agent for agent in agents)


class LawBatch:
    """The commands owed by the agents of one pass; `flush` computes and sends them."""

    def __init__(self, agents):
        from swarm.formation.law import MeasuredBatchLaw
        from swarm.formation.laws import law_by_name

        agents = list(agents)
        self._slot = {id(agent): slot for slot, agent in enumerate(agents)}
        self._parents = [agent.parents for agent in agents]
        self._vectorised = None
        if agents:
            config = agents[0].config
            law = law_by_name(config.law)
            if law.layered_K is not None:  # the plain-float law of agent/law.py, vectorised
                self._vectorised = MeasuredBatchLaw(
                    [agent.role for agent in agents],
                    law.layered_K(config.K),
                    config.kappa,
                    config.v_max,
                )
        self.pending: list[tuple[Agent, int, float, Optional[object], bool]] = []
        self.vectorised_from = VECTORISED_FROM
        # Agents whose status (about once a second, each at its own tick) is due. When a
        # host's agents' statuses all fell due in one pass, hundreds of encodes and puts
        # went out between its commands and held the later ones back by milliseconds.
        # They follow the commands (`flush`), or the caller's whole sweep of passes
        # (`defer_statuses`, then `publish_statuses`).
        self.owing: list[Agent] = []
        self.defer_statuses = False

    def add(self, agent: Agent, seq: int, t: float, lawful: bool) -> None:
        """Agent `agent` owes the command of tick `seq` at `t`: its law's on its held
        measurement if `lawful`, else zero."""
        self.pending.append((agent, seq, t, agent.sense, lawful))

    def flush(self) -> int:
        """Compute and publish every pending command; how many were sent."""
        pending, self.pending = self.pending, []
        if not pending:
            return 0
        commands = self._commands(pending)
        owing = self.owing
        last = len(pending) - 1
        for at, ((agent, seq, t, sense, _), (ux, uy)) in enumerate(zip(pending, commands)):
            agent.send(seq, t, ux, uy, sense, owing, at < last)  # the last takes the rest along
        if not self.defer_statuses:
            self.publish_statuses()
        return len(pending)

    def publish_statuses(self) -> None:
        """Publish the statuses that fell due in the passes since the last call."""
        owing, self.owing = self.owing, []
        for agent in owing:
            agent.publish_status()

    def _commands(self, pending) -> list[tuple[float, float]]:
        out = [(0.0, 0.0)] * len(pending)
        law = self._vectorised
        if law is None or len(pending) < self.vectorised_from:  # each agent's own function
            for at, (agent, _, _, sense, lawful) in enumerate(pending):
                if lawful:
                    out[at] = agent.law(sense.rel)
            return out
        rows, slots, ix, iy, jx, jy = [], [], [], [], [], []
        for at, (agent, _, _, sense, lawful) in enumerate(pending):
            if not lawful:
                continue
            slot = self._slot[id(agent)]
            parents = self._parents[slot]
            rel = sense.rel
            if parents:
                x, y = rel[parents[0]]
                if len(parents) > 1:
                    x2, y2 = rel[parents[1]]
                else:
                    x2 = y2 = 0.0
            else:
                x = y = x2 = y2 = 0.0
            rows.append(at)
            slots.append(slot)
            ix.append(x)
            iy.append(y)
            jx.append(x2)
            jy.append(y2)
        if rows:
            xs, ys = law(slots, ix, iy, jx, jy)
            for at, ux, uy in zip(rows, xs, ys):
                out[at] = (ux, uy)
        return out
