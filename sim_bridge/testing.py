"""A fake bus behind the same interface as `ZenohBridgeBus`, for the bridge's logic and its
CPU benchmark without processes or a network (as `agent/testing.py` is for the agent).

    bus = FakeBridgeBus()
    bridge = Bridge(formation, bus, BridgeOptions())
    bus.pending.append((agent, encode_cmd(...)))   # taken at the bridge's next plant step
"""

from __future__ import annotations


class FakeBridgeBus:
    def __init__(self) -> None:
        self.pending: list[tuple[int, bytes]] = []  # commands waiting to be taken

    def publish_sense(self, agent: int, payload: bytes) -> None:
        pass

    def publish_tick(self, payload: bytes) -> None:
        pass

    def publish_state(self, payload: bytes) -> None:
        pass

    def take_cmds(self) -> list[tuple[int, bytes]]:
        out, self.pending = self.pending, []
        return out

    def take_statuses(self) -> list:
        return []

    def take_liveliness(self) -> list:
        return []

    def close(self) -> None:
        pass
