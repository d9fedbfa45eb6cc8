"""The flags of the run verbs (`swarm up`, `swarm bridge`) that change a config section.

`--delay-ms`, `--jitter-ms`, `--drop`, `--burst` add a rule to `faults:`
(docs/faults.md); `--noise`, `--noise-rel`, `--range` change `sensing:`
(docs/realism.md). The sections themselves are the pure core's
(`formation/faults_config.py`, `formation/realism_config.py`); only the flag names and
the presets live here. Every function raises ValueError with a one-line message that
names the flag.
"""

from __future__ import annotations

import math
from typing import Optional

from swarm.formation.faults_config import FaultsConfig, non_negative, probability
from swarm.formation.realism_config import SensingConfig

# Gilbert-Elliott presets for `--burst NAME`: mean bad spell 1/r messages,
# long-run loss p / (p + r) with loss_bad = 1 and loss_good = 0.
GE_PRESETS: dict[str, dict] = {
    "light": {"kind": "gilbert_elliott", "p": 0.01, "r": 0.5},  # 2 % lost, bursts of ~2
    "moderate": {"kind": "gilbert_elliott", "p": 0.05, "r": 0.25},  # 17 % lost, bursts of ~4
    "heavy": {"kind": "gilbert_elliott", "p": 0.1, "r": 0.1},  # 50 % lost, bursts of ~10
}


def faults_from_flags(
    base: FaultsConfig,
    delay_ms: Optional[float] = None,
    jitter_ms: Optional[float] = None,
    drop: Optional[float] = None,
    burst: Optional[str] = None,
    peer: bool = False,
) -> FaultsConfig:
    """`base` with the CLI's common cases appended as one rule for every link.

    Appended last, the rule overrides the config's rules for what it sets. With `peer`
    (a run in peer mode, docs/exchange.md) the rule is for every agent-to-agent link
    instead, and the localisation and command links keep the config's own rules.
    Raises ValueError with a one-line message on bad values.
    """
    for flag, value, check in (
        ("--delay-ms", delay_ms, non_negative),
        ("--jitter-ms", jitter_ms, non_negative),
        ("--drop", drop, probability),
    ):
        if value is not None:
            try:
                check(float(value))
            except ValueError as error:
                raise ValueError(f"{flag}: {value:g} {error}") from None
    if drop is not None and burst is not None:
        raise ValueError("--drop and --burst both set the loss; give one of them")
    if burst is not None and burst not in GE_PRESETS:
        raise ValueError(f"--burst: unknown preset {burst!r}; choose from {', '.join(GE_PRESETS)}")
    rule: dict = {"agent": "*", "direction": "peer" if peer else "both"}
    if delay_ms is not None or jitter_ms is not None:
        rule["delay"] = {"ms": 0.0 if delay_ms is None else delay_ms, "jitter_ms": jitter_ms or 0.0}
    if drop is not None:
        rule["loss"] = {"kind": "iid", "p": drop}
    if burst is not None:
        rule["loss"] = GE_PRESETS[burst]
    if len(rule) == 2:
        return base
    data = base.model_dump()
    data["links"] = data["links"] + [rule]
    return FaultsConfig.model_validate(data)


def sensing_from_flags(
    base: Optional[SensingConfig],
    noise: Optional[float] = None,
    noise_rel: Optional[float] = None,
    range_: Optional[float] = None,
) -> Optional[SensingConfig]:
    """`base` with `--noise`, `--noise-rel`, `--range` applied; ValueError with one line."""
    for flag, value in (("--noise", noise), ("--noise-rel", noise_rel)):
        if value is not None and not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"{flag}: {value:g} must be a finite number >= 0")
    if range_ is not None and not (math.isfinite(range_) and range_ > 0.0):
        raise ValueError(f"--range: {range_:g} must be a finite number > 0")
    if noise is None and noise_rel is None and range_ is None:
        return base
    data = base.model_dump() if base is not None else {}
    noise_data = dict(data.get("noise") or {})
    if noise is not None:
        noise_data["sigma"] = noise
    if noise_rel is not None:
        noise_data["rel"] = noise_rel
    data["noise"] = noise_data
    if range_ is not None:
        data["range"] = range_
    return SensingConfig.model_validate(data)


def overlay(
    config,
    *,
    seed: Optional[int] = None,
    delay_ms: Optional[float] = None,
    jitter_ms: Optional[float] = None,
    drop: Optional[float] = None,
    burst: Optional[str] = None,
    noise: Optional[float] = None,
    noise_rel: Optional[float] = None,
    range_: Optional[float] = None,
    zenoh_config_file: Optional[str] = None,
    exchange: Optional[str] = None,
):
    """The run's config with every flag that changes it laid over it, in one pass: `--seed`,
    `--exchange`,
    the fault flags over `faults:`, the sensing flags over `sensing:`, `--zenoh-config` over
    `transport.config_file`; validated once, as a whole (sensor_hz against rate_hz, ...), so
    that a verb hands the layers below one finished config. The config itself when no flag
    changes it. Raises ValueError with a one-line message that names the flag."""
    from swarm.runtime.run_config import parse_config

    changes: dict = {}
    if seed is not None:
        changes["seed"] = seed
    if exchange is not None and exchange != config.exchange:
        if exchange not in ("sensed", "peer"):
            raise ValueError(f"--exchange: must be sensed or peer, got {exchange!r}")
        changes["exchange"] = exchange
    # in peer mode the fault flags go on the agent-to-agent links (docs/exchange.md)
    peer = (exchange or config.exchange) == "peer"
    faults = faults_from_flags(config.faults, delay_ms, jitter_ms, drop, burst, peer=peer)
    if faults is not config.faults:
        changes["faults"] = faults.model_dump()
    sensing = sensing_from_flags(config.sensing, noise, noise_rel, range_)
    if sensing is not config.sensing:
        changes["sensing"] = sensing.model_dump()
    if zenoh_config_file is not None:
        # what the config set, only: a setting it left at its default stays the file's to
        # give (runtime/session.py: the zenoh file's `mode`, for one)
        transport = config.transport.model_dump(exclude_unset=True)
        changes["transport"] = {**transport, "config_file": zenoh_config_file}
    if not changes:
        return config
    return parse_config({**config.model_dump(), **changes})
