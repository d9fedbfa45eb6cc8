"""The impairment string of `swarm up --impair` (docs/network.md), parsed; pure (no I/O).

    parse("delay=30ms jitter=5ms loss=10% rate=1mbit reorder=5%")
    -> Impairment(delay_ms=30.0, jitter_ms=5.0, loss=0.1, rate_bit=1_000_000, reorder=0.05)

Every term is `key=value`, separated by spaces or commas, each key at most once. What each
means is the fault seam's meaning where the seam has one, so that a seam run and a kernel
run of the same string compare like with like:

- `delay`: added to every packet, each way (on each host's way out), like `--delay-ms`;
- `jitter`: the standard deviation of a normal draw added to `delay`, clipped at zero, with
  the packets of one host kept in order (the seam's `jitter: normal, reorder: false`);
- `loss`: each packet dropped independently with this probability, each way;
- `rate`: each host's way out limited to this many bits per second (tbf);
- `reorder`: this fraction of packets skips the delay and so overtakes those held (netem's
  `reorder`); it needs a delay.

Errors are ValueError with one line naming the term, raised before anything starts.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass

_TIME_UNITS = {"us": 1e-3, "ms": 1.0, "s": 1e3}
_RATE_UNITS = {"bit": 1, "kbit": 10**3, "mbit": 10**6, "gbit": 10**9}
_NUMBER = r"([0-9]+(?:\.[0-9]*)?|\.[0-9]+)"
MAX_DELAY_MS = 10_000.0  # a delay line holding packets longer than this is a partition
MIN_RATE_BIT = 8_000  # tbf below a few packets a second starves the zenoh session itself
KEYS = ("delay", "jitter", "loss", "rate", "reorder")


@dataclass(frozen=True)
class Impairment:
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0  # probability, each way
    rate_bit: int = 0  # bits per second; 0: no limit
    reorder: float = 0.0  # probability that a packet skips the delay

    @property
    def needs_delay_line(self) -> bool:
        return self.delay_ms > 0 or self.jitter_ms > 0

    @property
    def empty(self) -> bool:
        return self == Impairment()

    def text(self) -> str:
        """The canonical string (parse(text()) == self), for logs and the recording."""
        terms = []
        if self.delay_ms:
            terms.append(f"delay={self.delay_ms:g}ms")
        if self.jitter_ms:
            terms.append(f"jitter={self.jitter_ms:g}ms")
        if self.loss:
            terms.append(f"loss={100 * self.loss:g}%")
        if self.rate_bit:
            terms.append(f"rate={self.rate_bit}bit")
        if self.reorder:
            terms.append(f"reorder={100 * self.reorder:g}%")
        return " ".join(terms) or "none"

    def as_dict(self) -> dict:
        return asdict(self)


def _time_ms(key: str, value: str) -> float:
    match = re.fullmatch(_NUMBER + r"(us|ms|s)", value)
    if not match:
        raise ValueError(f"{key}={value}: a time such as 30ms, 0.5s or 200us")
    return float(match.group(1)) * _TIME_UNITS[match.group(2)]


def _fraction(key: str, value: str) -> float:
    match = re.fullmatch(_NUMBER + r"(%?)", value)
    if not match:
        raise ValueError(f"{key}={value}: a percentage such as 10% (or a fraction such as 0.1)")
    number = float(match.group(1))
    fraction = number / 100 if match.group(2) else number
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"{key}={value}: must be at least 0 and below 100 %")
    return fraction


def _rate(key: str, value: str) -> int:
    match = re.fullmatch(_NUMBER + r"(bit|kbit|mbit|gbit)", value.lower())
    if not match:
        raise ValueError(f"{key}={value}: a rate such as 1mbit, 500kbit or 64000bit")
    bits = float(match.group(1)) * _RATE_UNITS[match.group(2)]
    if bits < MIN_RATE_BIT:
        raise ValueError(f"{key}={value}: at least {MIN_RATE_BIT // 1000}kbit")
    return int(round(bits))


def parse(text: str) -> Impairment:
    """The Impairment a string asks for; ValueError with one line if it cannot be done."""
    terms = [term for term in re.split(r"[\s,]+", text.strip()) if term]
    if not terms:
        raise ValueError("empty; give terms such as 'delay=30ms jitter=5ms loss=10% rate=1mbit'")
    values: dict[str, object] = {}
    for term in terms:
        key, sep, value = term.partition("=")
        key = key.lower()
        if not sep or not value:
            raise ValueError(f"{term!r}: each term is key=value ({', '.join(KEYS)})")
        if key not in KEYS:
            raise ValueError(f"{key}: unknown; the keys are {', '.join(KEYS)}")
        if key in values:
            raise ValueError(f"{key}: given twice")
        if key in ("delay", "jitter"):
            values[key] = _time_ms(key, value)
        elif key == "rate":
            values[key] = _rate(key, value)
        else:
            values[key] = _fraction(key, value)
    impairment = Impairment(
        delay_ms=values.get("delay", 0.0),
        jitter_ms=values.get("jitter", 0.0),
        loss=values.get("loss", 0.0),
        rate_bit=values.get("rate", 0),
        reorder=values.get("reorder", 0.0),
    )
    if impairment.delay_ms > MAX_DELAY_MS:
        raise ValueError(f"delay: at most {MAX_DELAY_MS / 1000:g} s")
    if impairment.jitter_ms > MAX_DELAY_MS:
        raise ValueError(f"jitter: at most {MAX_DELAY_MS / 1000:g} s")
    if impairment.reorder and not impairment.delay_ms:
        raise ValueError("reorder: needs a delay (a packet can only overtake one that is held)")
    return impairment
