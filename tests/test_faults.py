"""The fault injector, unit-tested on its own: statistics, ordering, outages, seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.formation.faults_config import FaultsConfig, LossModel
from swarm.runtime.messages import decode_cmd, encode_cmd
from swarm.sim_bridge.faults import FaultInjector, message_record
from swarm.tools.flags.overlay import GE_PRESETS, faults_from_flags

N = 20_000


def injector(bridge_seed: int = 0, agents=(1, 2, 3), **faults) -> FaultInjector:
    return FaultInjector(FaultsConfig.model_validate(faults), agents=agents, seed=bridge_seed)


def send_many(
    inj: FaultInjector, n: int = N, agent: int = 1, direction: str = "sense", dt: float = 0.02
):
    """Submit n messages at a fixed rate; return the per-message deliveries."""
    return [inj.submit(agent, direction, {"seq": s}, s * dt) for s in range(n)]


def runs_of_true(flags) -> list[int]:
    lengths, run = [], 0
    for flag in flags:
        if flag:
            run += 1
        elif run:
            lengths.append(run)
            run = 0
    if run:
        lengths.append(run)
    return lengths


def within(value: float, expected: float, sigma: float, k: float = 5.0) -> bool:
    return abs(value - expected) <= k * sigma


# -- loss --------------------------------------------------------------------


def test_iid_loss_drops_the_configured_share_with_short_bursts():
    p = 0.3
    inj = injector(links=[{"loss": {"kind": "iid", "p": p}}])
    lost = [not d for d in send_many(inj)]
    rate = np.mean(lost)
    assert within(rate, p, math.sqrt(p * (1 - p) / N))
    # i.i.d. runs of losses are geometric with mean 1 / (1 - p).
    bursts = runs_of_true(lost)
    assert within(np.mean(bursts), 1 / (1 - p), 0.02 * (1 / (1 - p)) + 0.01)


@pytest.mark.slow
def test_gilbert_elliott_loses_p_over_p_plus_r_in_bursts_of_mean_one_over_r():
    p, r = 0.05, 0.2
    inj = injector(links=[{"loss": {"kind": "gilbert_elliott", "p": p, "r": r}}])
    lost = [not d for d in send_many(inj, n=4 * N)]
    expected = p / (p + r)
    assert abs(np.mean(lost) - expected) < 0.03
    bursts = runs_of_true(lost)
    assert abs(np.mean(bursts) - 1 / r) < 0.1 * (1 / r)
    # Geometric spell lengths: a share r of bursts last exactly one message.
    assert abs(np.mean(np.array(bursts) == 1) - r) < 0.04


@pytest.mark.slow
def test_gilbert_elliott_bursts_are_longer_than_iid_bursts_of_the_same_mean_loss():
    ge = LossModel.model_validate(GE_PRESETS["heavy"])
    burst = injector(links=[{"loss": GE_PRESETS["heavy"]}])
    iid = injector(links=[{"loss": {"kind": "iid", "p": ge.mean_loss()}}])
    burst_runs = runs_of_true([not d for d in send_many(burst)])
    iid_runs = runs_of_true([not d for d in send_many(iid)])
    assert np.mean(burst_runs) > 3 * np.mean(iid_runs)


@pytest.mark.slow
def test_gilbert_elliott_good_and_bad_state_loss_rates_are_used():
    # Always lose a little in the good state and half in the bad state.
    model = {"kind": "gilbert_elliott", "p": 0.1, "r": 0.3, "loss_good": 0.05, "loss_bad": 0.5}
    inj = injector(links=[{"loss": model}])
    lost = [not d for d in send_many(inj, n=4 * N)]
    expected = LossModel.model_validate(model).mean_loss()
    assert math.isclose(expected, 0.25 * 0.5 + 0.75 * 0.05)
    assert abs(np.mean(lost) - expected) < 0.02


def test_drops_are_recorded_with_their_cause_and_sequence_number():
    inj = injector(links=[{"loss": {"kind": "iid", "p": 1.0}}])
    assert inj.submit(2, "cmd", {"seq": 41}, 1.5) == []
    (record,) = inj.take_faults()
    assert record == {
        "t": 1.5,
        "kind": "drop",
        "agent": 2,
        "direction": "cmd",
        "seq": 41,
        "cause": "iid",
    }
    assert inj.take_faults() == []
    assert inj.counts(2, "cmd").dropped == 1 and inj.counts(2, "cmd").delivered == 0


# -- delay -------------------------------------------------------------------


def ages(deliveries) -> np.ndarray:
    return np.array([d.age for batch in deliveries for d in batch if d.tag != "duplicate"])


def test_a_fixed_delay_delays_every_message_by_exactly_that_much():
    inj = injector(links=[{"delay": {"ms": 50}}])
    deliveries = send_many(inj, n=100)
    assert np.allclose(ages(deliveries), 0.05)
    assert all(batch[0].tag == "delay" for batch in deliveries)
    assert inj.due(0.0499) == []
    assert [d.msg["seq"] for d in inj.due(0.05)] == [0]


@pytest.mark.slow
def test_normal_jitter_has_the_configured_mean_and_spread():
    inj = injector(links=[{"delay": {"ms": 100, "jitter_ms": 10, "reorder": True}}])
    a = ages(send_many(inj)) * 1000
    assert within(a.mean(), 100, 10 / math.sqrt(N))
    assert abs(a.std() - 10) < 0.3


@pytest.mark.slow
def test_normal_jitter_is_clipped_at_zero_and_never_delivers_before_sending():
    inj = injector(links=[{"delay": {"ms": 5, "jitter_ms": 20, "reorder": True}}])
    a = ages(send_many(inj))
    assert a.min() == 0.0
    assert np.mean(a == 0.0) > 0.3  # P(N(5, 20) < 0) is about 0.4


@pytest.mark.slow
def test_uniform_jitter_stays_in_its_band_with_the_right_spread():
    inj = injector(
        links=[{"delay": {"ms": 40, "jitter_ms": 20, "jitter": "uniform", "reorder": True}}]
    )
    a = ages(send_many(inj)) * 1000
    assert a.min() >= 20 - 1e-9 and a.max() <= 60 + 1e-9
    assert within(a.mean(), 40, 20 / math.sqrt(3 * N))
    assert abs(a.std() - 20 / math.sqrt(3)) < 0.3


@pytest.mark.slow
def test_late_messages_keep_their_order_unless_reordering_is_allowed():
    jitter = {"ms": 60, "jitter_ms": 30}
    in_order = injector(links=[{"delay": {**jitter, "reorder": False}}])
    may_overtake = injector(links=[{"delay": {**jitter, "reorder": True}}])
    for inj in (in_order, may_overtake):
        send_many(inj, n=2000, dt=0.01)
    kept = [d.msg["seq"] for d in in_order.due(1e9)]
    mixed = [d.msg["seq"] for d in may_overtake.due(1e9)]
    assert kept == sorted(kept) and len(kept) == 2000
    assert mixed != sorted(mixed) and sorted(mixed) == list(range(2000))


def test_due_releases_in_delivery_order_and_tolerates_float_rounding_of_plant_time():
    inj = injector(links=[{"delay": {"ms": 50, "jitter_ms": 20, "reorder": True}}])
    send_many(inj, n=200, dt=0.005)
    released = inj.due(0.5)
    times = [d.deliver_at for d in released]
    assert times == sorted(times) and all(t <= 0.5 + 1e-9 for t in times)
    # 0.1 + 0.05 is 0.15000000000000002 in floats; a plant at "0.15" must release it.
    exact = injector(links=[{"delay": {"ms": 50}}])
    exact.submit(1, "sense", {"seq": 1}, 0.1)
    assert exact.due(0.1499) == []
    assert [d.msg["seq"] for d in exact.due(0.15 - 1e-12)] == [1]


def test_a_link_without_faults_delivers_at_once_and_records_nothing():
    inj = injector(links=[{"agent": 2, "loss": {"p": 0.5}}])
    (delivery,) = inj.submit(1, "sense", {"seq": 3}, 2.0)
    assert delivery.tag is None and delivery.deliver_at == 2.0
    assert inj.due(2.0) == [delivery]
    assert inj.take_faults() == []


# -- duplication -------------------------------------------------------------


@pytest.mark.slow
def test_duplication_delivers_the_configured_share_twice():
    q = 0.2
    inj = injector(links=[{"duplicate": q, "delay": {"ms": 10, "jitter_ms": 5}}])
    deliveries = send_many(inj)
    doubled = [len(batch) == 2 for batch in deliveries]
    assert within(np.mean(doubled), q, math.sqrt(q * (1 - q) / N))
    copy = next(batch for batch in deliveries if len(batch) == 2)
    assert copy[1].tag == "duplicate" and copy[1].msg is copy[0].msg
    assert copy[1].deliver_at >= copy[0].deliver_at  # no reordering: the copy comes after
    kinds = {r["kind"] for r in inj.take_faults()}
    assert kinds == {"delay", "duplicate"}


# -- outages -----------------------------------------------------------------


def test_a_deaf_agent_loses_its_sense_but_still_commands_and_the_outage_is_announced():
    inj = injector(outages=[{"agent": 2, "kind": "deaf", "start": 1.0, "end": 2.0}])
    fates = {}
    for step in range(150):
        t = step * 0.02
        inj.due(t)
        fates[(t, "sense")] = bool(inj.submit(2, "sense", {"seq": step}, t))
        fates[(t, "cmd")] = bool(inj.submit(2, "cmd", {"seq": step}, t))
        assert inj.submit(1, "sense", {"seq": step}, t)
    deaf = [t for (t, direction), ok in fates.items() if direction == "sense" and not ok]
    assert min(deaf) == pytest.approx(1.0) and max(deaf) == pytest.approx(1.98)
    assert all(ok for (t, direction), ok in fates.items() if direction == "cmd")
    records = inj.take_faults()
    outage = [(r["phase"], r["t"]) for r in records if r["kind"] == "outage"]
    assert outage == [("start", 1.0), ("end", 2.0)]
    drops = [r for r in records if r["kind"] == "drop"]
    assert len(drops) == 50 and {r["cause"] for r in drops} == {"outage"}


def test_a_mute_outage_on_every_agent_silences_all_commands_in_its_window():
    inj = injector(outages=[{"agent": "*", "kind": "mute", "start": 0.5, "end": 0.6}])
    assert all(not inj.submit(a, "cmd", {"seq": 0}, 0.55) for a in (1, 2, 3))
    assert all(inj.submit(a, "sense", {"seq": 0}, 0.55) for a in (1, 2, 3))
    assert all(inj.submit(a, "cmd", {"seq": 1}, 0.6) for a in (1, 2, 3))
    inj.due(0.7)
    starts = [r["agent"] for r in inj.take_faults() if r.get("phase") == "start"]
    assert starts == [1, 2, 3]


# -- rules and seeds ---------------------------------------------------------


def test_later_rules_override_earlier_ones_field_by_field():
    faults = FaultsConfig.model_validate(
        {
            "links": [
                {"agent": "*", "delay": {"ms": 20}, "loss": {"p": 0.1}},
                {"agent": 3, "direction": "cmd", "loss": {"p": 0.5}},
            ]
        }
    )
    assert faults.link(3, "cmd").loss.p == 0.5 and faults.link(3, "cmd").delay.ms == 20
    assert faults.link(3, "sense").loss.p == 0.1
    assert faults.link(1, "cmd").loss.p == 0.1


def fate_log(inj: FaultInjector, agents=(1, 2), n: int = 500) -> list:
    log = []
    for s in range(n):
        for agent in agents:
            log.append(
                [(d.deliver_at, d.tag) for d in inj.submit(agent, "cmd", {"seq": s}, s * 0.01)]
            )
    return log


FAULTY = {
    "links": [
        {"delay": {"ms": 30, "jitter_ms": 10}, "loss": GE_PRESETS["moderate"], "duplicate": 0.1}
    ]
}


@pytest.mark.slow
def test_the_same_seed_gives_the_same_faults_and_another_seed_does_not():
    assert fate_log(injector(4, **FAULTY)) == fate_log(injector(4, **FAULTY))
    assert fate_log(injector(4, **FAULTY)) != fate_log(injector(5, **FAULTY))
    seeded = {**FAULTY, "seed": 9}  # faults.seed wins over the bridge's seed
    assert fate_log(injector(1, **seeded)) == fate_log(injector(2, **seeded))


def test_one_links_faults_do_not_depend_on_traffic_on_other_links():
    alone = fate_log(injector(3, **FAULTY), agents=(1,))
    mixed = fate_log(injector(3, **FAULTY), agents=(2, 1, 3))[1::3]
    assert alone == mixed


# -- records and flags -------------------------------------------------------


def test_a_message_record_carries_its_send_time_delivery_time_and_age():
    record = message_record(
        {"v": 1, "seq": 5, "t": 1.0}, sent_at=1.0, delivered_at=1.25, fault="delay"
    )
    assert (
        record["age"] == pytest.approx(0.25) and record["fault"] == "delay" and record["seq"] == 5
    )
    lost = message_record({"v": 1, "seq": 6}, sent_at=1.0, delivered_at=None, fault="drop")
    assert lost["delivered_at"] is None and lost["age"] is None
    # a decoded command, as the bridge's decoder gives it
    cmd = decode_cmd(encode_cmd(7, 0.5, 0.25, -1.5, 6))
    record = message_record(cmd, sent_at=0.5, delivered_at=0.75, fault=None)
    assert list(record["u"]) == [0.25, -1.5] and record["seq"] == 7 and record["age"] == 0.25


def test_cli_flags_add_one_rule_for_every_link_that_overrides_the_config():
    base = FaultsConfig.model_validate(
        {"links": [{"agent": 2, "loss": {"p": 0.9}, "duplicate": 0.3}]}
    )
    faults = faults_from_flags(base, delay_ms=25, jitter_ms=5, drop=0.1)
    link = faults.link(2, "sense")
    assert link.loss.p == 0.1 and link.delay.ms == 25 and link.delay.jitter_ms == 5
    assert link.duplicate == 0.3  # not set by a flag, kept from the config
    assert faults_from_flags(base) is base
    assert faults_from_flags(base, burst="heavy").link(1, "cmd").loss.kind == "gilbert_elliott"


@pytest.mark.parametrize(
    "flags, message",
    [
        ({"drop": 1.5}, "--drop: 1.5 must be in [0, 1]"),
        ({"delay_ms": -1}, "--delay-ms: -1 must be a finite number >= 0"),
        ({"jitter_ms": float("nan")}, "--jitter-ms: nan must be a finite number >= 0"),
        ({"burst": "storm"}, "--burst: unknown preset 'storm'; choose from light, moderate, heavy"),
        ({"drop": 0.1, "burst": "light"}, "--drop and --burst both set the loss; give one of them"),
    ],
)
def test_bad_fault_flags_raise_one_clear_line(flags, message):
    with pytest.raises(ValueError) as error:
        faults_from_flags(FaultsConfig(), **flags)
    assert str(error.value) == message


def test_messages_handed_on_past_a_faultless_seam_are_counted_as_submitted_ones_are():
    inj = injector()
    assert inj.passthrough
    inj.submit(1, "sense", b"m", 0.0)
    inj.due(0.0)
    inj.handed_on("sense", [1, 2])
    inj.handed_on("cmd", [3])
    assert inj.counts(1, "sense").delivered == 2 and inj.counts(2, "sense").delivered == 1
    assert inj.counts(3, "cmd").delivered == 1 and inj.counts(3, "sense").delivered == 0
    assert inj.pending == 0
    with pytest.raises(RuntimeError):
        injector(links=[{"loss": {"kind": "iid", "p": 0.5}}]).handed_on("sense", [1])
