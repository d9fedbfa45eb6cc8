"""The checks of `swarm conformance`, one per rule of docs/protocol.md.

The agent under test runs alone against a `ScriptedBridge`: once in lockstep (where
the kit decides every measurement and tick and so can compare each answer with the
reference law exactly) and once on the wall clock (timing: nothing before the first
measurement, a tick per measurement but at most one per quarter period, its own clock
in `t`, zero when stale, the newest measurement, a bridge restart). Each check collects
what it saw; it passes only if nothing went against its rule.

Every check but `law-area` uses measurements whose signed area is on target (the area
term is zero) in a frame equal to the world's, so that one mistake in the law or the
frame shows in the one check that names it, not in all of them.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from swarm.formation.graph import Formation
from swarm.runtime.messages import (
    MAX_ABS,
    MAX_COUNT,
    DecodeError,
    StateEncoder,
    decode_cmd,
    decode_status,
    encode_sense,
    encode_tick,
)
from swarm.tools.conformance import ros2_wall
from swarm.tools.conformance.peer_checks import NOT_IN_PEER, PEER_FORM, PEER_RULES, PeerScenes
from swarm.tools.conformance.peer_wall import PEER_LOCKSTEP_ONLY, PeerWall
from swarm.tools.conformance.reference import REL_TOL, Measurements, Reference, close, rotate
from swarm.tools.conformance.ros2_wall import WallCmd
from swarm.tools.conformance.scripted_bridge import PeerSetup, ScriptedBridge, free_loopback_port
from swarm.tools.errors import ToolError
from swarm.tools.launch.foreign_agents import fill
from swarm.tools.processes import signal_group, spawn, stop_all

RULES = {
    "handshake": "declares its liveliness token only after its subscriptions",
    "lockstep-answer": "answers every lockstep tick with one valid Cmd (seq = tick, t = tick's t) "
    "within the timeout",
    "congestion": "lockstep: publishes every answer with congestion control block (never dropped)",
    "waiting": "before its first measurement: lockstep answers u = 0, sense_seq null; "
    "wall clock sends nothing",
    "law-distance": f"command = reference law, distance terms (area on target), to {REL_TOL:g} "
    "relative",
    "law-area": "command = reference law with an area error (the signed-area term), "
    f"to {REL_TOL:g} relative",
    "own-frame": "command is in its own frame: turning the frame by a turns the command by a",
    "newest": "uses the newest measurement and ignores one with an older seq (both time modes)",
    "stale": "commands zero once its measurement is older than stale_after, the law while it is "
    "fresh",
    "malformed": "survives malformed, truncated and wrong-version measurements and ticks, "
    "keeps the held one",
    "out-of-range": "drops measurements with NaN/Infinity, numbers beyond +-1e9, counts beyond "
    "2^53 or true for an integer, keeps the held one",
    "status": "publishes valid statuses with its id about once a second",
    "wall-clock": "wall clock: commands from each new measurement soon after it arrives",
    "wall-stamps": "wall clock: Cmd seq counts its commands from 0, t is s since its first "
    "measurement on its own clock",
    "throttle": "wall clock: at most one tick per quarter period; the newest of a burst is used "
    "by the next tick",
    "restart": "survives a bridge restart: token back, answers the new bridge with its "
    "measurements (both time modes)",
    "shutdown": "on SIGTERM: final status, token removed, exit status 0, all within the limit "
    "(1 s)",
}
LOCKSTEP_ONLY = (
    "lockstep-answer",
    "congestion",
    "law-distance",
    "law-area",
    "own-frame",
    "malformed",
    "out-of-range",
    "status",
)
WALL_ONLY = ("wall-clock", "wall-stamps", "throttle")
MALFORMED = (
    "garbage",
    "truncated",
    "wrong version",
    "unknown field",
    "empty",
    "no neighbours",
    "not an object",
)
# (what, which field it spoils): each keeps the agent's neighbours, so only the number is wrong
OUT_OF_RANGE = (
    ("a coordinate beyond 1e9", "rel"),
    ("NaN in rel", "rel"),
    ("Infinity in rel", "rel"),
    ("Infinity as t", "t"),
    ("a negative t", "t"),
    ("seq beyond 2^53", "seq"),
    ("1e400 as seq", "seq"),
    # true is 1 as a number, lower than the held seq: it could pass only once that is stale
    ("true as seq", "seq, held stale"),
)
SHUTDOWN_LIMIT = 1.0  # s, docs/protocol.md

WALL_SETTLE = 0.5  # s the wall-clock agent gets before its first measurement
# Wall clock: the scripted bridge has been running a while when the agent joins, so a
# measurement's plant time is far from the agent's own clock (which `t` must be).
WALL_T0 = 100.0  # s of plant time at the first wall-clock measurement
WALL_SEQ0 = 100  # its seq: lower seqs are free for the newest check's stale probe
FIRST_T_LIMIT = 0.5  # s: the first wall Cmd's t (s since its first measurement) at most
CLOCK_SLACK = 0.3  # s (+10 %) between its t and the kit's clock over the phase
# the ROS 2 face: a source timestamp may read the system clock a little before the kit's
# reading it sent the first measurement after (float rounding of ns, as zenoh-ros2-sdk's)
STAMP_SLACK = 0.001  # s
BURSTS, BURST_SIZE = 3, 6  # the throttle check: bursts of measurements a twentieth period apart


class AgentGone(ToolError):
    """The agent exited, or stopped answering: the phase's remaining checks cannot run."""


EXIT_POLL_S = 0.1  # how often a wait for an answer looks whether the agent has exited
MAX_MISSED = 3  # unanswered ticks in a row after which the agent counts as gone


@dataclass
class Check:
    name: str
    rule: str = ""
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    ran: bool = False
    skipped: Optional[str] = None

    def saw(self, problem: str) -> None:
        self.ran = True
        if len(self.problems) < 5:
            self.problems.append(problem)

    def ok(self, note: str = "") -> None:
        self.ran = True
        if note and note not in self.notes:
            self.notes.append(note)

    def skip(self, why: str) -> None:
        """Not applicable after all: forget what passed (a problem seen still fails)."""
        if not self.problems:
            self.ran, self.notes = False, []
            self.skipped = why

    @property
    def result(self) -> str:
        if self.problems:
            return "fail"
        if not self.ran:
            return "skip"
        return "pass"

    def detail(self) -> str:
        if self.problems:
            return "; ".join(self.problems)
        if not self.ran:
            return self.skipped or "not run"
        return "; ".join(self.notes)


@dataclass
class KitOptions:
    modes: tuple[str, ...] = ("lockstep", "wall")
    lockstep_timeout: float = 2.0
    start_timeout: float = 30.0
    seed: int = 0
    shutdown_limit: float = SHUTDOWN_LIMIT
    log_dir: Optional[Path] = None
    ros2: bool = False  # the ROS 2 face (tools/conformance/ros2_bridge.py, docs/ros2.md)
    laws: Optional[tuple[str, ...]] = None  # the laws the agent implements (None: the config's)


def law_area_rule(law: str) -> str:
    """`law-area`'s rule for the config's law: only the paper's law has a signed-area term."""
    if law == "hierarchical":
        return RULES["law-area"]
    if law == "distance_only":
        return (
            "command = reference law (distance_only: no area term) for measurements with an "
            f"area error, to {REL_TOL:g} relative"
        )
    return f"command = the config's law ({law}) for measurements with an area error, to {REL_TOL:g} relative"


def _fmt(u) -> str:
    return "None" if u is None else f"[{u[0]:.6g}, {u[1]:.6g}]"


class Kit:
    def __init__(self, config, agent: int, words: list[str], options: KitOptions):
        self.config = config
        self.formation = Formation(config)
        self.agent = agent
        self.words = words
        self.options = options
        self.reference = Reference(self.formation, agent)
        self.scripted = Measurements(self.reference, options.seed)
        # peer mode (docs/protocol.md#peer-mode): its own checks besides the common ones
        self.peer = config.exchange == "peer"
        rules = {**RULES, **PEER_RULES} if self.peer else RULES
        self.checks = {name: Check(name, rule) for name, rule in rules.items()}
        self.checks["law-area"].rule = law_area_rule(config.law)
        parents = self.reference.parents
        others = tuple(a for a in self.formation.ids if a != agent)
        # the kit speaks for every other agent, an id outside the formation, and (simulated
        # channel only: with nothing between, that is the agent's own key) the agent itself
        direct = config.peer_carriage == "direct"
        self.peer_setup = PeerSetup(
            direct,
            parents,
            (*others, max(self.formation.ids) + 1, *(() if direct else (agent,))),
        )
        self.run_id = f"conformance-{os.getpid()}"
        self.folder = Path(options.log_dir or tempfile.mkdtemp(prefix="swarm-conformance-"))
        self.folder.mkdir(parents=True, exist_ok=True)
        self.config_path = self.folder / "config.json"
        self.config_path.write_text(json.dumps(config.model_dump(mode="json"), indent=2) + "\n")
        # {zenoh_config}: the session config a run hands each agent; no credentials here
        self.zenoh_config_path = self.folder / "zenoh.json5"
        self.zenoh_config_path.write_text(json.dumps({"mode": "client"}) + "\n")
        self.logs: list[Path] = []
        self.rate = config.rate_hz
        self.k = 0  # the lockstep tick counter
        self.missed = 0  # unanswered ticks in a row
        self.gone: list[str] = []  # why a phase stopped early
        self.invalid: Optional[str] = None  # the last answer that was no valid Cmd (blamed)
        self._proc = None
        self._bridges: list[ScriptedBridge] = []
        self._wall_held = 0  # the highest seq the wall-clock phase sent

    # ---- the agent process --------------------------------------------------------------------

    def _start(self, endpoint: str, lockstep: bool) -> subprocess.Popen:
        args = fill(
            self.words,
            agent=self.agent,
            run=self.run_id,
            connect=endpoint,
            config=str(self.config_path),
            rate_hz=self.rate,
            lockstep=lockstep,
            zenoh_config=str(self.zenoh_config_path),
        )
        log = self.folder / f"agent-{self.agent}-{'lockstep' if lockstep else 'wall'}.log"
        self.logs.append(log)
        with open(log, "wb") as handle:
            return spawn(args, stdin=subprocess.DEVNULL, stdout=handle, stderr=subprocess.STDOUT)

    # ---- running ------------------------------------------------------------------------------

    def run(self) -> list[Check]:
        law, laws = self.config.law, self.options.laws
        if laws is not None and law not in laws:
            # an agent must refuse a config whose law it does not implement (docs/protocol.md)
            why = (
                f"skip: the config's law is {law}; the agent implements "
                f"{', '.join(laws)} (--laws): check it with a config of one of those"
            )
            for check in self.checks.values():
                check.skip(why)
            return list(self.checks.values())
        if self.peer:
            for name, why in NOT_IN_PEER.items():
                self.checks[name].skipped = why
            for name, rule in PEER_FORM.items():
                self.checks[name].rule = rule
        if "lockstep" in self.options.modes:
            self._phase(lockstep=True)
        else:
            for name in LOCKSTEP_ONLY:
                check = self.checks[name]
                check.skipped = (
                    check.skipped or "skip: checked in lockstep only; this run: --mode wall"
                )
            for name, why in PEER_LOCKSTEP_ONLY.items() if self.peer else ():
                self.checks[name].skipped = f"skip: {why}"
        if "wall" in self.options.modes:
            self._phase(lockstep=False)
            for name, why in PEER_LOCKSTEP_ONLY.items() if self.peer else ():
                if self.checks[name].ran:
                    self.checks[name].ok(why)
        else:
            for name in WALL_ONLY:
                self.checks[
                    name
                ].skipped = "skip: checked on the wall clock only; this run: --mode lockstep"
        if self.peer and not self.reference.parents:
            for name in ("peer-frame", "peer-stale", "peer-parents", "peer-newest"):
                self.checks[name].skip("skip: the leader has no parents")
        elif self.reference.kind == "leader":
            for name in ("own-frame", "stale"):
                self.checks[name].skip("skip: the leader commands zero whatever it measures")
            if self.options.ros2:
                self.checks["newest"].skip(
                    "skip: on the ROS 2 face a command names its measurement only by the law's "
                    "answer to it, and the leader commands zero whatever it measures"
                )
        if self.reference.kind != "triangle":
            self.checks["law-area"].skip(f"skip: a {self.reference.kind} agent has no area term")
        for check in self.checks.values():
            if not check.ran and check.skipped is None:
                check.saw(f"not run: {'; '.join(self.gone) or 'no step of the kit reached it'}")
        return list(self.checks.values())

    def _phase(self, lockstep: bool) -> None:
        endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
        bridge = self._bridge(endpoint, lockstep)
        self._bridges = [bridge]
        bridge.open()
        proc = self._proc = self._start(endpoint, lockstep)
        self.missed = 0
        mode = "lockstep" if lockstep else "wall clock"
        try:
            joined = bridge.wait_token(True, self.options.start_timeout)
            if joined is None:
                code = proc.poll()
                why = (
                    f"it exited with status {code}"
                    if code is not None
                    else f"no liveliness token within {self.options.start_timeout:g} s"
                )
                self.checks["handshake"].saw(f"never joined: {why} (log: {self.logs[-1]})")
                self.gone.append(f"{mode}: the agent never joined")
                return
            if joined.subscribed:
                self.checks["handshake"].ok(
                    (
                        "token after loc, heard or parents' peer"
                        if self.peer
                        else "token after sense"
                    )
                    + (" and clock" if lockstep else "")
                    + " subscriptions"
                )
            else:
                self.checks["handshake"].saw(
                    "liveliness token seen before its subscriptions were declared"
                )
            if lockstep and self.peer:
                self._latencies = []
                scenes = PeerScenes(self, bridge)
                scenes.run()
                self._answer_notes()
                bridge = scenes.restart()
            elif self.peer:
                bridge = PeerWall(self, bridge).run()
            elif lockstep:
                self._lockstep_checks(bridge, proc)
                bridge = self._restart(bridge, proc)
            else:
                self._wall_checks(bridge, proc)
                bridge = self._wall_restart(bridge, proc)
            self._shutdown(bridge, proc, lockstep)
        except AgentGone as error:
            self.gone.append(f"{mode}: {error}")
            self.checks["lockstep-answer" if lockstep else "wall-clock"].saw(str(error))
        finally:
            stop_all([proc], grace=0.5)
            for each in self._bridges:
                each.close()

    def _bridge(self, endpoint: str, lockstep: bool):
        peer = self.peer_setup if self.peer else None
        if self.options.ros2:
            from swarm.tools.conformance.ros2_bridge import Ros2ScriptedBridge

            return Ros2ScriptedBridge(
                self.run_id, self.agent, endpoint, lockstep, self.formation.ids, peer
            )
        return ScriptedBridge(self.run_id, self.agent, endpoint, lockstep, peer)

    # ---- lockstep -------------------------------------------------------------------------------

    def _state(self, bridge: ScriptedBridge, rel, angle: float = 0.0) -> None:
        """Ground truth consistent with `rel` in a frame turned by `angle` (self at (1, -0.5))."""
        x0, y0 = 1.0, -0.5
        flat = [x0, y0]
        for vector in rel.values():
            wx, wy = rotate(vector, angle)
            flat += [x0 + wx, y0 + wy]
        # the bytes a real bridge would publish (runtime.messages.StateEncoder)
        encoder = StateEncoder((self.agent, *rel))
        bridge.state(encoder.encode(self.k / self.rate, flat))

    def _exchange(
        self,
        bridge: ScriptedBridge,
        senses=(),
        state=None,
        jump: int = 1,
        blamed: bool = False,
        heard=(),
    ):
        """One lockstep tick: state (rel, angle) if given, the sense payloads (peer mode:
        the fix), the broadcasts `heard` as (sender, payload), then the tick.
        Returns the decoded answer, or None (the problem is noted under lockstep-answer).

        `blamed`: the tick follows a measurement the agent must drop; an answer that is no
        valid Cmd is then its acting on that measurement (a NaN or huge command), which
        the caller names (from `self.invalid`), not a fault of the answer itself."""
        self.invalid = None
        self.k += jump
        tick, t = self.k, self.k / self.rate
        for stray in bridge.drain_cmds():
            self._answer_problem(f"a Cmd between ticks ({stray.payload[:80]!r})")
        if state is not None:
            self._state(bridge, *state)
        for payload in senses:
            bridge.sense(payload)
        for sender, payload in heard:
            bridge.heard(sender, payload)
        sent = time.monotonic()
        bridge.tick(encode_tick(tick, t))
        deadline = sent + self.options.lockstep_timeout
        while True:
            item = self._next_cmd_while_alive(bridge, deadline)
            if item is None:
                self._answer_problem(
                    f"no answer to tick {tick} within {self.options.lockstep_timeout:g} s"
                )
                self.missed += 1
                if self._proc.poll() is not None:
                    raise AgentGone(
                        f"exited with status {self._proc.returncode} (log: {self.logs[-1]})"
                    )
                if self.missed >= MAX_MISSED:
                    raise AgentGone(f"stopped answering ({MAX_MISSED} ticks in a row)")
                return None
            try:
                cmd = decode_cmd(item.payload)
            except DecodeError as error:
                if blamed:
                    self.invalid = f"{error} in {item.payload[:100]!r}"
                    self.missed = 0
                    return None
                self._answer_problem(f"invalid Cmd to tick {tick}: {error}")
                continue
            if cmd.seq != tick:
                self._answer_problem(f"Cmd seq {cmd.seq} while tick {tick} was open")
                continue
            if abs(cmd.t - t) > 1e-9:
                self._answer_problem(f"Cmd t {cmd.t!r} for tick {tick} at t = {t!r}")
            if not item.blocks:
                self.checks["congestion"].saw(
                    f"the answer to tick {tick} was published with congestion control drop "
                    "(zenoh's default): a full queue would lose it and hold the tick"
                )
            self.missed = 0
            self._latencies.append(item.at - sent)
            return cmd

    def _next_cmd_while_alive(self, bridge: ScriptedBridge, deadline: float):
        """The next Cmd before `deadline`, or None; an agent that exits is noticed at once,
        not only when the deadline passes."""
        while True:
            left = deadline - time.monotonic()
            item = bridge.next_cmd(min(left, EXIT_POLL_S))
            if item is not None or left <= EXIT_POLL_S or self._proc.poll() is not None:
                return item

    def _answer_problem(self, text: str) -> None:
        self.checks["lockstep-answer"].saw(text)

    def _sense(self, seq: int, rel, v: int = 1) -> bytes:
        payload = encode_sense(seq, seq / self.rate, rel)
        return payload if v == 1 else payload.replace(b'"v":1', b'"v":%d' % v, 1)

    def _malformed(self, name: str, seq: int, rel) -> bytes:
        """A measurement that must be dropped, with a higher seq than the held one."""
        good = self._sense(seq, rel)
        return {
            "garbage": b"\x00\xffnot json",
            "truncated": good[: len(good) // 2],
            "wrong version": self._sense(seq, rel, v=2),
            "unknown field": good[:-1] + b',"extra":1}',
            "empty": b"",
            "no neighbours": encode_sense(seq, seq / self.rate, {}),
            "not an object": b"[1,2,3]",
        }[name]

    def _out_of_range(self, name: str, seq: int, t: float, rel) -> bytes:
        """A measurement with the agent's neighbours and one number out of range (written
        as Python's json writes NaN and Infinity), with a higher seq than the held one."""
        fields = {"v": 1, "seq": seq, "t": t, "rel": {str(k): list(v) for k, v in rel.items()}}
        first = next(iter(fields["rel"].values()), None)
        if name == "a coordinate beyond 1e9":
            first[0] = 2 * MAX_ABS
        elif name == "NaN in rel":
            first[1] = math.nan
        elif name == "Infinity in rel":
            first[0] = math.inf
        elif name == "Infinity as t":
            fields["t"] = math.inf
        elif name == "a negative t":
            fields["t"] = -1.0
        elif name == "seq beyond 2^53":
            fields["seq"] = MAX_COUNT + 2
        elif name == "true as seq":
            fields["seq"] = True
        text = json.dumps(fields, separators=(",", ":"))
        if name == "1e400 as seq":
            text = text.replace(f'"seq":{seq},', '"seq":1e400,', 1)
        return text.encode()

    def _expect_law(self, check: str, cmd, rel, seq: int, what: str) -> None:
        if cmd is None:
            self.checks[check].saw(f"{what}: no answer")
            return
        expected = self.reference.command(rel)
        if not self._used(cmd, seq):
            self.checks[check].saw(f"{what}: sense_seq {cmd.sense_seq}, expected {seq}")
        elif not close(cmd.u, expected):
            self.checks[check].saw(f"{what}: u = {_fmt(cmd.u)}, reference {_fmt(expected)}")
        else:
            self.checks[check].ok()

    def _used(self, cmd, seq: int) -> bool:
        """Whether `cmd` says it was computed from measurement `seq`. A Twist (the ROS 2
        face) says nothing of it: there the command itself, against the law of each
        measurement, is the only witness (the scripted measurements differ every time)."""
        return self.options.ros2 or cmd.sense_seq == seq

    def _fresh(self, bridge, check: str, what: str, jump: int = 1):
        """A tick with a fresh on-target-area measurement; checks its answer against the law."""
        rel = self.scripted.on_target_area()
        seq = self.k + jump
        cmd = self._exchange(bridge, [self._sense(seq, rel)], state=(rel, 0.0), jump=jump)
        self._expect_law(check, cmd, rel, seq, what)
        return rel, seq, cmd

    def _lockstep_checks(self, bridge: ScriptedBridge, proc) -> None:
        self._latencies: list[float] = []
        checks = self.checks
        # waiting: ticks before any measurement
        for _ in range(3):
            cmd = self._exchange(bridge)
            if cmd is not None:
                if cmd.u != (0.0, 0.0) or cmd.sense_seq is not None:
                    checks["waiting"].saw(
                        f"lockstep before any measurement: u = {_fmt(cmd.u)}, "
                        f"sense_seq {cmd.sense_seq}"
                    )
                else:
                    checks["waiting"].ok("lockstep: zero with sense_seq null")
        # the law, with the area on target, then with an area error
        for n in range(8):
            self._fresh(bridge, "law-distance", f"case {n}")
        if self.reference.kind == "triangle":
            for n in range(8):
                rel = self.scripted.off_target_area()
                seq = self.k + 1
                cmd = self._exchange(bridge, [self._sense(seq, rel)], state=(rel, 0.0))
                self._expect_law("law-area", cmd, rel, seq, f"area case {n}")
        # own frame: the same scene seen from a turned frame
        for n in range(6):
            rel, seq, straight = self._fresh(bridge, "law-distance", f"frame case {n}")
            angle = self.scripted.rng.uniform(0.5, 2 * math.pi - 0.5)
            turned = {nb: rotate(v, -angle) for nb, v in rel.items()}
            seq = self.k + 1
            cmd = self._exchange(bridge, [self._sense(seq, turned)], state=(turned, angle))
            if cmd is None or straight is None:
                continue
            expected = rotate(straight.u, -angle)
            if close(cmd.u, expected):
                checks["own-frame"].ok(f"6 frames turned by 0.5..{2 * math.pi - 0.5:.2f} rad")
            else:
                checks["own-frame"].saw(
                    f"frame turned by {angle:.3f} rad: u = {_fmt(cmd.u)}, "
                    f"expected {_fmt(expected)} (its unturned answer {_fmt(straight.u)} turned)"
                )
        # newest: two measurements before one tick, in both orders; then an older seq on its own
        self._fresh(bridge, "law-distance", "before newest")
        for order in ("in order", "overtaken"):
            older_rel, newer_rel = self.scripted.on_target_area(), self.scripted.on_target_area()
            seq = self.k + 1
            pair = [self._sense(seq, older_rel), self._sense(seq + 1, newer_rel)]
            cmd = self._exchange(
                bridge, pair if order == "in order" else pair[::-1], state=(newer_rel, 0.0), jump=2
            )
            self._expect_law(
                "newest",
                cmd,
                newer_rel,
                seq + 1,
                f"seq {seq} and {seq + 1} before a tick ({order})",
            )
        old_rel = self.scripted.on_target_area()
        cmd = self._exchange(bridge, [self._sense(seq, old_rel)])  # older than the held seq + 1
        self._expect_law("newest", cmd, newer_rel, seq + 1, f"an older seq {seq} after {seq + 1}")
        # stale: fresh, then ticks with no new measurement, in plant time
        rel, seq, _ = self._fresh(bridge, "law-distance", "before stale")
        stale_ticks = int(math.floor(self.config.stale_after * self.rate)) + 2
        fresh_ticks = max(1, int(math.floor(self.config.stale_after * self.rate)) - 1)
        cmd = self._exchange(bridge, jump=fresh_ticks)
        self._expect_law("stale", cmd, rel, seq, f"{fresh_ticks / self.rate:.3f} s old (fresh)")
        cmd = self._exchange(bridge, jump=stale_ticks - fresh_ticks)
        if cmd is not None:
            if cmd.u != (0.0, 0.0):
                checks["stale"].saw(
                    f"lockstep: measurement {stale_ticks / self.rate:.3f} s old "
                    f"(stale_after {self.config.stale_after:g} s): u = {_fmt(cmd.u)}, expected 0"
                )
            else:
                checks["stale"].ok("lockstep: zero once stale")
        # malformed measurements and ticks, each after a fresh measurement it must keep using
        bad_rel = self.scripted.on_target_area()
        for name in MALFORMED:
            if not self.reference.parents and name == "no neighbours":
                continue
            rel, seq, _ = self._fresh(bridge, "law-distance", f"before {name}")
            cmd = self._exchange(bridge, [self._malformed(name, seq + 10, bad_rel)])
            if proc.poll() is not None:
                checks["malformed"].saw(
                    f"exited with status {proc.returncode} after a {name} measurement"
                )
                raise AgentGone(f"exited after a {name} measurement")
            self._expect_law("malformed", cmd, rel, seq, f"after a {name} measurement")
        rel, seq, _ = self._fresh(bridge, "law-distance", "before malformed ticks")
        for payload in (b"garbage", b'{"v":2,"tick":1,"t":0.0}', b'{"v":1,"tick":"x"}'):
            bridge.tick(payload)
        cmd = self._exchange(bridge)
        if proc.poll() is not None:
            checks["malformed"].saw(f"exited with status {proc.returncode} after malformed ticks")
            raise AgentGone("exited after malformed ticks")
        self._expect_law("malformed", cmd, rel, seq, "after malformed ticks")
        self._out_of_range_checks(bridge, proc, bad_rel)
        # status: a second of ticks with fresh measurements
        since = time.monotonic()
        for _ in range(int(round(self.rate)) + 5):
            self._fresh(bridge, "law-distance", "status run")
        self._check_status(bridge, since, wait=1.5)
        self._answer_notes()

    def _answer_notes(self) -> None:
        checks = self.checks
        if self._latencies and not checks["lockstep-answer"].problems:
            ordered = sorted(self._latencies)
            checks["lockstep-answer"].ok(
                f"{len(ordered)} ticks, answer p50 {1e3 * ordered[len(ordered) // 2]:.2f} ms, "
                f"max {1e3 * ordered[-1]:.2f} ms"
            )
        if self._latencies:
            checks["congestion"].ok(f"{len(self._latencies)} answers, all with block")

    def _out_of_range_checks(self, bridge: ScriptedBridge, proc, bad_rel) -> None:
        check = self.checks["out-of-range"]
        stale_jump = int(math.floor(self.config.stale_after * self.rate)) + 2
        for name, spoils in OUT_OF_RANGE:
            if spoils == "rel" and not self.reference.parents:
                continue  # the leader's measurements have no number to spoil in rel
            rel, seq, _ = self._fresh(bridge, "law-distance", f"before {name}")
            payload = self._out_of_range(name, seq + 10, seq / self.rate, bad_rel)
            held_stale = spoils == "seq, held stale"
            jump = stale_jump if held_stale else 1
            cmd = self._exchange(bridge, [payload], jump=jump, blamed=True)
            if proc.poll() is not None:
                check.saw(f"exited with status {proc.returncode} after a measurement with {name}")
                raise AgentGone(f"exited after a measurement with {name}")
            what = f"after a measurement with {name}"
            if cmd is None and self.invalid is not None:
                check.saw(f"{what}: it acted on it and answered with no valid Cmd ({self.invalid})")
            elif held_stale:  # the held one is stale now: only which one it holds counts
                if cmd is not None and cmd.sense_seq != seq:
                    check.saw(f"{what}: sense_seq {cmd.sense_seq}, expected {seq}")
            else:
                self._expect_law("out-of-range", cmd, rel, seq, what)
            # An agent that took it may hold it (seq 2^53 + 2 would stop it taking any later
            # one): let it go stale, after which a lower seq is taken again (the protocol's
            # rule), so one mistake fails this check only.
            self._exchange(bridge, jump=stale_jump, blamed=True)
            if self.invalid is not None:
                check.saw(f"{what}: still held it {stale_jump} ticks later ({self.invalid})")
        if not check.problems:
            check.ok(f"each of {len(OUT_OF_RANGE)} kinds dropped, the held measurement kept")

    def _check_status(self, bridge: ScriptedBridge, since: float, wait: float) -> None:
        check = self.checks["status"]
        found = bridge.wait_status(lambda item: item.at >= since, timeout=wait)
        if found is None and self.options.ros2 and not bridge.statuses:
            check.skipped = "skip: the ROS 2 face has no status topic (none was published)"
            return
        if found is None:
            check.saw(
                f"no status within {wait:g} s of wall time after {int(round(self.rate)) + 5} ticks"
            )
            return
        try:
            status = decode_status(found.payload)
        except DecodeError as error:
            check.saw(f"invalid status: {error}")
            return
        if status.id != self.agent:
            check.saw(f"status id {status.id} on agent {self.agent}'s key")
            return
        check.ok(f"valid, id {status.id}")

    def replace_bridge(
        self, bridge: ScriptedBridge, lockstep: bool, clock: str = ""
    ) -> Optional[ScriptedBridge]:
        """The restart check's first half, for every mode and exchange: close the bridge's
        session, open a new one on the same endpoint, and wait for the agent's token to come
        back. The new bridge, or None (said under `restart`) if the agent exited or did not
        come back. `clock`: the findings' prefix ("wall clock: ")."""
        check = self.checks["restart"]
        endpoint = bridge.endpoint
        bridge.close()
        time.sleep(0.5)
        proc = self._proc
        if proc.poll() is not None:
            check.saw(f"{clock}exited with status {proc.returncode} when the bridge went away")
            return None
        fresh = self._bridge(endpoint, lockstep=lockstep)
        self._bridges.append(fresh)
        fresh.open()
        if fresh.wait_token(True, 15.0) is None:
            check.saw(f"{clock}its token did not come back within 15 s of the bridge's restart")
            return None
        return fresh

    def _restart(self, bridge: ScriptedBridge, proc) -> Optional[ScriptedBridge]:
        """Close the bridge's session, open a new one on the same endpoint; the agent must
        come back and answer the new bridge's ticks (from 1 again) with its measurements.
        Returns the new bridge, or None if the agent did not come back."""
        check = self.checks["restart"]
        fresh = self.replace_bridge(bridge, lockstep=True)
        if fresh is None:
            return None
        self.k = 0  # the new bridge's clock starts again
        seen = None
        for _ in range(5):  # the first measurement may beat its re-declared subscription
            rel = self.scripted.on_target_area()
            seq = self.k + 1
            cmd = self._exchange(fresh, [self._sense(seq, rel)], state=(rel, 0.0))
            if (
                cmd is not None
                and self._used(cmd, seq)
                and close(cmd.u, self.reference.command(rel))
            ):
                check.ok(f"rejoined; the law from the new bridge's tick {seq}")
                return fresh
            seen = f"tick {seq}: " + (
                "no answer" if cmd is None else f"u = {_fmt(cmd.u)}, sense_seq {cmd.sense_seq}"
            )
        check.saw(
            "rejoined, but no answer computed from the new bridge's measurements in 5 ticks "
            f"({seen})"
        )
        return fresh

    # ---- wall clock ------------------------------------------------------------------------------

    def _wall_send(self, bridge: ScriptedBridge, seq: int, rel, t=None) -> None:
        self._state(bridge, rel)
        self._sent_log.add(time.monotonic(), time.time_ns(), seq, rel)
        t = WALL_T0 + (seq - WALL_SEQ0) / self.rate if t is None else t
        bridge.sense(encode_sense(seq, t, rel))

    def _wall_cmds(self, items, check: Check) -> list:
        """What came back as (arrival, WallCmd); what is no command is named under `check`.
        The ROS 2 face reads each Twist's attachment (tools/conformance/ros2_wall.py)."""
        cmds = []
        for item in items:
            if item.twist is not None:
                cmd = ros2_wall.read(item.twist, item.at, self._sent_log)
                if cmd is None:
                    check.saw(f"wall clock: {ros2_wall.NO_ATTACHMENT}")
                    continue
            else:
                try:
                    json_cmd = decode_cmd(item.payload)
                except DecodeError as error:
                    check.saw(f"invalid Cmd: {error}")
                    continue
                cmd = WallCmd(json_cmd.seq, json_cmd.t, json_cmd.u, json_cmd.sense_seq)
            cmds.append((item.at, cmd))
        return cmds

    def _wall_checks(self, bridge: ScriptedBridge, proc) -> None:
        checks = self.checks
        period = 1.0 / self.rate
        self._sent_log = ros2_wall.SentLog(self.reference)
        time.sleep(WALL_SETTLE)
        early = bridge.drain_cmds()
        if early:
            checks["waiting"].saw(f"wall clock: {len(early)} Cmd(s) before its first measurement")
        else:
            checks["waiting"].ok(
                f"wall clock: nothing in {WALL_SETTLE:g} s before the first measurement"
            )
        sent: dict[int, dict] = {}  # seq -> rel, of every measurement it may use
        # the stream: 0.6 s of measurements at rate_hz
        start = time.monotonic()
        count = int(round(0.6 * self.rate))
        stream = range(WALL_SEQ0 + 1, WALL_SEQ0 + count + 1)
        for n, seq in enumerate(stream, 1):
            sent[seq] = self.scripted.on_target_area()
            self._wall_send(bridge, seq, sent[seq])
            time.sleep(max(0.0, start + n * period - time.monotonic()))
        # newest: a lower seq while the held one is fresh, then a pair overtaken on the way
        gap = min(2 * period, self.config.stale_after / 4)
        top = stream[-1] + 1
        sent[top] = self.scripted.on_target_area()
        self._wall_send(bridge, top, sent[top])
        time.sleep(gap)
        lower = WALL_SEQ0 // 2  # never sent otherwise: any command from it used it
        self._wall_send(bridge, lower, self.scripted.on_target_area())  # (a probe)
        time.sleep(gap)
        newer, overtaken = top + 2, top + 1
        sent[newer] = self.scripted.on_target_area()
        self._wall_send(bridge, newer, sent[newer])
        self._wall_send(bridge, overtaken, self.scripted.on_target_area())
        time.sleep(gap)
        # throttle: bursts of measurements a twentieth of a period apart
        seq, burst_ends = newer, []
        for _ in range(BURSTS):
            for _ in range(BURST_SIZE):
                seq += 1
                sent[seq] = self.scripted.on_target_area()
                self._wall_send(bridge, seq, sent[seq])
                time.sleep(period / 20)
            burst_ends.append(seq)
            time.sleep(3 * period)
        last_sent = time.monotonic()
        # stale: no more measurements; zero commands must follow within stale_after + slack
        stale_by = self.config.stale_after + max(3 * period, 0.2)
        time.sleep(stale_by + 0.3)
        cmds = self._wall_cmds(bridge.drain_cmds(), checks["wall-clock"])
        self._wall_law(cmds, sent, stream, last_sent, (lower, overtaken))
        self._wall_newest(cmds, top, lower, newer, overtaken)
        self._wall_stamps(cmds)
        self._wall_throttle(cmds, burst_ends[-1], period)
        self._wall_stale(cmds, last_sent, stale_by)
        self._wall_held = seq  # the highest seq the agent was sent

    def _wall_law(self, cmds, sent, stream, last_sent, probes) -> None:
        # probes: the seqs sent for `newest` that a conformant agent ignores
        check = self.checks["wall-clock"]
        answered = set()
        for at, cmd in cmds:
            if at > last_sent:
                continue
            if cmd.sense_seq is None and self.options.ros2:
                continue  # the law of no measurement sent gives it: not counted (ros2_wall.py)
            if cmd.sense_seq not in sent and cmd.sense_seq not in probes:
                check.saw(f"Cmd with sense_seq {cmd.sense_seq}, which was never sent")
                continue
            if cmd.sense_seq in sent and close(cmd.u, self.reference.command(sent[cmd.sense_seq])):
                answered.add(cmd.sense_seq)
        count = len(stream)
        matched = len(answered & set(stream))
        if matched < 0.5 * count:
            check.saw(
                f"commands matching the law for {matched} of {count} measurements "
                f"sent at {self.rate:g} Hz (at least half expected)"
            )
        else:
            check.ok(f"law from {matched} of {count} measurements at {self.rate:g} Hz")

    def _wall_newest(self, cmds, top: int, lower: int, newer: int, overtaken: int) -> None:
        check = self.checks["newest"]
        if self.options.ros2 and self.reference.kind == "leader":
            return  # skipped (run): its zero commands would name any measurement
        used = {cmd.sense_seq for _, cmd in cmds}
        if lower in used:
            check.saw(
                f"wall clock: a command computed from seq {lower}, sent after seq {top} while "
                "that was fresh (an older seq must be ignored)"
            )
        if overtaken in used:
            check.saw(
                f"wall clock: a command computed from seq {overtaken}, which arrived just after "
                f"seq {newer} (the measurement that arrived last is not the newest)"
            )
        # (Whether `newer` itself is used depends on the machine's load: the burst after it
        # may overtake it in a stalled agent, which rightly takes the newest. wall-clock
        # checks that measurements are used at all.)
        if not check.problems:
            check.ok("wall clock: an older seq and an overtaken one ignored")

    def _wall_stamps(self, cmds) -> None:
        """seq: the agent's tick count from 0, rising; t: its own clock since its first
        measurement (the plant time of the measurements starts at WALL_T0 on purpose).
        The ROS 2 face (ros2_wall.py): the attachment's sequence number from 0 or 1, its
        source timestamp since the kit sent the first measurement, one GID throughout."""
        check = self.checks["wall-stamps"]
        if not cmds:
            check.saw("wall clock: no command at all")
            return
        first_at, first = cmds[0]
        ros2 = self.options.ros2
        if ros2:  # the attachment's rules (ros2_wall.py)
            self._ros2_stamps(check, cmds)
        else:
            if first.seq != 0:
                check.saw(
                    f"wall clock: the first Cmd has seq {first.seq}; it counts commands from 0"
                )
            if not 0.0 <= first.t <= FIRST_T_LIMIT:
                check.saw(
                    f"wall clock: the first Cmd has t = {first.t:.6g}; t is s since its first "
                    f"measurement (its plant time was {WALL_T0:g} s: not that clock)"
                )
        for (_, before), (_, after) in zip(cmds, cmds[1:]):
            if after.seq <= before.seq:
                check.saw(f"wall clock: Cmd seq {after.seq} after {before.seq}: it must rise")
                break
            if after.t < before.t:
                check.saw(f"wall clock: Cmd t {after.t:.6g} after {before.t:.6g}: it ran back")
                break
        last_at, last = cmds[-1]
        ours, theirs = last_at - first_at, last.t - first.t
        if abs(theirs - ours) > CLOCK_SLACK + 0.1 * ours:
            check.saw(
                f"wall clock: its t advanced {theirs:.3f} s while {ours:.3f} s passed between "
                "its first and last commands"
            )
        if not check.problems:
            check.ok(
                f"wall clock: {len(cmds)} commands, seq {first.seq}..{last.seq}, t on its own clock"
                + (" (the attachments' sequence numbers and source timestamps)" if ros2 else "")
            )

    def _ros2_stamps(self, check: Check, cmds) -> None:
        """The attachment's own rules: a publisher's sequence number from 1 (rmw_zenoh;
        zenoh-ros2-sdk's from 0), its system clock at publication, its one GID."""
        first = cmds[0][1]
        if first.seq not in (0, 1):
            check.saw(
                f"wall clock: the first Twist's attachment has sequence number {first.seq}; "
                "a publisher counts its messages from 1 (rmw_zenoh; 0 is taken too)"
            )
        # after the first measurement went, before the Twist came back (one clock: the
        # kit's and the agent's machine is the same)
        wrong = [c for _, c in cmds if not -STAMP_SLACK <= c.t <= c.arrived + STAMP_SLACK]
        if wrong:
            check.saw(
                f"wall clock: a Twist's source timestamp is {wrong[0].t:.6g} s from when the "
                f"first measurement was sent, and it arrived at {wrong[0].arrived:.6g} s: it is "
                "the publisher's system clock at publication (ns since the UNIX epoch; the "
                f"measurements' plant time was {WALL_T0:g} s)"
            )
        if len({cmd.gid for _, cmd in cmds}) > 1:
            check.saw("wall clock: the Twists' attachments carry more than one GID (one publisher)")

    def _wall_throttle(self, cmds, final_burst_end: int, period: float) -> None:
        check = self.checks["throttle"]
        quarter = period / 4
        ros2 = self.options.ros2
        # A Cmd's t is when its tick began: two less than a quarter period apart are a tick
        # too many. A Twist's source timestamp is when it was published, after the law,
        # up to a quarter period late: it takes three within a quarter period to show one.
        span = 2 if ros2 else 1
        for (_, before), (_, after) in zip(cmds, cmds[span:]):
            # a clock that runs back is wall-stamps' to name
            if 0.0 <= after.t - before.t < quarter - 1e-6:
                apart = f"{1e3 * (after.t - before.t):.2f} ms apart"
                seen = (
                    f"three Twists, seq {before.seq}..{after.seq}, {apart} by their source "
                    "timestamps"
                    if ros2
                    else f"commands seq {before.seq} and {after.seq} {apart} on its clock (t)"
                )
                check.saw(
                    f"wall clock: {seen}; at most one tick per quarter period "
                    f"({1e3 * quarter:.1f} ms)"
                )
                break
        if final_burst_end not in {cmd.sense_seq for _, cmd in cmds}:
            check.saw(
                f"wall clock: no command computed from seq {final_burst_end}, the last of a "
                "burst (a measurement coming faster is used by the next tick)"
            )
        if not check.problems:
            check.ok(
                f"wall clock: no three Twists within {1e3 * quarter:.1f} ms by their source "
                "timestamps; bursts used"
                if ros2
                else f"wall clock: ticks {1e3 * quarter:.1f} ms apart at least; bursts used"
            )

    def _wall_stale(self, cmds, last_sent: float, stale_by: float) -> None:
        if self.reference.kind == "leader":
            return
        check = self.checks["stale"]
        late = [(at - last_sent, cmd) for at, cmd in cmds if at > last_sent]
        moving_late = [(dt, cmd) for dt, cmd in late if dt > stale_by and cmd.u != (0.0, 0.0)]
        zeros = [dt for dt, cmd in late if cmd.u == (0.0, 0.0)]
        if moving_late:
            dt, cmd = moving_late[0]
            check.saw(
                f"wall clock: u = {_fmt(cmd.u)} {dt:.3f} s after the last measurement "
                f"(stale_after {self.config.stale_after:g} s)"
            )
        elif not zeros:
            check.saw(
                f"wall clock: no zero command within {stale_by + 0.3:.2f} s of the last measurement"
            )
        else:
            check.ok(f"wall clock: zero {zeros[0]:.3f} s after the last measurement")

    def _wall_restart(self, bridge: ScriptedBridge, proc) -> Optional[ScriptedBridge]:
        """The wall clock's bridge restart: a new bridge counts from seq 1 again, far below
        the held measurement's, which has gone stale by then; the agent must take them."""
        check = self.checks["restart"]
        fresh = self.replace_bridge(bridge, lockstep=False, clock="wall clock: ")
        if fresh is None:
            return None
        period = 1.0 / self.rate
        sent: dict[int, dict] = {}
        self._sent_log = ros2_wall.SentLog(self.reference)
        start = time.monotonic()
        for seq in range(1, 11):  # the first may beat its re-declared subscription
            sent[seq] = self.scripted.on_target_area()
            self._wall_send(fresh, seq, sent[seq], t=seq * period)
            time.sleep(max(0.0, start + seq * period - time.monotonic()))
        deadline = time.monotonic() + 1.0
        unnamed = Check("")  # wall-clock names invalid commands
        while True:
            item = fresh.next_cmd(deadline - time.monotonic())
            if item is None:
                break
            for _, cmd in self._wall_cmds([item], unnamed):
                if cmd.sense_seq in sent and close(
                    cmd.u, self.reference.command(sent[cmd.sense_seq])
                ):
                    check.ok(
                        f"wall clock: rejoined; the law from the new bridge's seq {cmd.sense_seq}"
                    )
                    return fresh
        check.saw(
            "wall clock: rejoined, but no command computed from the new bridge's measurements "
            f"(seq 1..10, after {self._wall_held} from the old one, stale by then) within 1 s"
        )
        return fresh

    # ---- shutdown -----------------------------------------------------------------------------

    def _shutdown(self, bridge: Optional[ScriptedBridge], proc, lockstep: bool) -> None:
        check = self.checks["shutdown"]
        mode = "lockstep" if lockstep else "wall clock"
        if proc.poll() is not None:
            check.saw(f"{mode}: had exited (status {proc.returncode}) before SIGTERM")
            return
        sent = time.monotonic()
        signal_group(proc, signal.SIGTERM)
        limit = self.options.shutdown_limit
        observe = limit + 2.0  # wait longer anyway, to say how late it was
        try:
            code = proc.wait(timeout=observe)
        except subprocess.TimeoutExpired:
            check.saw(f"{mode}: still running {observe:g} s after SIGTERM")
            signal_group(proc, signal.SIGKILL)
            return
        took = time.monotonic() - sent
        if took > limit:
            check.saw(f"{mode}: exited {took:.2f} s after SIGTERM (limit {limit:g} s)")
        if code != 0:
            check.saw(f"{mode}: exit status {code} after SIGTERM")
        if bridge is None:
            check.ok(f"{mode}: exited in {took:.2f} s")
            return
        gone = bridge.wait_token(False, 2.0, after=sent)
        if gone is None:
            check.saw(f"{mode}: its liveliness token was still there after it exited")
        final = bridge.wait_status(
            lambda item: item.at >= sent and b'"final":true' in item.payload.replace(b" ", b""),
            timeout=1.0,
        )
        if final is None and not (self.options.ros2 and not bridge.statuses):
            check.saw(f'{mode}: no final status ("final": true) after SIGTERM')
        if not check.problems:
            check.ok(f"exited in {took:.2f} s")
