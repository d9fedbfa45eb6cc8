"""A minimal Foxglove WebSocket protocol client for tests (a real `websockets` client).

client = FoxgloveClient("ws://127.0.0.1:8765")   # negotiates the subprotocol
client.server_info, client.channels              # serverInfo, advertised channels by topic
client.subscribe("/scene", "/state")
for topic, log_time, payload in client.messages(timeout=10): ...
"""

from __future__ import annotations

import json
import struct
import time

from websockets.sync.client import connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01


class FoxgloveClient:
    def __init__(self, url: str, timeout: float = 10.0):
        self._connection = connect(
            url, subprotocols=SUBPROTOCOLS, open_timeout=timeout, max_size=None
        )
        self.ws = self._connection.__enter__()
        self.subprotocol = self.ws.subprotocol
        self.server_info = None
        self.channels: dict[str, dict] = {}
        self._subscriptions: dict[int, str] = {}
        deadline = time.monotonic() + timeout
        while (self.server_info is None or not self.channels) and time.monotonic() < deadline:
            self._handle(self.ws.recv(timeout=max(0.01, deadline - time.monotonic())))

    def _handle(self, frame):
        if isinstance(frame, bytes):
            if frame[0] == MESSAGE_DATA:
                subscription, log_time = struct.unpack_from("<IQ", frame, 1)
                return self._subscriptions.get(subscription), log_time, frame[13:]
            return None
        message = json.loads(frame)
        if message.get("op") == "serverInfo":
            self.server_info = message
        elif message.get("op") == "advertise":
            for channel in message["channels"]:
                self.channels[channel["topic"]] = channel
        return None

    def subscribe(self, *topics: str) -> None:
        subscriptions = []
        for topic in topics:
            sid = len(self._subscriptions) + 1
            self._subscriptions[sid] = topic
            subscriptions.append({"id": sid, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def messages(self, timeout: float):
        """(topic, log_time ns, payload bytes) of each message that arrives within `timeout` s."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            except Exception:  # the server went away: the run is over
                return
            message = self._handle(frame)
            if message is not None and message[0] is not None:
                yield message

    def close(self) -> None:
        self._connection.__exit__(None, None, None)
