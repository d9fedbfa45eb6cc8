"""`swarm sweep --pool`: warm processes reused run after run give the runs of fresh processes.

Real processes, real zenoh on loopback, real MCAP read back: the lockstep `/state` of every
pool run, the second one included (state left over from the first would show there), is
byte-identical to the same run by a fresh `swarm up --lockstep` (the sweep without
`--pool`). And a pool survives bad messages, a member that dies fails its run only, and a
pool runs wall-clock runs too.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

import harness

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = ROOT / "configs" / "triangle.yaml"
SAME_VERDICT = (
    "converged",
    "convergence_time",
    "final_max_edge_error",
    "flips",
    "steady_error",
    "duration",
    "stopped_by",
    "seed",
)


def state_bytes(path) -> list[tuple[int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as handle:
        return [
            (m.log_time, bytes(m.data))
            for _s, _c, m in make_reader(handle).iter_messages(topics=["/state"])
        ]


def sweep(out: Path, *more: str) -> harness.Result:
    # two cells, in this order: loss only, then delay and loss (the seeded random streams)
    return harness.run_swarm(
        "sweep",
        TRIANGLE,
        "--delay-ms",
        "0,30",
        "--drop",
        "0.2",
        "--K",
        "20",
        "--lockstep",
        "--duration",
        "1.5",
        "--jobs",
        "1",
        "--out",
        out,
        "--no-progress",
        *more,
        timeout=240,
    )


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(300)
def test_runs_of_a_warm_pool_record_the_very_states_of_fresh_runs_the_second_run_included(tmp_path):
    pooled = sweep(tmp_path / "pool", "--pool")
    assert pooled.returncode == 0, pooled.stderr
    assert "1 pool(s) started, 2 run(s) on warm processes, 0 fresh" in pooled.stderr
    assert harness.leftovers() == []  # the sweep stopped its pool
    fresh = sweep(tmp_path / "fresh")
    assert fresh.returncode == 0, fresh.stderr

    cells = sorted(p.name for p in (tmp_path / "pool" / "runs").iterdir())
    assert cells == ["K20_delay0ms_drop0.2", "K20_delay30ms_drop0.2"]
    for cell in cells:
        states = {
            kind: state_bytes(tmp_path / kind / "runs" / cell / "r0.mcap")
            for kind in ("pool", "fresh")
        }
        assert len(states["pool"]) == 76  # 1.5 s at 50 Hz, and the start
        assert states["pool"] == states["fresh"], cell
        verdicts = {
            kind: json.loads((tmp_path / kind / "runs" / cell / "r0.json").read_text())
            for kind in ("pool", "fresh")
        }
        assert {k: verdicts["pool"]["verdict"][k] for k in SAME_VERDICT} == {
            k: verdicts["fresh"]["verdict"][k] for k in SAME_VERDICT
        }
        pool_agents = verdicts["pool"]["verdict"]["per_agent"]
        for agent, row in verdicts["fresh"]["verdict"]["per_agent"].items():
            for key in ("delivered", "lost", "superseded", "sense_sent", "sense_dropped", "alive"):
                assert pool_agents[agent][key] == row[key], (cell, agent, key)
        assert sum(row["lost"] + row["sense_dropped"] for row in pool_agents.values()) > 0


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(300)
def test_a_pool_skips_bad_messages_a_dead_member_fails_only_its_run_and_wall_runs_work(tmp_path):
    from swarm.runtime.run_config import load_config
    from swarm.tools.sweep import grid as sweeps
    from swarm.tools.sweep.warm_pool import PoolRunner

    settings = sweeps.Settings(
        config=load_config(TRIANGLE).model_dump(mode="json"), duration=1.0, lockstep=True
    )
    long_run = sweeps.Settings(**{**settings.__dict__, "duration": 600.0})
    job = sweeps.Sweep(tmp_path, settings, sweeps.grid([20], [0], [0]), 3, None)
    job.prepare()
    first, second, third = job.specs()
    second = sweeps.RunSpec(**{**second.__dict__, "settings": long_run})
    wall_clock = sweeps.Settings(**{**settings.__dict__, "lockstep": False})
    third = sweeps.RunSpec(**{**third.__dict__, "settings": wall_clock})
    runner = PoolRunner(timeout_s=120)
    try:
        pool = runner._take(first, load_config(first.config_path))
        runner._give_back(pool)
        session, keys = pool.session, pool.keys
        for key in (keys.run, keys.end, keys.reset):
            for payload in (
                b"\xff",
                b"[]",
                b'{"v":1,"run":"no spaces allowed"}',
                b'{"v":1,"run":"r1","config":{"K":"high"},"duration":1}',
                b'{"v":2,"run":"r2"}',
            ):
                session.put(key, payload)
        time.sleep(0.5)
        outcome = runner(first)
        assert outcome.ok, outcome.error
        assert outcome.verdict["duration"] == 1.0
        assert pool.healthy and all(m.popen.poll() is None for m in pool.members.values())

        victim = pool.members["agent-2"].popen.pid
        threading.Timer(1.0, os.kill, (victim, signal.SIGKILL)).start()
        started = time.monotonic()
        outcome = runner(second)  # 600 s of plant time: still running when the member dies
        assert not outcome.ok and time.monotonic() - started < 60
        assert "pool member agent-2" in outcome.error and f"pid {victim}" in outcome.error
        assert "status -9" in outcome.error, outcome.error
        assert all(m.popen.poll() is not None for m in pool.members.values())  # stopped

        outcome = runner(third)  # on a new pool, in wall-clock mode this time
        assert outcome.ok, outcome.error
        assert outcome.verdict["mode"] == "wall" and outcome.verdict["duration"] == 1.0
        assert all(
            row["alive"] and row["delivered"] > 0 for row in outcome.verdict["per_agent"].values()
        )
        assert runner.pools_started == 2 and runner.fresh_runs == 0
    finally:
        runner.close()
    assert harness.leftovers() == []


def _pool_members_of(pid: int) -> dict[str, tuple[int, str, int, list[str]]]:
    """member -> (pid, process name, session, command line) of `pid`'s pool processes."""
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            argv = Path(f"/proc/{entry}/cmdline").read_bytes().decode().rstrip("\0").split("\0")
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) != pid:
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        if "pool-bridge" in argv:
            found["bridge"] = (int(entry), name, int(fields[3]), argv)
        elif "pool-agent" in argv:
            found[argv[argv.index("--ids") + 1]] = (int(entry), name, int(fields[3]), argv)
    return found


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(200)
@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_a_sweep_forks_its_first_pools_members_unless_told_to_spawn_them(tmp_path, start):
    env = {**os.environ, "SWARM_AGENT_START": start}
    args = ("sweep", TRIANGLE, "--delay-ms", "0", "--drop", "0", "--lockstep", "--pool")
    sweep = harness.swarm(
        *args, "--duration", "100000", "--out", tmp_path, "--no-progress", timeout=150, env=env
    )
    try:
        members: dict = {}

        def all_four() -> bool:
            members.update(_pool_members_of(sweep.pid))
            return len(members) == 4

        assert harness.wait_for(all_four, 60), f"{members}\n{sweep.stderr}"
        assert sorted(members) == ["1", "2", "3", "bridge"]
        for member, (pid, name, session, argv) in members.items():
            assert session == pid, member  # a session (process group) of its own
            if start == "spawn":
                assert name == "swarm", (member, name)
            elif member == "bridge":
                assert name == "swarm p-bridge"
            else:
                assert name == f"swarm p-agent {member}"
                assert argv[-4:-2] == ["--ids", member] and argv[-2] == "--connect"
        time.sleep(1.0)  # the run is under way
        os.kill(sweep.pid, signal.SIGINT)
        assert sweep.wait(timeout=60) == 1
        assert "interrupted" in sweep.stderr
    finally:
        sweep.kill()
    assert harness.wait_for(lambda: harness.leftovers() == [], 10), harness.leftovers()


FOUR_PEER = "name: four-peer\nd: 1.0\nK: 20.0\ntriangles: [[1, 2, 3], [3, 2, 4]]\n"


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(300)
def test_a_warm_pool_runs_peer_mode_as_fresh_processes_do(tmp_path):
    """`--exchange peer --pool`: the delays and drops on the agent-to-agent links; every
    pool run, the second included, records the /state of the peer twin bit for bit, which
    fresh lockstep peer runs equal (tests/test_exchange_network.py), and the sweep's cells
    are the twin engine's."""
    from test_twin import first_difference

    from swarm.formation.twin import run_twin
    from swarm.tools.recording.reader import read_run

    config = tmp_path / "four.yaml"
    config.write_text(FOUR_PEER)
    grid = ["--delay-ms", "0,30", "--drop", "0.2", "--K", "20", "--lockstep", "--duration", "1.5"]
    common = [*grid, "--jobs", "1", "--no-progress", "--exchange", "peer"]
    pooled = harness.run_swarm(
        "sweep", config, *common, "--out", tmp_path / "pool", "--pool", timeout=240
    )
    assert pooled.returncode == 0, pooled.stderr
    assert "1 pool(s) started, 2 run(s) on warm processes, 0 fresh" in pooled.stderr
    assert harness.leftovers() == []
    twin = harness.run_swarm(
        "sweep", config, *common, "--out", tmp_path / "twin", "--engine", "twin", timeout=120
    )
    assert twin.returncode == 0, twin.stderr
    for cell in ("K20_delay0ms_drop0.2", "K20_delay30ms_drop0.2"):
        folder = tmp_path / "pool" / "runs" / cell
        outcome = json.loads((folder / "r0.json").read_text())
        run = read_run(folder / "r0.mcap")
        assert run.config.exchange == "peer" and run.config.faults.links[-1].direction == "peer"
        assert len(run.times) == 76
        expected = run_twin([run.config], 1.5, seeds=[outcome["verdict"]["seed"]])
        problem = first_difference(run.times, run.positions, expected.positions(0))
        assert problem is None, (cell, problem)
        links = outcome["verdict"]["peer"]["links"]
        assert sum(link["dropped"] for link in links.values()) > 0  # drop 0.2 on peer links
    cells = {
        kind: {
            (row["delay_ms"], row["drop"]): (row["success_rate"], row["median_convergence_time"])
            for row in json.loads((tmp_path / kind / "results.json").read_text())["cells"]
        }
        for kind in ("pool", "twin")
    }
    assert cells["pool"] == cells["twin"]
