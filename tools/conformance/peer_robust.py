"""The kit's malformed, out-of-range and restart checks in peer mode, lockstep
(docs/protocol.md#checking-peer-mode), run by `PeerScenes` (peer_checks.py).

Each bad message comes in a tick that is otherwise a whole fresh scene: the fix and
every parent's broadcast. The bad one goes first, with the seq of the good one it
spoils (a parent's broadcast) or a higher one (a fix), and a position far from the
scene's. An agent that drops it answers the scene's law; one that took it answers
another law, another `sense_seq`, zero, or no valid Cmd at all. After each, one tick
`stale_after` later lets whatever it held go stale, so that one mistake fails one check.
"""

from __future__ import annotations

import json
import math

from swarm.runtime.messages import MAX_ABS, MAX_COUNT
from swarm.runtime.peer_messages import encode_loc, encode_peer
from swarm.tools.conformance.reference import close

# kinds of malformed message, for a fix (`loc`) and for a parent's broadcast (`peer`)
MALFORMED = (
    "garbage",
    "truncated",
    "wrong version",
    "unknown field",
    "empty",
    "not an object",
    "a field missing",
)
# (what, the field it spoils); every one keeps the message's other fields right
LOC_OUT_OF_RANGE = (
    ("a coordinate beyond 1e9", "p"),
    ("NaN in p", "p"),
    ("Infinity as heading", "heading"),
    ("a heading beyond 1e9", "heading"),
    ("Infinity as t", "t"),
    ("a negative t", "t"),
    ("seq beyond 2^53", "seq"),
    ("1e400 as seq", "seq"),
)
PEER_OUT_OF_RANGE = (
    ("a coordinate beyond 1e9", "p"),
    ("NaN in p", "p"),
    ("Infinity in p", "p"),
    ("Infinity as t", "t"),
    ("a negative t", "t"),
    ("seq beyond 2^53", "seq"),
    ("1e400 as seq", "seq"),
    # ids that are not canonical: Python's == makes 1.0 and true equal to parent 1
    ("its parent's id as a float", "id"),
    ("its parent's id as a string", "id"),
    ("true as id (parent 1)", "id"),
)
# ids no agent has, from a sender that is not its parent: it must live and ignore them
FOREIGN_IDS = ("0", "-1", str(MAX_COUNT + 2), "1e400", "null")
RESTART_TICKS = 5  # ticks of the new bridge within which the law must come back


def _text(fields: dict, raw: dict = ()) -> bytes:
    """`fields` as JSON (NaN and Infinity as Python's json writes them); `raw`: field ->
    literal text put in place of its value (a number json cannot write, such as 1e400)."""
    text = json.dumps(fields, separators=(",", ":"))
    for name, literal in dict(raw).items():
        value = json.dumps(fields[name], separators=(",", ":"))
        text = text.replace(f'"{name}":{value}', f'"{name}":{literal}', 1)
    return text.encode()


def malformed(name: str, good: bytes, fields: dict) -> bytes:
    """`good` spoilt as `name` (`fields`: its decoded form, with a far position)."""
    missing = dict(fields)
    missing.pop("heading" if "heading" in fields else "p")
    return {
        "garbage": b"\x00\xffnot json",
        "truncated": good[: len(good) // 2],
        "wrong version": _text({**fields, "v": 2}),
        "unknown field": _text({**fields, "extra": 1}),
        "empty": b"",
        "not an object": b"[1,2,3]",
        "a field missing": _text(missing),
    }[name]


def out_of_range(name: str, fields: dict) -> bytes:
    fields = {**fields, "p": list(fields["p"])}
    raw = {}
    if name == "a coordinate beyond 1e9":
        fields["p"][0] = 2 * MAX_ABS
    elif name == "NaN in p":
        fields["p"][1] = math.nan
    elif name == "Infinity in p":
        fields["p"][0] = math.inf
    elif name == "Infinity as heading":
        fields["heading"] = math.inf
    elif name == "a heading beyond 1e9":
        fields["heading"] = 2 * MAX_ABS
    elif name == "Infinity as t":
        fields["t"] = math.inf
    elif name == "a negative t":
        fields["t"] = -1.0
    elif name == "seq beyond 2^53":
        fields["seq"] = MAX_COUNT + 2
    elif name == "1e400 as seq":
        raw["seq"] = "1e400"
    elif name == "its parent's id as a float":
        fields["id"] = float(fields["id"])
    elif name == "its parent's id as a string":
        fields["id"] = str(fields["id"])
    elif name == "true as id (parent 1)":
        fields["id"] = True
    return _text(fields, raw)


class PeerRobust:
    """The three checks, on the scenes (and the bridge) of one `PeerScenes`."""

    def __init__(self, scenes):
        self.scenes, self.kit = scenes, scenes.kit
        self.parents = scenes.parents
        self.stale_jump = int(math.floor(self.kit.config.stale_after * self.kit.rate)) + 2

    def run(self) -> None:
        self._malformed()
        self._out_of_range()
        if self.parents:
            self._parent_restart()

    # ---- the bad messages ---------------------------------------------------------------------

    def _bad_fix(self, k: int) -> dict:
        """A fix for tick `k`, five seqs ahead (so that taking it shows in `sense_seq`),
        far from the scene's."""
        x, y = self.scenes.point()
        heading = self.scenes.rng.uniform(0.5, 2 * math.pi - 0.5)
        return {"v": 1, "seq": k + 5, "t": k / self.kit.rate, "p": [x, y], "heading": heading}

    def _bad_peer(self, k: int, parent: int) -> dict:
        """A broadcast of `parent` with the seq of its good one (`k - 1`), far from it."""
        x, y = self.scenes.point()
        return {"v": 1, "id": parent, "seq": k - 1, "t": (k - 1) / self.kit.rate, "p": [x, y]}

    def _one(self, check: str, what: str, first, blamed: bool = False, rel_jump: int = 1):
        """A fresh scene with `first` slipped in before it; expects the scene's law."""
        scenes, kit = self.scenes, self.kit
        rel = kit.scripted.on_target_area()
        k = kit.k + rel_jump
        bad = first(k)
        cmd = scenes.tick(rel, jump=rel_jump, first=bad, blamed=blamed)
        if kit._proc.poll() is not None:
            kit.checks[check].saw(f"exited with status {kit._proc.returncode} after {what}")
            # (checks.py imports this module: its error class is fetched when needed)
            from swarm.tools.conformance.checks import AgentGone

            raise AgentGone(f"exited after {what}")
        if any(key == "loc" for key, _ in bad):  # what it broadcasts of a fix it took
            scenes.excused.update((k, k + self.stale_jump))
        if cmd is None and kit.invalid is not None:
            kit.checks[check].saw(f"{what}: it acted on it, no valid Cmd ({kit.invalid})")
        else:
            scenes.expect(check, cmd, rel, what)
        # whatever it held goes stale: the next scene is taken afresh
        scenes.tick(fix=False, jump=self.stale_jump, blamed=True)
        if kit.invalid is not None:
            kit.checks[check].saw(f"{what}: still held it {self.stale_jump} ticks later")

    def _malformed(self) -> None:
        check = self.kit.checks["malformed"]
        parents = self.parents
        for n, name in enumerate(MALFORMED):

            def bad_fix(k, name=name):
                fields = self._bad_fix(k)
                good = encode_loc(fields["seq"], fields["t"], *fields["p"], fields["heading"])
                return [("loc", malformed(name, good, fields))]

            self._one("malformed", f"after a {name} fix", bad_fix)
            if not parents:
                continue
            parent = parents[n % len(parents)]

            def bad_peer(k, name=name, parent=parent):
                fields = self._bad_peer(k, parent)
                good = encode_peer(parent, fields["seq"], fields["t"], *fields["p"])
                return [(parent, malformed(name, good, fields))]

            self._one("malformed", f"after parent {parent}'s {name} broadcast", bad_peer)
        # malformed ticks (the same rule as sensed mode's): the next tick has the held scene
        scenes = self.scenes
        rel = self.kit.scripted.on_target_area()
        self.scenes.expect("law-distance", scenes.tick(rel), rel, "before malformed ticks")
        for payload in (b"garbage", b'{"v":2,"tick":1,"t":0.0}', b'{"v":1,"tick":"x"}'):
            self.scenes.bridge.tick(payload)
        cmd = scenes.tick(fix=False)
        scenes.expect("malformed", cmd, rel if parents else {}, "after malformed ticks")
        if not check.problems:
            check.ok(
                f"{len(MALFORMED)} kinds of malformed fix"
                + (" and broadcast" if parents else "")
                + ", and malformed ticks: dropped, the held scene kept"
            )

    def _out_of_range(self) -> None:
        check = self.kit.checks["out-of-range"]
        for name, _ in LOC_OUT_OF_RANGE:

            def bad_fix(k, name=name):
                return [("loc", out_of_range(name, self._bad_fix(k)))]

            self._one("out-of-range", f"after a fix with {name}", bad_fix, blamed=True)
        kinds = len(LOC_OUT_OF_RANGE)
        if self.parents:
            for n, (name, _) in enumerate(PEER_OUT_OF_RANGE):
                if name.startswith("true as id") and 1 not in self.parents:
                    continue
                parent = 1 if name.startswith("true as id") else self.parents[n % len(self.parents)]

                def bad_peer(k, name=name, parent=parent):
                    return [(parent, out_of_range(name, self._bad_peer(k, parent)))]

                what = f"after parent {parent}'s broadcast with {name}"
                self._one("out-of-range", what, bad_peer, blamed=True)
                kinds += 1
            self._true_seq()
            self._foreign_ids()
        if not check.problems:
            check.ok(f"{kinds} kinds dropped, the held scene kept; ids no agent has ignored")

    def _true_seq(self) -> None:
        """`true` is 1 as a number, below any held seq: it could pass only once the held
        broadcast is stale, so it comes alone after this parent's silence: zero."""
        scenes, kit = self.scenes, self.kit
        parent = self.parents[0]
        rel = kit.scripted.on_target_area()
        others = {p: v for p, v in rel.items() if p != parent}

        def first(k):
            x, y = scenes.point()
            fields = {"v": 1, "id": parent, "seq": True, "t": (k - 1) / kit.rate, "p": [x, y]}
            return [(parent, _text(fields))]

        k = kit.k + self.stale_jump
        cmd = scenes.tick(others, jump=self.stale_jump, first=first(k), blamed=True)
        what = f"parent {parent}'s held broadcast stale, then one with true as seq"
        if cmd is None and kit.invalid is not None:
            kit.checks["out-of-range"].saw(f"{what}: no valid Cmd ({kit.invalid})")
        else:
            scenes.expect_zero("out-of-range", cmd, what)
        scenes.tick(fix=False, jump=self.stale_jump, blamed=True)

    def _foreign_ids(self) -> None:
        """Broadcasts whose id no agent has (and garbage) on a non-parent's key."""
        outsider = max(self.kit.formation.ids) + 1

        def first(k):
            x, y = self.scenes.point()
            out = [(outsider, b"\x00\xff")]
            for literal in FOREIGN_IDS:
                text = f'{{"v":1,"id":{literal},"seq":{k - 1},"t":0.0,"p":[{x!r},NaN]}}'
                out.append((outsider, text.encode()))
            return out

        self._one("out-of-range", f"after ids {', '.join(FOREIGN_IDS)}", first, blamed=True)

    # ---- restarts -------------------------------------------------------------------------------

    def _parent_restart(self) -> None:
        """A parent that restarted counts its seq from 0 again: once its held broadcast is
        stale, the lower seqs are taken (rule 2)."""
        scenes, kit = self.scenes, self.kit
        check = kit.checks["restart"]
        parent = self.parents[-1]
        rel = kit.scripted.on_target_area()
        scenes.expect("law-distance", scenes.tick(rel), rel, "before a parent's restart")
        rel = kit.scripted.on_target_area()
        silent = {p: v for p, v in rel.items() if p != parent}
        scenes.tick(silent, jump=self.stale_jump)  # it is away: peer-stale's zero, not judged
        for seq in range(2):
            rel = kit.scripted.on_target_area()
            cmd = scenes.tick(rel, seqs={parent: seq})
            scenes.expect("restart", cmd, rel, f"parent {parent} back with seq {seq}")
        if not check.problems:
            check.ok(f"parent {parent} back from seq 0 after its broadcast went stale: taken")

    def bridge_restart(self):
        """Close the bridge's session, open a new one on the same endpoint: the new bridge
        counts ticks (and so its agents' seqs) from 1 again. Returns the new bridge, or
        None if the agent did not come back."""
        scenes, kit = self.scenes, self.kit
        check = kit.checks["restart"]
        fresh = kit.replace_bridge(scenes.bridge, lockstep=True)
        if fresh is None:
            return None
        scenes.bridge = fresh
        kit.k = 0
        seen = None
        for _ in range(RESTART_TICKS):  # the first may beat its re-declared subscriptions
            rel = kit.scripted.on_target_area() if self.parents else None
            cmd = scenes.tick(rel)
            law = kit.reference.command(rel or {})
            if cmd is not None and cmd.sense_seq == kit.k and close(cmd.u, law):
                check.ok(f"rejoined the new bridge; the law from its tick {kit.k}")
                return fresh
            seen = f"tick {kit.k}: " + (
                "no answer" if cmd is None else f"u = {list(cmd.u)}, sense_seq {cmd.sense_seq}"
            )
        check.saw(
            f"rejoined, but no answer from the new bridge's fixes and broadcasts in "
            f"{RESTART_TICKS} ticks ({seen})"
        )
        return fresh
