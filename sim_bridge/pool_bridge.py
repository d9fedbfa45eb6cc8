"""A warm pool's bridge member: one zenoh session, one run after another (docs/sweeps.md).

The process opens its peer session once and announces its endpoint (the `ready` event,
as `swarm bridge --jsonl` does). Then, for every run request on `swarm/pool/<pool>/run`,
it builds everything of that run afresh, exactly as a fresh `swarm bridge` would: the
bus on the run's own keys, the recorder, the `Bridge` (with its plant, sensors, fault
injector and random streams). It runs it, publishes `end` once the plant has stopped
(so the agents publish their final statuses and leave), closes the recording with the
verdict, undeclares the run's keys and publishes the verdict on `done/bridge`. A reset
for the run in progress stops it. A malformed message is reported and skipped.
"""

from __future__ import annotations

import queue
from collections import deque
from contextlib import ExitStack
from typing import Callable, Optional

from swarm.runtime import bridge_events
from swarm.runtime.pool_messages import WAKE, Done, PoolMessageError, RunRequest

MEMBER = "bridge"
REMEMBERED_RESETS = 64  # run ids reset before their request was taken


class _Member:
    def __init__(self, session, keys, report: Callable[[bridge_events.Event], None], stop):
        self.session = session
        self.keys = keys
        self.report = report
        self.stop = stop
        self.inbox: queue.SimpleQueue[Optional[bytes]] = queue.SimpleQueue()
        self.bridge = None  # the run in progress
        self.reset_runs: deque[str] = deque(maxlen=REMEMBERED_RESETS)
        self.bad_messages = 0

    def on_reset(self, sample) -> None:  # on a zenoh thread; never raises
        from swarm.runtime.pool_messages import decode_run_id

        try:
            run = decode_run_id(sample.payload.to_bytes(), "reset")
        except PoolMessageError as error:
            self.bad_messages += 1
            self.report(bridge_events.BadMessage(str(error)))
            return
        bridge = self.bridge
        if bridge is not None and run in (None, bridge.options.run):
            bridge.stop("reset")
        elif run is not None:
            self.reset_runs.append(run)

    def stop_now(self) -> None:  # from a signal handler: no locks
        self.stop.set()
        self.inbox.put(WAKE)  # SimpleQueue.put is reentrant: safe here
        bridge = self.bridge
        if bridge is not None:
            bridge.stop("signal")

    def serve(self, end_publisher, done_publisher) -> None:
        from swarm.runtime.pool_messages import encode_done, requests

        for request in requests(self.inbox, self.stop, self._skip):
            done = self.run_one(request, end_publisher)
            self.report(bridge_events.Done(request.run, error=done.error))
            done_publisher.put(encode_done(done))

    def _skip(self, error: PoolMessageError) -> None:
        self.bad_messages += 1
        self.report(bridge_events.BadMessage(str(error)))

    def run_one(self, request: RunRequest, end_publisher) -> Done:
        if request.run in self.reset_runs:
            return Done(request.run, MEMBER, error="reset before it started")
        try:
            return Done(request.run, MEMBER, verdict=self._run(request, end_publisher))
        except Exception as error:  # one run's failure is not the pool's
            from swarm.runtime.pool_messages import failure_text

            return Done(request.run, MEMBER, error=failure_text(error))

    def _run(self, request: RunRequest, end_publisher) -> dict:
        from swarm.formation.graph import Formation
        from swarm.runtime.keys import Keys
        from swarm.runtime.pool_messages import encode_run_id
        from swarm.runtime.run_config import parse_config
        from swarm.sim_bridge.bridge import Bridge, BridgeOptions, Limits
        from swarm.sim_bridge.bridge_bus import ZenohBridgeBus
        from swarm.sim_bridge.main import discard_recording, recording_metadata

        config = parse_config(request.config, f"run {request.run}")
        formation = Formation(config)
        options = BridgeOptions(
            lockstep=request.lockstep,
            seed=request.seed,
            finish_grace=request.finish_grace,
            limits=Limits(duration=request.duration, until_converged=request.until_converged),
            run=request.run,
        )
        if request.tolerance is not None:
            options.tolerance = request.tolerance

        def report(event: bridge_events.Event) -> None:
            if isinstance(event, bridge_events.Finished):  # the agents may leave now
                end_publisher.put(encode_run_id(request.run))

        with ExitStack() as stack:
            if config.exchange == "peer":  # the run's own bus, as `swarm bridge` picks it
                from swarm.sim_bridge.peer_channel import ZenohPeerBridgeBus

                direct = config.peer_carriage == "direct"
                bus = ZenohPeerBridgeBus(
                    self.session, Keys(request.run), formation.ids, request.lockstep, direct
                )
            else:
                bus = ZenohBridgeBus(
                    self.session, Keys(request.run), formation.ids, lockstep=request.lockstep
                )
            stack.callback(bus.close)
            recorder = None
            if request.record:
                from swarm.sim_bridge.recorder import Recorder

                recorder = Recorder(
                    request.record, recording_metadata(request.run, options, config), formation
                )
                stack.callback(recorder.close)  # idempotent; without a verdict if the run failed
            bridge = Bridge(formation, bus, options, recorder=recorder, report=report)
            self.bridge = bridge
            stack.callback(setattr, self, "bridge", None)
            if self.stop.is_set() or request.run in self.reset_runs:
                bridge.stop("reset")
            verdict = bridge.run()
            if not bridge.started:
                if recorder is not None:
                    recorder.close()
                    discard_recording(request.record)
                raise RuntimeError(
                    f"stopped ({bridge.stopped_by}) before the plant started; nothing was recorded"
                )
            if recorder is not None:
                recorder.close(verdict)
            return verdict


def serve(
    transport,
    pool: str,
    report: Callable[[bridge_events.Event], None],
    listen: Optional[list[str]] = None,
) -> int:
    """The bridge member of pool `pool` until SIGINT / SIGTERM; returns the bad messages seen.

    `transport`: the pool's `TransportConfig` (every run of the pool shares the session)."""
    from swarm.runtime.keys import PoolKeys
    from swarm.runtime.session import bound_endpoints, loopback_first, open_session, zenoh_config
    from swarm.runtime.signals import StopFlag, on_stop_signals

    keys = PoolKeys(pool)
    zconf = zenoh_config(transport, "bridge", listen=listen)
    with ExitStack() as stack:
        member = _Member(None, keys, report, StopFlag())
        stack.callback(on_stop_signals(member.stop_now))
        report(bridge_events.Starting(pool=pool))
        session = member.session = open_session(zconf)
        stack.callback(session.close)
        for entity in (
            session.declare_subscriber(keys.run, lambda s: member.inbox.put(s.payload.to_bytes())),
            session.declare_subscriber(keys.reset, member.on_reset),
        ):
            stack.callback(entity.undeclare)
        end_publisher = session.declare_publisher(keys.end)
        stack.callback(end_publisher.undeclare)
        done_publisher = session.declare_publisher(keys.done(MEMBER))
        stack.callback(done_publisher.undeclare)
        # last: the token says this member listens
        stack.callback(session.liveliness().declare_token(keys.member(MEMBER)).undeclare)
        endpoints = bound_endpoints(session)
        report(
            bridge_events.Ready(pool=pool, endpoints=endpoints, connect=loopback_first(endpoints))
        )
        member.serve(end_publisher, done_publisher)
        return member.bad_messages
