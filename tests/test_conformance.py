"""`swarm conformance`: our agent and the minimal example pass every check, and each
deliberately broken agent fails exactly the check that names its mistake."""

from __future__ import annotations

import json
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor

import broken_agents
import pytest

import harness
from harness import CONFIGS, ROOT

TRIANGLE = CONFIGS / "triangle.yaml"
OURS = [
    *harness.SWARM,
    "agent",
    "{config}",
    "--id",
    "{id}",
    "--run",
    "{run}",
    "--connect",
    "{connect}",
    "{lockstep_flag}",
]
MINIMAL = [
    sys.executable,
    str(ROOT / "examples" / "minimal_agent" / "agent.py"),
    "--id",
    "{id}",
    "--run",
    "{run}",
    "--connect",
    "{connect}",
    "--config",
    "{config}",
    "--lockstep",
    "{lockstep}",
    "--zenoh-config",
    "{zenoh_config}",
]
ROLES = {1: "leader", 2: "distance", 3: "triangle"}
CHECKS = 17


def conformance(
    agent: int,
    command: list[str],
    *options: str,
    timeout: float = 120.0,
    config=TRIANGLE,
    lockstep_timeout: float = 10.0,
):
    # --shutdown-limit: the 1 s of the protocol is checked by test_runtime_network on our agent.
    # --lockstep-timeout: a broken law answers as fast as a good one. Here a stall of a loaded
    # machine must neither make a conformant agent fail nor a broken one fail a second check.
    with tempfile.TemporaryDirectory(prefix="conformance-test-") as logs:
        result = harness.run_swarm(
            "conformance",
            config,
            "--id",
            agent,
            "--json",
            "--shutdown-limit",
            "3",
            "--lockstep-timeout",
            f"{lockstep_timeout:g}",
            "--logs",
            logs,
            *options,
            "--",
            *command,
            timeout=timeout,
        )
        assert result.stdout.strip(), result.stderr
        report = json.loads(result.stdout.strip().splitlines()[-1])
        assert all(path.startswith(logs) for path in report["logs"])
        return result.returncode, report


def by_result(report: dict, result: str) -> set[str]:
    return {check["name"] for check in report["checks"] if check["result"] == result}


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(150)
# Our agent in each of the three roles; the minimal example in the one that checks all 17
# (its leader and distance roles are its role-3 code with fewer parents; a lockstep triangle
# of minimal agents in all three roles converges in tests/test_foreign_agents.py).
@pytest.mark.parametrize("agent, which", [(1, "ours"), (2, "ours"), (3, "ours"), (3, "minimal")])
def test_our_agent_and_the_minimal_agent_pass_every_check(which, agent):
    code, report = conformance(agent, OURS if which == "ours" else MINIMAL)
    assert report["role"] == ROLES[agent]
    assert code == 0 and report["passed"], [c for c in report["checks"] if c["result"] == "fail"]
    skipped = by_result(report, "skip")
    expected_skips = {1: {"law-area", "own-frame", "stale"}, 2: {"law-area"}, 3: set()}[agent]
    assert skipped == expected_skips  # every other rule was really checked
    assert len(report["checks"]) == CHECKS


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(150)
@pytest.mark.parametrize("kind", sorted(broken_agents.MISTAKES))
def test_each_broken_minimal_agent_fails_exactly_the_check_that_names_its_mistake(kind):
    """tests/broken_agents.py: the minimal agent with one mistake, in the time mode where
    the mistake shows (the other mode is the unbroken agent's, covered above)."""
    mistake, mode, _ = broken_agents.MISTAKES[kind]
    command = [sys.executable, str(ROOT / "tests" / "broken_agents.py"), kind, *MINIMAL[2:]]
    code, report = conformance(3, command, "--mode", mode)
    assert code == 1 and not report["passed"]
    assert by_result(report, "fail") == {mistake}, report["checks"]
    detail = next(c["detail"] for c in report["checks"] if c["name"] == mistake)
    assert detail and not detail.startswith("not run"), detail


def test_every_broken_agent_is_the_minimal_agent_with_its_replacements_applied():
    every = {**broken_agents.MISTAKES, **broken_agents.PEER_MISTAKES}
    every.update(broken_agents.ROS2_MISTAKES)  # the zenoh-ros2-sdk agent's
    for kind, (_, mode, replacements) in every.items():
        text = broken_agents.source(kind)
        original = broken_agents.agent_of(kind).read_text()
        assert text != original and mode in ("lockstep", "wall", "both"), kind
        compile(text, kind, "exec")
        assert all(new in text for _, new in replacements), kind
    with pytest.raises(ValueError, match="unknown kind"):
        broken_agents.source("nope")


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(150)
@pytest.mark.parametrize(
    "kind, mistake, mode",
    [
        ("world-frame", "own-frame", "lockstep"),
        ("flip-area", "law-area", "lockstep"),
        ("ignore-stale", "stale", "lockstep"),
        ("ignore-sigterm", "shutdown", "lockstep"),
    ],
)
def test_a_broken_agent_fails_exactly_the_check_that_names_its_mistake(kind, mistake, mode):
    code, report = conformance(3, [*OURS, "--misbehave", kind], "--mode", mode)
    assert code == 1 and not report["passed"]
    assert by_result(report, "fail") == {mistake}, report["checks"]
    detail = next(c["detail"] for c in report["checks"] if c["name"] == mistake)
    assert detail  # says what was seen


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(150)
def test_on_the_wall_clock_too_an_agent_that_ignores_staleness_fails_the_stale_check():
    """Wall-clock timing depends on the machine's load, so this asserts only the one check
    (the lockstep case above shows it is the only one failing)."""
    code, report = conformance(3, [*OURS, "--misbehave", "ignore-stale"], "--mode", "wall")
    assert code == 1 and "stale" in by_result(report, "fail")
    detail = next(c["detail"] for c in report["checks"] if c["name"] == "stale")
    assert detail.startswith("wall clock: u = ")


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(150)
def test_a_token_declared_before_the_subscriptions_fails_the_handshake():
    # it loses the first tick, which the kit waits for until its timeout: 2 s, not 10 (a
    # stall can add a failed check, never take the handshake's away)
    code, report = conformance(
        3, [*OURS, "--misbehave", "token-first"], "--mode", "lockstep", lockstep_timeout=2.0
    )
    assert code == 1
    # it also loses the first tick, which the bridge publishes as soon as it sees the token
    assert "handshake" in by_result(report, "fail")


@pytest.mark.network
@pytest.mark.slow
def test_the_text_report_has_one_line_per_check_and_bad_input_one_error_line(tmp_path):
    bad = harness.run_swarm("conformance", TRIANGLE, "--id", "3", "--", "env", "{nope}", timeout=60)
    assert bad.returncode == 1 and bad.stderr.startswith("error: ") and "{nope}" in bad.stderr
    bad = harness.run_swarm(
        "conformance", TRIANGLE, "--id", "9", "--", "env", "{lockstep}", timeout=60
    )
    assert bad.returncode == 1 and "has agents 1..3" in bad.stderr
    bad = harness.run_swarm("conformance", TRIANGLE, "--id", "3", "--", "env", "x", timeout=60)
    assert bad.returncode == 1 and "{lockstep}" in bad.stderr


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(60)
def test_an_agent_that_never_joins_fails_with_what_was_seen(tmp_path):
    result = harness.run_swarm(
        "conformance",
        TRIANGLE,
        "--id",
        "3",
        "--mode",
        "lockstep",
        "--start-timeout",
        "1",
        "--logs",
        tmp_path,
        "--",
        "env",
        "true",
        timeout=60,
    )
    assert result.returncode == 1
    lines = result.stdout.strip().splitlines()
    handshake = next(line for line in lines if "handshake" in line)
    assert handshake.startswith("FAIL") and "never joined" in handshake
    assert lines[-1] == "NOT conformant"


CRASHING = """
import json, os, sys, zenoh
a = dict(zip(sys.argv[1::2], sys.argv[2::2]))
c = zenoh.Config(); c.insert_json5("mode", '"client"')
c.insert_json5("connect/endpoints", json.dumps([a["--connect"]]))
s = zenoh.open(c); base = f"swarm/{a['--run']}"; me = a["--id"]
pub = s.declare_publisher(f"{base}/agent/{me}/cmd")
def tick(sample):
    t = json.loads(sample.payload.to_bytes())
    if t["tick"] >= 3: os._exit(7)
    pub.put(json.dumps({"v": 1, "seq": t["tick"], "t": t["t"], "u": [0.0, 0.0], "sense_seq": None}))
subs = [s.declare_subscriber(f"{base}/agent/{me}/sense", lambda x: None),
        s.declare_subscriber(f"{base}/clock", tick)]
token = s.liveliness().declare_token(f"{base}/alive/{me}")
import time; time.sleep(60)
"""


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(60)
def test_an_agent_that_dies_during_the_checks_fails_the_rest_as_not_run_and_the_kit_ends_soon(
    tmp_path,
):
    script = tmp_path / "crashing.py"
    script.write_text(CRASHING)
    code, report = conformance(
        3,
        [sys.executable, str(script), "--id", "{id}", "--run", "{run}", "--connect", "{connect}"],
        "--mode",
        "lockstep",
        timeout=50,
    )
    assert code == 1
    checks = {c["name"]: c for c in report["checks"]}
    assert checks["handshake"]["result"] == "pass" and checks["waiting"]["result"] == "pass"
    assert "exited with status 7" in checks["lockstep-answer"]["detail"]
    assert checks["shutdown"]["result"] == "fail" and checks["shutdown"]["detail"].startswith(
        "not run"
    )
    assert checks["wall-clock"]["result"] == "skip"


TARGET_TRIANGLE = """
name: target-triangle
d: 1.0
K: 5.0
kappa: 0.7
v_max: 2.0
triangles: [[1, 2, 3]]
target: {1: [0.0, 0.0], 2: [2.0, 0.0], 3: [0.5, 1.5]}
"""


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_the_minimal_agent_passes_with_a_target_shape_gains_and_saturation(tmp_path):
    config = tmp_path / "target.yaml"
    config.write_text(TARGET_TRIANGLE)
    code, report = conformance(3, MINIMAL, "--mode", "lockstep", config=config)
    assert code == 0 and report["passed"], [c for c in report["checks"] if c["result"] == "fail"]
    assert report["formation"] == "target-triangle"
    assert by_result(report, "skip") == {"wall-clock", "wall-stamps", "throttle"}
    skip = next(c["detail"] for c in report["checks"] if c["name"] == "throttle")
    assert skip == "skip: checked on the wall clock only; this run: --mode lockstep"


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_the_minimal_agent_passes_a_distance_only_config_and_law_area_says_no_area_term():
    code, report = conformance(
        3, MINIMAL, "--mode", "lockstep", config=CONFIGS / "paper-fig1-distance-only.yaml"
    )
    assert code == 0 and report["passed"], [c for c in report["checks"] if c["result"] == "fail"]
    law_area = next(c for c in report["checks"] if c["name"] == "law-area")
    assert law_area["result"] == "pass" and "distance_only: no area term" in law_area["rule"]


@pytest.mark.network
@pytest.mark.slow
def test_an_agent_that_implements_other_laws_is_skipped_with_the_reason():
    """--laws: the agent declares what it implements; nothing runs for another law."""
    code, report = conformance(
        3,
        MINIMAL,
        "--laws",
        "hierarchical",
        config=CONFIGS / "paper-fig1-distance-only.yaml",
    )
    assert code == 0 and report["passed"] and report["logs"] == []
    assert {c["result"] for c in report["checks"]} == {"skip"}
    assert all("law is distance_only" in c["detail"] for c in report["checks"])
    bad = harness.run_swarm(
        "conformance", TRIANGLE, "--id", "3", "--laws", "mine", "--", "env", "x", timeout=60
    )
    assert bad.returncode == 1 and bad.stderr.startswith("error: --laws: mine: not a known law")


PEER_TRIANGLE = "name: triangle-peer\nd: 1.0\nK: 20.0\ntriangles: [[1, 2, 3]]\nexchange: peer\n"
PEER_CHECKS = {"peer-publish", "peer-frame", "peer-stale", "peer-parents", "peer-newest"}
# the sensed rules a peer run skips, each saying why (docs/protocol.md#checking-peer-mode)
PEER_SKIPS = {"own-frame", "newest", "stale"}


def peer_config(tmp_path, carriage: str = "simulated"):
    path = tmp_path / f"triangle-{carriage}.yaml"
    path.write_text(PEER_TRIANGLE + f"peer_carriage: {carriage}\n")
    return path


def side_by_side(runs: dict, workers: int) -> dict:
    """Several kits at once (each mostly waits: on its agent, on the wall clock's pace),
    `runs` name -> conformance()'s arguments; returns name -> (code, report)."""
    with ThreadPoolExecutor(workers) as pool:
        futures = {name: pool.submit(conformance, *args, **kw) for name, (args, kw) in runs.items()}
        return {name: future.result() for name, future in futures.items()}


def check_conformant(name: str, code: int, report: dict) -> None:
    failed = [c for c in report["checks"] if c["result"] == "fail"]
    assert code == 0 and report["passed"], (name, failed)
    results = {c["name"]: c["result"] for c in report["checks"]}
    assert len(results) == CHECKS + len(PEER_CHECKS)
    assert by_result(report, "skip") == PEER_SKIPS, name
    detail = {c["name"]: c["detail"] for c in report["checks"]}
    # each check of both modes ran in both (its wall-clock part names itself)
    for check in ("waiting", "peer-publish", "peer-stale", "peer-newest", "restart"):
        assert "wall clock" in detail[check] and not detail[check].startswith("wall"), (
            name,
            check,
            detail[check],
        )
    for check in ("peer-frame", "peer-parents"):
        assert "lockstep only: " in detail[check], (name, detail[check])
    assert "parent 2 back from seq 0" in detail["restart"], detail["restart"]
    assert "kinds dropped" in detail["out-of-range"], detail["out-of-range"]


def check_broken(kind: str, code: int, report: dict) -> None:
    mistake, mode, _ = broken_agents.PEER_MISTAKES[kind]
    assert code == 1 and not report["passed"], kind
    assert by_result(report, "fail") == {mistake}, (kind, report["checks"])
    detail = next(c["detail"] for c in report["checks"] if c["name"] == mistake)
    assert detail and not detail.startswith("not run"), (kind, detail)
    if mode == "both":  # failed in lockstep first, then on the wall clock
        assert not detail.startswith("wall clock") and "wall clock" in detail, (kind, detail)


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(200)
def test_in_peer_mode_our_agent_and_the_minimal_agent_pass_and_each_broken_one_fails_its_check(
    tmp_path,
):
    """Our agent (direct carriage) and the minimal agent (simulated channel) pass every
    check in both time modes; each of tests/broken_agents.py's PEER_MISTAKES fails exactly
    the check that names it, in the time mode where it shows ("both": in each, and both
    run). The kits run several at once, the longest first, so that the pool ends together."""
    runs = {
        "minimal, simulated": ((3, MINIMAL), {"config": peer_config(tmp_path, "simulated")}),
        "ours, direct": ((3, OURS), {"config": peer_config(tmp_path, "direct")}),
    }
    order = {"both": 0, "wall": 1, "lockstep": 2}
    mistakes = broken_agents.PEER_MISTAKES
    for kind in sorted(mistakes, key=lambda k: order[mistakes[k][1]]):
        mode = mistakes[kind][1]
        command = [sys.executable, str(ROOT / "tests" / "broken_agents.py"), kind, *MINIMAL[2:]]
        modes = () if mode == "both" else ("--mode", mode)
        runs[kind] = ((3, command, *modes), {"config": peer_config(tmp_path)})
    for name, (code, report) in side_by_side(runs, workers=5).items():
        if name in mistakes:
            check_broken(name, code, report)
        else:
            check_conformant(name, code, report)
