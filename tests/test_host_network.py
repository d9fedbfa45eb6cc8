"""`swarm host` through real processes: hosted agents are interchangeable with lone ones.

A formation with some agents in one `swarm host` process and the rest as `swarm agent`
processes converges; on the bus it shows exactly the keys and liveliness tokens of a
one-process-per-agent run; and in lockstep it records the very same `/state`, bit for
bit, as `swarm up` with one process per agent.
"""

from __future__ import annotations

import json
import signal
import threading
import time

import pytest

import harness
from harness import CONFIGS
from lockstep_compare import assert_same_states

pytestmark = [pytest.mark.network, pytest.mark.slow]

PAPER = CONFIGS / "paper-fig1.yaml"
TRIANGLE = CONFIGS / "triangle.yaml"


def state_bytes(path) -> list[tuple[int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as handle:
        return [
            (m.log_time, bytes(m.data))
            for _s, _c, m in make_reader(handle).iter_messages(topics=["/state"])
        ]


class Observer:
    """A client session on the bridge noting every key published under the run and every
    liveliness token that appeared."""

    def __init__(self, endpoint: str, run: str):
        import zenoh

        from swarm.runtime.run_config import TransportConfig
        from swarm.runtime.session import open_with_retry, zenoh_config

        self.prefix = f"swarm/{run}/"
        self.keys: set[str] = set()
        self.tokens: set[str] = set()
        self._lock = threading.Lock()
        self.session = open_with_retry(
            zenoh_config(TransportConfig(), "viewer", connect=[endpoint]), timeout=20
        )
        self._put = zenoh.SampleKind.PUT
        self._data = self.session.declare_subscriber(self.prefix + "**", self._on_data)
        self._alive = self.session.liveliness().declare_subscriber(
            self.prefix + "alive/*", self._on_alive, history=True
        )

    def _on_data(self, sample) -> None:
        with self._lock:
            self.keys.add(str(sample.key_expr)[len(self.prefix) :])

    def _on_alive(self, sample) -> None:
        if sample.kind == self._put:
            with self._lock:
                self.tokens.add(str(sample.key_expr)[len(self.prefix) :])

    def close(self) -> None:
        self.session.close()


def run_mixed(config, layout, run: str, *bridge_args, record=None):
    """The bridge plus `layout` ([("host", "1-7"), ("agent", "8"), ...]) until the bridge
    finishes; (verdict, observer, processes of the layout and their exit codes)."""
    args = [
        "bridge",
        config,
        "--jsonl",
        "--run",
        run,
        "--start-timeout",
        "60",
        "--finish-grace",
        "3",
        *bridge_args,
    ]
    if record:
        args += ["--record", record]
    bridge = harness.swarm(*args, timeout=150)
    ready = json.loads(bridge.wait_for_line(lambda line: '"ready"' in line, timeout=30))
    observer = Observer(ready["connect"], run)
    try:
        lockstep = ["--lockstep"] if "--lockstep" in bridge_args else []
        procs = []
        for kind, ids in layout:
            option = "--ids" if kind == "host" else "--id"
            procs.append(
                harness.swarm(
                    kind,
                    config,
                    option,
                    ids,
                    "--run",
                    run,
                    "--connect",
                    ready["connect"],
                    *lockstep,
                    timeout=150,
                )
            )
        bridge.wait_for_line(lambda line: '"finished"' in line, timeout=120)
        began = time.monotonic()
        for proc in procs:
            proc.signal_leader(signal.SIGTERM)
        codes = [proc.wait(timeout=20) for proc in procs]
        took = time.monotonic() - began
        verdict = json.loads(bridge.wait_for_line(lambda line: '"verdict"' in line, timeout=30))[
            "verdict"
        ]
        bridge.wait(timeout=30)
    finally:
        observer.close()
    return verdict, observer, codes, took


def expected_bus(n: int) -> tuple[set[str], set[str]]:
    """What a run of n agents, one process each, shows under its prefix."""
    keys = {"clock", "state"} | {
        f"agent/{a}/{kind}" for a in range(1, n + 1) for kind in ("sense", "cmd", "status")
    }
    tokens = {"alive/bridge"} | {f"alive/{a}" for a in range(1, n + 1)}
    return keys, tokens


@pytest.mark.timeout(240)
def test_a_lockstep_run_with_hosted_agents_records_the_same_states_as_one_process_per_agent(
    tmp_path,
):
    reference = tmp_path / "processes.mcap"
    result = harness.run_swarm(
        "up",
        PAPER,
        "--lockstep",
        "--until-converged",
        "--seed",
        "5",
        "--record",
        reference,
        "--json",
        timeout=150,
    )
    assert result.returncode == 0, result.stderr
    alone = json.loads(result.stdout.strip().splitlines()[-1])

    mixed = tmp_path / "mixed.mcap"
    verdict, observer, codes, _ = run_mixed(
        PAPER,
        [("host", "1-7"), ("agent", "8"), ("agent", "9"), ("agent", "10")],
        "host-lockstep",
        "--lockstep",
        "--until-converged",
        "--seed",
        "5",
        record=str(mixed),
    )
    assert codes == [0, 0, 0, 0]
    assert verdict["converged"] and verdict["agents_alive"] == 10
    for agent, row in verdict["per_agent"].items():
        assert row["alive"] and row["deaths"] == 0 and row["sent"] is not None, (
            agent
        )  # its own status arrived
    same = ("converged", "convergence_time", "final_max_edge_error", "flips", "duration")
    assert {k: verdict[k] for k in same} == {k: alone[k] for k in same}
    states = assert_same_states(mixed, reference, "hosted against one process per agent")
    assert len(states) > 50

    keys, tokens = expected_bus(10)
    assert observer.keys == keys
    assert observer.tokens == tokens


@pytest.mark.timeout(150)
def test_hosted_and_lone_agents_converge_together_on_the_wall_clock_and_stop_on_sigterm():
    verdict, observer, codes, took = run_mixed(
        TRIANGLE,
        [("host", "1-2"), ("agent", "3")],
        "host-wall",
        "--until-converged",
        "--duration",
        "30",
    )
    assert (
        verdict["converged"] and verdict["mode"] == "wall" and verdict["stopped_by"] == "converged"
    )
    assert codes == [0, 0]
    assert took < 5.0, (
        took
    )  # both exit promptly on SIGTERM (1 s each by contract; margin for a loaded machine)
    for agent, row in verdict["per_agent"].items():
        assert row["alive"] and row["delivered"] > 0 and row["sent"] is not None, agent
    keys, tokens = expected_bus(3)
    assert observer.keys == keys - {"clock"}  # no lockstep clock on the wall clock
    assert observer.tokens == tokens


@pytest.mark.timeout(120)
def test_swarm_up_hosts_runs_the_whole_formation_in_host_processes_and_converges():
    result = harness.run_swarm(
        "up",
        PAPER,
        "--lockstep",
        "--until-converged",
        "--seed",
        "5",
        "--hosts",
        "2",
        "--json",
        timeout=100,
    )
    assert result.returncode == 0, result.stderr
    verdict = json.loads(result.stdout.strip().splitlines()[-1])
    assert verdict["converged"] and verdict["agents_alive"] == 10
    assert all(row["alive"] and row["sent"] is not None for row in verdict["per_agent"].values())
