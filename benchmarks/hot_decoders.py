"""Hot decode times of the message decoders, one process, warm (µs a call): each
model's pydantic validator against the decoder that tries msgspec first (runtime/messages.py).

    python benchmarks/hot_decoders.py
"""

import timeit

from swarm.runtime import messages as m
from swarm.runtime import peer_messages as pm

PAYLOADS = {
    "sense": m.encode_sense(12345, 3.14159, {2: (0.123456789, -1.5), 3: (2.25, 0.75)}),
    "tick": m.encode_tick(12345, 3.14),
    "cmd": m.encode_cmd(12345, 3.14, 0.12345678901, -0.9876543, 12344),
    "loc": pm.encode_loc(12, 0.5, 1.25, -2.5, 0.3),
    "peer": pm.encode_peer(4, 12, 0.5, 1.25, -2.5),
}
MODELS = {"sense": m.Sense, "tick": m.Tick, "cmd": m.Cmd, "loc": pm.Loc, "peer": pm.Peer}
DECODERS = {
    "sense": m.decode_sense,
    "tick": m.decode_tick,
    "cmd": m.decode_cmd,
    "loc": pm.decode_loc,
    "peer": pm.decode_peer,
}


def per_call_us(decode, payload, number=100_000) -> float:
    return min(timeit.repeat(lambda: decode(payload), number=number, repeat=5)) / number * 1e6


for kind, payload in PAYLOADS.items():
    reference = per_call_us(m._decoder(MODELS[kind]), payload)
    hot = per_call_us(DECODERS[kind], payload)
    print(f"{kind}: pydantic {reference:.2f} us, msgspec first {hot:.2f} us")
