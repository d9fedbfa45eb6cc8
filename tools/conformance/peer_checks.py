"""The kit's peer-mode checks (docs/protocol.md#peer-mode) in lockstep (the wall
clock's are in peer_wall.py, malformed, out-of-range and restart in peer_robust.py).

In peer mode the kit scripts a scene instead of a measurement: the agent's own fix on
`loc` (its position `P0` and heading `h`) and each parent's broadcast, at
`P0 + R(h) rel`, on `heard` (or the parent's own `peer` key with `peer_carriage:
direct`). A conformant agent turns that back into `rel` in its own frame and applies the
law to it, so the reference law (`reference.py`) judges every answer as in sensed mode.
Its own broadcasts, on its `peer` key, are collected and judged at the end.

Lockstep: a broadcast of tick `s` answers that tick, so the kit's parents' broadcasts for
tick `k` carry `seq <= k - 1`, and their `t` is the plant time of their tick. Every check
but `peer-frame` uses heading 0 (the world's frame), and every check but its own uses
fresh, newest broadcasts of the parents only, so one mistake fails one check.
"""

from __future__ import annotations

import json
import math
import time

from swarm.runtime.messages import DecodeError
from swarm.runtime.peer_messages import decode_peer, encode_loc, encode_peer
from swarm.tools.conformance.peer_robust import PeerRobust
from swarm.tools.conformance.reference import close, rotate

PEER_RULES = {
    "peer-publish": "peer mode: publishes itself every tick once it holds a fix (its rate): "
    "one broadcast, seq = its tick, id = its own, t and p = its fix's (both time modes)",
    "peer-frame": "peer mode: builds its parents' relative positions from their broadcasts in "
    "its own estimated frame: R(-heading) (p_parent - p_self)",
    "peer-stale": "peer mode: judges each parent's broadcast (and its own fix) stale on its "
    "own: zero while any is older than stale_after, the law while all are fresh (both time "
    "modes)",
    "peer-parents": "peer mode: ignores broadcasts of agents that are not its parents",
    "peer-newest": "peer mode: keeps each parent's broadcast with the highest seq; an older "
    "one is ignored (both time modes)",
}
# the sensed rules whose peer-mode form is another (docs/protocol.md#checking-peer-mode)
PEER_FORM = {
    "malformed": "peer mode: survives malformed fixes, parents' broadcasts and ticks, keeps the "
    "held fix and broadcasts",
    "out-of-range": "peer mode: drops fixes and broadcasts with a number out of range or an id "
    'that is no JSON integer (1.0, "1", true), lives through ids no agent has, keeps the held ones',
    "restart": "peer mode: takes a restarted parent's seq from 0 once its held broadcast is "
    "stale, and survives a bridge restart (both time modes)",
}
# the sensed checks peer mode does not run, and why
NOT_IN_PEER = {
    "own-frame": "skip: sensed mode's; in peer mode peer-frame checks the frame",
    "newest": "skip: sensed mode's; in peer mode peer-newest checks the parents' broadcasts",
    "stale": "skip: sensed mode's; in peer mode peer-stale checks each neighbour and the fix",
}
BROADCAST_WAIT = 0.5  # s of wall time the kit waits for the last broadcasts at the end


class PeerScenes:
    """The lockstep peer phase of one `Kit` (checks.py): it drives `kit._exchange`."""

    def __init__(self, kit, bridge):
        self.kit, self.bridge = kit, bridge
        self.parents = kit.reference.parents
        self.rng = kit.scripted.rng
        self.scale = kit.config.d
        self.fix = None  # (seq, t, (x, y)) of the newest fix sent
        self.fixed_at = None  # the first tick at which the agent held a fix
        self.expected: dict[int, tuple] = {}  # tick -> the fix its broadcast must carry
        # ticks after a bad fix (peer_robust.py): an agent that took it broadcasts that, and
        # the check that names the mistake is malformed or out-of-range, not this one
        self.excused: set[int] = set()
        self.held_seq = {p: -1 for p in self.parents}  # the highest seq sent per parent

    # ---- one tick -------------------------------------------------------------------------------

    def tick(
        self,
        rel=None,
        heading=0.0,
        jump=1,
        fix=True,
        ages=None,
        order=None,
        first=(),
        seqs=None,
        blamed=False,
    ):
        """One lockstep tick. `rel` (agent frame): the parents' broadcasts put them there
        as seen from a new fix (`fix`) at heading `heading`; `ages` (parent -> ticks) makes
        a broadcast that old, `seqs` (parent -> seq) gives it another seq than `k - 1`,
        and a parent missing from `rel` sends nothing; `order`: more (sender, payload)
        broadcasts, sent after; `first`: (key, payload) sent before the others, a key
        "loc" for a fix, else a sender's; `blamed`: as `Kit._exchange`'s."""
        kit = self.kit
        k = kit.k + jump
        t = k / kit.rate
        senses = [payload for key, payload in first if key == "loc"]
        heard = [(key, payload) for key, payload in first if key != "loc"]
        if fix:
            x0, y0 = self.scale * self.rng.uniform(-4, 4), self.scale * self.rng.uniform(-4, 4)
            self.fix = (k, t, (x0, y0))
            senses.append(encode_loc(k, t, x0, y0, heading))
        x0, y0 = self.fix[2] if self.fix else (0.0, 0.0)
        if rel is not None:
            for parent in self.parents:
                if parent not in rel:
                    continue
                age = (ages or {}).get(parent, 1)
                seq = (seqs or {}).get(parent, k - 1)
                wx, wy = rotate(rel[parent], heading)
                sent_t = max(0.0, (k - age) / kit.rate)
                heard.append((parent, encode_peer(parent, seq, sent_t, x0 + wx, y0 + wy)))
                self.held_seq[parent] = seq
        if order is not None:
            heard += order
        if self.fix is not None:
            self.fixed_at = k if self.fixed_at is None else self.fixed_at
            self.expected[k] = self.fix
        state = self._state(rel) if rel is None or len(rel) == len(self.parents) else None
        return kit._exchange(
            self.bridge, senses, jump=jump, heard=heard, state=state, blamed=blamed
        )

    def _state(self, rel):
        """Ground truth consistent with the scene (heading aside), for agents that look."""
        if rel is None or self.fix is None:
            return None
        return rel, 0.0

    def point(self):
        """A world position far from the scene's, for broadcasts that must not be used."""
        x0, y0 = self.fix[2]
        angle = self.rng.uniform(0, 2 * math.pi)
        return x0 + 7 * self.scale * math.cos(angle), y0 + 7 * self.scale * math.sin(angle)

    def expect(self, check, cmd, rel, what):
        """The law of `rel` from the newest fix (sense_seq its seq)."""
        self.kit._expect_law(check, cmd, rel, self.fix[0], what)

    def expect_zero(self, check, cmd, what):
        if cmd is None:
            self.kit.checks[check].saw(f"{what}: no answer")
        elif cmd.u != (0.0, 0.0):
            self.kit.checks[check].saw(f"{what}: u = [{cmd.u[0]:.6g}, {cmd.u[1]:.6g}], expected 0")
        else:
            self.kit.checks[check].ok()

    # ---- the phase ------------------------------------------------------------------------------

    def run(self) -> None:
        kit, checks = self.kit, self.kit.checks
        scripted = kit.scripted
        for _ in range(3):  # waiting: no fix yet
            cmd = self.tick(fix=False)
            if cmd is not None and (cmd.u != (0.0, 0.0) or cmd.sense_seq is not None):
                checks["waiting"].saw(
                    f"peer mode, before any fix: u = {cmd.u}, sense_seq {cmd.sense_seq}"
                )
            elif cmd is not None:
                checks["waiting"].ok("peer mode: zero with sense_seq null before a fix")
        if self.parents:  # a fix, but no parent heard yet: zero (and it broadcasts)
            self.expect_zero("peer-stale", self.tick(), "a fix but no parent heard yet")
        for n in range(6):
            rel = scripted.on_target_area()
            self.expect("law-distance", self.tick(rel), rel, f"peer case {n}")
        if kit.reference.kind == "triangle":
            for n in range(6):
                rel = scripted.off_target_area()
                self.expect("law-area", self.tick(rel), rel, f"peer area case {n}")
        if self.parents:
            self._frame()
            self._newest()
            self._foreign()
            self._stale()
        self.robust = PeerRobust(self)
        self.robust.run()
        since = time.monotonic()
        for _ in range(int(round(kit.rate)) + 5):  # status: a second of ticks
            rel = scripted.on_target_area()
            self.expect("law-distance", self.tick(rel if self.parents else None), rel, "status run")
        kit._check_status(self.bridge, since, wait=1.5)
        self._publish()

    def _frame(self) -> None:
        for n in range(6):
            rel = self.kit.scripted.on_target_area()
            heading = self.rng.uniform(0.5, 2 * math.pi - 0.5)
            cmd = self.tick(rel, heading=heading)
            self.expect("peer-frame", cmd, rel, f"heading {heading:.3f} rad (case {n})")
        check = self.kit.checks["peer-frame"]
        if not check.problems:
            check.ok("6 headings 0.5..5.78 rad, fixes away from the origin")

    def _newest(self) -> None:
        scripted, kit = self.kit.scripted, self.kit
        for label in ("in order", "overtaken"):
            older, newer = scripted.on_target_area(), scripted.on_target_area()
            k = kit.k + 3  # seqs k - 2 and k - 1, both above the held k - 4
            x0 = self.scale * self.rng.uniform(-4, 4), self.scale * self.rng.uniform(-4, 4)
            pairs = []
            for parent in self.parents:
                for seq, rel in ((k - 2, older), (k - 1, newer)):
                    px, py = x0[0] + rel[parent][0], x0[1] + rel[parent][1]
                    pairs.append((seq, parent, encode_peer(parent, seq, seq / kit.rate, px, py)))
            if label == "overtaken":
                pairs.sort(key=lambda item: -item[0])
            self.fix = (k, k / kit.rate, x0)
            self.held_seq = {p: k - 1 for p in self.parents}
            cmd = self._scene_tick(x0, 3, [(p, payload) for _, p, payload in pairs], newer)
            self.expect("peer-newest", cmd, newer, f"seq {k - 2} and {k - 1} ({label})")
        # then only an older one of each parent: still the held (newest) broadcasts' law
        k = kit.k + 1
        stale_seq = k - 3
        old = scripted.on_target_area()
        heard = []
        for parent in self.parents:
            px, py = self.fix[2][0] + old[parent][0], self.fix[2][1] + old[parent][1]
            heard.append((parent, encode_peer(parent, stale_seq, stale_seq / kit.rate, px, py)))
        cmd = self.tick(fix=False, order=heard)
        self.expect("peer-newest", cmd, newer, f"an older seq {stale_seq} after {k - 2}")
        check = kit.checks["peer-newest"]
        if not check.problems:
            check.ok("the higher seq in either order; an older one afterwards ignored")

    def _scene_tick(self, x0, jump, heard, rel):
        kit = self.kit
        k = kit.k + jump
        self.expected[k] = self.fix
        loc = encode_loc(k, k / kit.rate, x0[0], x0[1], 0.0)
        return kit._exchange(self.bridge, [loc], jump=jump, heard=heard, state=(rel, 0.0))

    def _foreign(self) -> None:
        """Broadcasts of non-parents (another agent of the formation, itself, an id outside
        it) come first, with the same seq as the parents' that follow: only theirs count."""
        kit = self.kit
        formation = kit.formation
        others = [a for a in formation.ids if a != kit.agent and a not in self.parents]
        outsider = max(formation.ids) + 1
        senders = [*others, outsider] + ([] if kit.peer_setup.direct else [kit.agent])
        for _ in range(3):
            rel = kit.scripted.on_target_area()
            cmd_k = kit.k + 1
            x0 = self.scale * self.rng.uniform(-4, 4), self.scale * self.rng.uniform(-4, 4)
            self.fix = (cmd_k, cmd_k / kit.rate, x0)
            heard = []
            for sender in senders:
                px, py = self.point()
                heard.append(
                    (sender, encode_peer(sender, cmd_k - 1, (cmd_k - 1) / kit.rate, px, py))
                )
            for parent in self.parents:
                px, py = x0[0] + rel[parent][0], x0[1] + rel[parent][1]
                heard.append(
                    (parent, encode_peer(parent, cmd_k - 1, (cmd_k - 1) / kit.rate, px, py))
                )
            cmd = self._scene_tick(x0, 1, heard, rel)
            self.expect(
                "peer-parents", cmd, rel, f"broadcasts of {', '.join(map(str, senders))} first"
            )
        check = kit.checks["peer-parents"]
        if not check.problems:
            check.ok(f"broadcasts of {', '.join(map(str, senders))} ignored")

    def _stale(self) -> None:
        kit, checks = self.kit, self.kit.checks
        stale_ticks = int(math.floor(kit.config.stale_after * kit.rate)) + 2
        fresh_ticks = max(1, int(math.floor(kit.config.stale_after * kit.rate)) - 1)
        for parent in self.parents:
            # this parent's broadcast is older than stale_after, the others' and the fix fresh
            rel = kit.scripted.on_target_area()
            self.expect("law-distance", self.tick(rel), rel, "before peer-stale")
            rel = kit.scripted.on_target_area()
            cmd = self.tick(rel, ages={parent: stale_ticks})
            self.expect_zero(
                "peer-stale", cmd, f"parent {parent}'s broadcast stale, the rest fresh"
            )
            # and an old but fresh one: the law
            rel = kit.scripted.on_target_area()
            cmd = self.tick(rel, ages={parent: fresh_ticks})
            self.expect("peer-stale", cmd, rel, f"parent {parent}'s broadcast old but fresh")
        # its own fix stale while its parents' broadcasts stay fresh
        rel = kit.scripted.on_target_area()
        self.expect("law-distance", self.tick(rel), rel, "before a stale fix")
        fix_t = self.fix[1]
        cmd = None
        for _ in range(stale_ticks):
            rel = kit.scripted.on_target_area()
            cmd = self.tick(rel, fix=False)
        self.expect_zero(
            "peer-stale", cmd, f"its fix {kit.k / kit.rate - fix_t:.3f} s old, its parents fresh"
        )
        if not checks["peer-stale"].problems:
            checks["peer-stale"].ok(
                "zero for each parent stale on its own and for a stale fix; the law when fresh"
            )

    def restart(self):
        """The bridge's restart, after the broadcasts of this bridge are judged; returns
        the new bridge (or None)."""
        return self.robust.bridge_restart()

    def _publish(self) -> None:
        check, kit = self.kit.checks["peer-publish"], self.kit
        time.sleep(BROADCAST_WAIT)  # the last tick's broadcast may follow its answer
        seen: dict[int, list] = {}
        for item in self.bridge.drain_broadcasts():
            try:
                message = decode_peer(item.payload)
            except DecodeError as error:
                if _loose_seq(item.payload) not in self.excused:
                    check.saw(f"an invalid broadcast: {error}")
                continue
            if message.seq not in self.excused:
                seen.setdefault(message.seq, []).append(message)
        before = sorted(s for s in seen if self.fixed_at is None or s < self.fixed_at)
        if before:
            check.saw(f"broadcasts for ticks {before[:5]} before it held any fix")
        missing = [k for k in sorted(self.expected) if k not in seen and k not in self.excused]
        if missing:
            check.saw(
                f"no broadcast for {len(missing)} of {len(self.expected)} ticks with a fix "
                f"(ticks {missing[:5]}...)"
            )
        for k, (_, fix_t, (x, y)) in sorted(self.expected.items()):
            if k in self.excused:
                continue
            messages = seen.get(k, [])
            if len(messages) > 1:
                check.saw(f"{len(messages)} broadcasts for tick {k}")
                break
            if not messages:
                continue
            m = messages[0]
            if m.id != kit.agent:
                check.saw(f"tick {k}: broadcast id {m.id} on agent {kit.agent}'s key")
                break
            if abs(m.t - fix_t) > 1e-9 or not close(m.p, (x, y)):
                check.saw(
                    f"tick {k}: broadcast t = {m.t!r}, p = {list(m.p)}; its fix was t = "
                    f"{fix_t!r}, p = {[x, y]}"
                )
                break
        if not check.problems:
            check.ok(f"one broadcast for each of {len(self.expected)} ticks with a fix")


def _loose_seq(payload: bytes):
    """The `seq` of a broadcast that does not decode, if it has one."""
    try:
        return json.loads(payload).get("seq")
    except (ValueError, AttributeError):
        return None
