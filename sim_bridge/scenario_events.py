"""The bridge's side of a scenario (formation/scenario.py): each event recorded on `/events`
when it happens, and the process events' bookkeeping.

A process event is the bridge's word and the supervisor's deed: the bridge reports
`agent_kill`, `agent_stop`, `agent_continue` or `agent_start` at the plant step it falls
on, and `swarm up` (tools/launch/up.py) sends the real SIGKILL, SIGSTOP, SIGCONT or starts
a new process. The bridge does not trust the timing of the deed; it acts on its own word:

- killed: dead at that step (its command zeroed; nothing it still says counts), and its
  liveliness token is left out of the count until the scenario starts it again;
- stopped: in lockstep no tick waits for it until its SIGCONT (its held command runs on
  until the watchdog zeroes it, as a frozen process's would);
- started (an add, or a restart's end): in lockstep the plant waits, in wall seconds, for
  its liveliness token before the step goes on.

So in lockstep the timeline is the same at every run: a kill waits for the old process's
token to go (the new one of a restart cannot be taken for it), a start for the new one's.

In wall-clock mode nothing waits, but a restart's start is held back (up to KILL_WAIT wall
s, step by step) until the bridge has seen the old process's token go. zenoh counts the
tokens of one key as one (a subscriber hears the first appear and the last go), so a new
token declared while the old one still stands would be heard neither coming nor, when the
old one goes, the old one going: the new process would run unseen, counted dead.
"""

from __future__ import annotations

import time
from typing import Callable

from swarm.formation.scenario import added_agents
from swarm.runtime import bridge_events as ev

KILL_WAIT = 5.0  # wall s a lockstep bridge waits for a killed agent's token to go


class ScenarioEvents:
    def __init__(self, bridge):
        self.bridge = bridge
        self.timeline = bridge.timeline
        self.out: set[int] = added_agents(bridge.config)  # not running by the scenario's word
        self.paused: set[int] = set()  # SIGSTOPped: no tick waits for them
        self.gone: set[int] = set()  # agents whose token went since their kill
        self.lingering: set[int] = set()  # killed while alive; their token not yet seen to go
        self.held: dict[int, tuple[int, float]] = {}  # wall mode: agent -> (event, deadline)

    def step(self, t: float) -> None:
        """The events that start or end at the plant step beginning at `t`."""
        for agent, (index, deadline) in list(self.held.items()):
            if agent not in self.lingering or self.bridge.clock() >= deadline:
                del self.held[agent]
                self._start(index, agent, t, hold=False)  # past KILL_WAIT: all the same
        for index, on in self.timeline.changes(t):
            event = self.timeline.events[index]
            kind, agent = event.kind, event.agent
            if kind == "gust":
                self._record((ev.GustStart if on else ev.GustEnd)(t, index=index))
            elif kind == "fault":  # the fault seam opens and closes it on its own (by time)
                self._record((ev.FaultStart if on else ev.FaultEnd)(t, index=index))
            elif kind == "sensor":
                if on:
                    parents = list(self.timeline.blind.get(agent, ()))
                    self._record(ev.BlindStart(t, index=index, agent=agent, parents=parents))
                else:
                    self._record(ev.BlindEnd(t, index=index, agent=agent))
            elif kind == "waypoint":  # the leader's chain turns by itself (formation/leader.py)
                self._record(ev.WaypointChange(t, index=index))
            elif kind == "stop":
                if on:
                    self.paused.add(agent)
                    self._record(ev.AgentStop(t, index=index, agent=agent))
                else:
                    self.paused.discard(agent)
                    self._record(ev.AgentContinue(t, index=index, agent=agent))
            elif kind == "kill" or (kind == "restart" and on):
                self._kill(index, agent, t)
            else:  # a restart's end, or an add
                self._start(index, agent, t)

    def _record(self, event) -> None:
        self.bridge._event(event)

    def _kill(self, index: int, agent: int, t: float) -> None:
        bridge = self.bridge
        self.out.add(agent)
        self.paused.discard(agent)
        self.gone.discard(agent)
        if agent in bridge.alive:
            self.lingering.add(agent)
        self._record(ev.AgentKill(t, index=index, agent=agent))
        bridge.died(agent, "killed")
        if bridge.options.lockstep:
            self._wait(lambda: agent in self.gone, KILL_WAIT)

    def _start(self, index: int, agent: int, t: float, hold: bool = True) -> None:
        bridge = self.bridge
        if hold and not bridge.options.lockstep and agent in self.lingering:
            self.held[agent] = (index, bridge.clock() + KILL_WAIT)  # started by `step`
            return
        self.lingering.discard(agent)
        self.out.discard(agent)
        self._record(ev.AgentStart(t, index=index, agent=agent))
        if bridge.options.lockstep:
            self._wait(lambda: agent in bridge.alive, bridge.options.start_timeout)

    def _wait(self, done: Callable[[], bool], timeout: float) -> None:
        bridge = self.bridge
        deadline = bridge.clock() + timeout
        while not done() and not bridge.stopping and bridge.clock() < deadline:
            bridge.take_liveliness()
            bridge._take_statuses()
            time.sleep(0.005)

    def token(self, agent: int, alive: bool) -> None:
        """The agent's liveliness token appeared (`alive`) or went."""
        if alive:
            self.gone.discard(agent)
        else:
            self.gone.add(agent)
            self.lingering.discard(agent)

    def silenced(self, agent: int) -> bool:
        """Whether what the agent says now does not count: stopped, or killed."""
        return agent in self.paused or agent in self.out

    def awaited(self, alive: set[int]) -> set[int]:
        """The live agents a lockstep tick waits for."""
        return alive - self.paused if self.paused else alive
