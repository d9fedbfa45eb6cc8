"""The `swarm bridge` process: the plant on a zenoh peer session that agents connect to.

A thin shell around `sim_bridge.bridge.Bridge`: open the session (loopback, free
port unless told otherwise), announce the endpoint, open the recorder, run,
close everything in `finally` blocks. SIGINT / SIGTERM end the run gracefully:
the recording gets its verdict and summary section.
"""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Callable, Optional

from swarm.runtime import bridge_events
from swarm.runtime.run_config import RunConfig
from swarm.sim_bridge.errors import BridgeError


class NothingRan(BridgeError):
    """The run was stopped before the plant's first step."""


def discard_recording(path) -> None:
    """A recording of a run that never started holds no run: it goes (docs/newcomer.md)."""
    from pathlib import Path

    try:
        Path(path).unlink()
    except OSError:
        pass


def recording_metadata(run: str, options, config: RunConfig) -> dict:
    """What a recording's metadata says of its run (a warm pool's runs say the same)."""
    return {
        "run": run,
        "mode": "lockstep" if options.lockstep else "wall",
        "seed": config.seed if options.seed is None else options.seed,
        "started_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        **_network(),
    }


def _network() -> dict:
    """`network`: the transport and kernel impairments `swarm up --transport/--hosts-netns`
    ran this bridge under, handed down in $SWARM_RUN_NETWORK (JSON; docs/network.md)."""
    import json
    import os

    text = os.environ.get("SWARM_RUN_NETWORK")
    if not text:
        return {}
    try:
        return {"network": json.loads(text)}
    except ValueError:
        return {"network": {"unreadable": text[:200]}}


def main(
    config: RunConfig,
    *,
    run: str,
    report: Callable[[bridge_events.Event], None],
    listen: Optional[list[str]] = None,
    record: Optional[str] = None,
    options=None,
    connect: Optional[list[str]] = None,
    identity=None,
    live: Optional[tuple[str, int]] = None,
    ros2: bool = False,
) -> dict:
    """identity: a secured run's bridge credentials (runtime/secure.py): then the bridge is a
    client of the secured router at `connect` and listens nowhere.
    `live`: (host, port) to serve the run to Foxglove on (sim_bridge/live.py); port 0: any.
    `ros2`: speak the ROS 2 face (sim_bridge/ros2_bus.py, docs/ros2.md)."""
    from swarm.formation.graph import Formation
    from swarm.runtime.keys import Keys
    from swarm.runtime.session import bound_endpoints, loopback_first, open_session, zenoh_config
    from swarm.runtime.signals import on_stop_signals
    from swarm.sim_bridge.bridge import Bridge, BridgeOptions
    from swarm.sim_bridge.bridge_bus import ZenohBridgeBus

    options = options or BridgeOptions()
    options.run = run
    formation = Formation(config)
    keys = Keys(run)
    zconf = zenoh_config(config.transport, "bridge", listen=listen, connect=connect)
    if identity is not None:
        from swarm.runtime.secure import secured_client

        connect = list(connect or config.transport.connect)
        zconf = secured_client(zconf, identity, connect)

    holder: dict = {}

    def on_signal() -> None:  # takes no lock (see runtime/signals.py)
        bridge = holder.get("bridge")
        if bridge is not None:
            bridge.stop("signal")
        else:
            holder["stop"] = True

    restore_signals = on_stop_signals(on_signal)
    report(bridge_events.Starting(run=run))
    try:
        session = open_session(zconf)
        try:
            endpoints = list(connect) if identity is not None else bound_endpoints(session)
            bus = None
            if ros2:
                from swarm.runtime.ros2_face import Ros2Names, domain_from_env
                from swarm.sim_bridge.ros2_bus import Ros2BridgeBus

                more = {}
                if config.exchange == "peer":  # the peer topics (sim_bridge/ros2_peer_bus.py)
                    from swarm.sim_bridge.ros2_peer_bus import Ros2PeerBridgeBus as Ros2BridgeBus

                    more["direct"] = config.peer_carriage == "direct"
                bus = Ros2BridgeBus(
                    session,
                    keys,
                    Ros2Names(run, domain_from_env()),
                    formation.ids,
                    lockstep=options.lockstep,
                    problem=lambda line: report(bridge_events.Ros2Problem(text=line)),
                    **more,
                )
            elif config.exchange == "peer":
                from swarm.sim_bridge.peer_channel import ZenohPeerBridgeBus

                direct = config.peer_carriage == "direct"
                bus = ZenohPeerBridgeBus(session, keys, formation.ids, options.lockstep, direct)
            if bus is None:
                bus = ZenohBridgeBus(session, keys, formation.ids, lockstep=options.lockstep)
            recorder = None
            viewer = None
            try:
                if live is not None:
                    from swarm.sim_bridge.live import LiveServer

                    viewer = LiveServer(formation, host=live[0], port=live[1], name=f"swarm {run}")
                if record:
                    from swarm.sim_bridge.recorder import Recorder

                    recorder = Recorder(
                        record,
                        {
                            **recording_metadata(run, options, config),
                            **({"secured": True} if identity is not None else {}),
                        },
                        formation,
                    )
                if ros2:
                    bus.record_to(recorder)
                sink = recorder
                if viewer is not None:
                    from swarm.sim_bridge.live import Tee

                    sink = Tee(recorder, viewer)
                bridge = Bridge(formation, bus, options, recorder=sink, report=report)
                holder["bridge"] = bridge
                if holder.get("stop"):
                    bridge.stop("signal")
                report(
                    bridge_events.Ready(
                        run=run,
                        endpoints=endpoints,
                        connect=loopback_first(endpoints),
                        record=record,
                        live=viewer.url if viewer is not None else bridge_events.ABSENT,
                    )
                )
                import numpy as np

                from swarm.runtime.heap import frozen_heap

                # A plant that blows up is the verdict's to report (null positions, NOT
                # converged), not numpy's: no RuntimeWarning per overflow on stderr.
                # The start-up heap frozen: full collections pause the plant far less.
                with np.errstate(over="ignore", invalid="ignore"), frozen_heap():
                    verdict = bridge.run()
                if not bridge.started:  # stopped while waiting for the agents
                    if recorder is not None:
                        recorder.close()
                        discard_recording(record)
                    report(bridge_events.NothingRan())
                    raise NothingRan(
                        "interrupted before the run started: nothing ran, nothing was recorded"
                    )
                if recorder is not None:
                    recorder.close(verdict)
                report(bridge_events.Verdict(verdict))
                return verdict
            finally:
                if recorder is not None:
                    recorder.close()  # idempotent; without a verdict only if the run failed
                if viewer is not None:
                    viewer.close()
                bus.close()
        finally:
            session.close()
    finally:
        restore_signals()
