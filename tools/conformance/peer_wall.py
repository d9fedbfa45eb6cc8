"""The kit's peer-mode checks on the wall clock (docs/protocol.md#checking-peer-mode).

The kit sends scenes at the config's rate: each parent's broadcast at `P0 + rel`, then the
agent's fix at `P0` (heading 0), all stamped with one plant time, the kit's own clock
from `WALL_T0` on. An agent ticks on each new fix; its command, computed from the fix
`sense_seq` names and the broadcasts it holds, is judged against that scene's law. In
order:

- nothing before the first fix (`waiting`), though its parents' broadcasts come;
- 0.6 s of scenes (`wall-clock`: the law from at least half of them);
- a parent's lower seq while the held one is fresh, then a pair overtaken on the way,
  each followed by fixes alone at the same `P0` (`peer-newest`: never used);
- bursts of scenes a twentieth of a period apart (`throttle`);
- a parent falls silent while the fix and the other parents go on (`peer-stale`: zero),
  then it is back counting its seq from 0, as a restarted agent does (`restart`);
- everything stops (`peer-stale`: zero once the fix is stale);
- every command's broadcast (`peer-publish`: `seq` its Cmd's, `t` and `p` its fix's);
- the bridge restarts (`restart`: the law from the new bridge's scenes within 1 s).

`wall-stamps` and `throttle` read the commands as in sensed mode (`Kit._wall_stamps`,
`Kit._wall_throttle`). On the ROS 2 face (`--ros2`) a command is a Twist read as
tools/conformance/ros2_wall.py reads it: its attachment gives `seq` and `t`, and the fix
whose scene's law it equals is its `sense_seq`; a broadcast's tick is then matched to no
Twist, so `peer-publish` pairs each broadcast with its fix by time instead (`_publish_ros2`). `peer-frame` and `peer-parents` are lockstep's only
(`PEER_LOCKSTEP_ONLY`): neither the frame's arithmetic nor which senders count depends on
the clock, and lockstep checks them exactly.
"""

from __future__ import annotations

import time

from swarm.runtime import cdr
from swarm.runtime.messages import DecodeError, decode_cmd
from swarm.runtime.peer_messages import decode_peer, encode_loc, encode_peer
from swarm.tools.conformance import ros2_wall
from swarm.tools.conformance.reference import close

WALL_T0 = 100.0  # s of plant time at the phase's start (not the agent's clock, on purpose)
WALL_SEQ0 = 100  # the first fix's seq; lower ones are free for the stale probe
SETTLE = 0.5  # s before the first fix
STREAM = 0.6  # s of scenes at rate_hz
BURSTS, BURST_SIZE = 3, 6
PUBLISH_SHARE = 0.8  # commands with their broadcast at least (the wall clock publishes
# with congestion control drop: a loaded machine may lose one)
PEER_LOCKSTEP_ONLY = {
    "peer-frame": "lockstep only: the frame's arithmetic is the same on either clock",
    "peer-parents": "lockstep only: which senders count does not depend on the clock",
}


class PeerWall:
    def __init__(self, kit, bridge):
        self.kit, self.bridge = kit, bridge
        self.parents = kit.reference.parents
        self.rng = kit.scripted.rng
        self.scale = kit.config.d
        self.period = 1.0 / kit.rate
        self.origin = time.monotonic()
        self.last_t = 0.0
        self.fix_seq = WALL_SEQ0 - 1
        self.peer_seq = {p: WALL_SEQ0 for p in self.parents}
        # fix seq -> (P0, rel, t): what a command computed from that fix must follow
        self.scenes: dict[int, tuple] = {}
        self.ros2 = kit.options.ros2  # Twists, read by their law and attachment (ros2_wall.py)
        if self.ros2:
            kit._sent_log = ros2_wall.SentLog(kit.reference)

    # ---- sending ------------------------------------------------------------------------------

    def _t(self) -> float:
        """The plant time now: the kit's clock, so that ages in it are ages in wall time."""
        self.last_t = max(self.last_t + 1e-6, WALL_T0 + time.monotonic() - self.origin)
        return self.last_t

    def _p0(self):
        return self.scale * self.rng.uniform(-4, 4), self.scale * self.rng.uniform(-4, 4)

    def _broadcast(self, parent, seq, t, x, y, bridge=None) -> None:
        (bridge or self.bridge).heard(parent, encode_peer(parent, seq, t, x, y))

    def scene(self, rel=None, p0=None, silent=(), fix=True, bridge=None) -> int:
        """The parents' broadcasts (but `silent`'s) at `p0 + rel`, then the fix at `p0`."""
        bridge = bridge or self.bridge
        rel = self.kit.scripted.on_target_area() if rel is None else rel
        p0 = self._p0() if p0 is None else p0
        t = self._t()
        for parent in self.parents:
            if parent not in silent:
                self.peer_seq[parent] += 1
                x, y = p0[0] + rel[parent][0], p0[1] + rel[parent][1]
                self._broadcast(parent, self.peer_seq[parent], t, x, y, bridge)
        if fix:
            self.fix_seq += 1
            self.scenes[self.fix_seq] = (p0, rel, t)
            if self.ros2:  # the law of this scene names this fix
                self.kit._sent_log.add(time.monotonic(), time.time_ns(), self.fix_seq, rel)
            bridge.sense(encode_loc(self.fix_seq, t, p0[0], p0[1], 0.0))
        return self.fix_seq

    def _paced(self, seconds: float, **scene) -> list[int]:
        start, out = time.monotonic(), []
        for n in range(1, max(1, int(round(seconds * self.kit.rate))) + 1):
            out.append(self.scene(**scene))
            time.sleep(max(0.0, start + n * self.period - time.monotonic()))
        return out

    # ---- the phase ------------------------------------------------------------------------------

    def run(self):
        kit, checks = self.kit, self.kit.checks
        for parent in self.parents:  # a parent's broadcast before any fix: still nothing
            self._broadcast(parent, WALL_SEQ0, self._t(), *self._p0())
        time.sleep(SETTLE)
        early, said = self.bridge.drain_cmds(), self.bridge.drain_broadcasts()
        if early or said:
            checks["waiting"].saw(
                f"wall clock: {len(early)} Cmd(s) and {len(said)} broadcast(s) before its fix"
            )
        else:
            checks["waiting"].ok(f"wall clock: nothing in {SETTLE:g} s before the first fix")
        stream = self._paced(STREAM)
        probes = self._newest() if self.parents else []
        burst_end = self._bursts()
        silent_from = restarted_at = restart_from = None
        stale_by = kit.config.stale_after + max(3 * self.period, 0.2)
        if self.parents:
            quiet = self.parents[0]
            silent_from = time.monotonic()
            self._paced(stale_by + 0.2, silent=(quiet,))
            restart_from = self.fix_seq + 1
            self.peer_seq[quiet] = -1  # back from a restart: its seq counts from 0 again
            restarted_at = time.monotonic()
            self._paced(0.3)
        last_sent = time.monotonic()
        time.sleep(stale_by + 0.3)
        # at once: a broadcast goes out before its command, so these cover every command
        cmds, said = self._cmds(), self.bridge.drain_broadcasts()
        self._law(cmds, stream, last_sent)
        kit._wall_stamps(cmds)
        kit._wall_throttle(cmds, burst_end, self.period)
        self._publish(cmds, said)
        if self.parents:
            self._judge_newest(cmds, probes)
            self._judge_stale(cmds, silent_from, restarted_at, last_sent, stale_by)
            self._judge_restart(cmds, restart_from)
        return self._bridge_restart()

    def _cmds(self) -> list:
        if self.ros2:
            return self.kit._wall_cmds(self.bridge.drain_cmds(), self.kit.checks["wall-clock"])
        out = []
        for item in self.bridge.drain_cmds():
            try:
                out.append((item.at, decode_cmd(item.payload)))
            except DecodeError as error:
                self.kit.checks["wall-clock"].saw(f"invalid Cmd: {error}")
        return out

    def _one_cmd(self, item):
        """One command that came, as the checks read it, or None if it is none."""
        if self.ros2:
            read = self.kit._wall_cmds([item], type(self.kit.checks["wall-clock"])(""))
            return read[0][1] if read else None
        try:
            return decode_cmd(item.payload)
        except DecodeError:
            return None

    def _follows(self, cmd) -> bool:
        """Whether `cmd` is the law of the scene of the fix it names."""
        scene = self.scenes.get(cmd.sense_seq)
        return scene is not None and close(cmd.u, self.kit.reference.command(scene[1]))

    def _law(self, cmds, stream, last_sent) -> None:
        check = self.kit.checks["wall-clock"]
        for _, cmd in cmds:
            if cmd.sense_seq is not None and cmd.sense_seq not in self.scenes:
                check.saw(f"wall clock: Cmd with sense_seq {cmd.sense_seq}, never sent")
                return
        matched = len({cmd.sense_seq for _, cmd in cmds if self._follows(cmd)} & set(stream))
        if matched < 0.5 * len(stream):
            check.saw(
                f"wall clock: the law of {matched} of {len(stream)} scenes sent at "
                f"{self.kit.rate:g} Hz (at least half expected)"
            )
        else:
            check.ok(f"wall clock: the law of {matched} of {len(stream)} scenes")

    # ---- newest -------------------------------------------------------------------------------

    def _newest(self) -> list[tuple]:
        """Two probes of the first parent, each followed by fixes alone at the held scene's
        P0: (the probe's fix seqs, the rel it would give, what it was)."""
        gap = min(2 * self.period, self.kit.config.stale_after / 4)
        parent = self.parents[0]
        top_rel = self.kit.scripted.on_target_area()
        p0 = self._p0()
        self.scene(top_rel, p0)
        time.sleep(gap)
        probes = []
        # an older seq while the held one is fresh
        far = self._far(p0)
        self._broadcast(parent, WALL_SEQ0 // 2, self._t(), p0[0] + far[0], p0[1] + far[1])
        probes.append((self._fixes_at(p0, top_rel, gap), {**top_rel, parent: far}, "an older seq"))
        # a pair overtaken on the way: the higher seq arrives first
        moved = {**top_rel, parent: self.kit.scripted.on_target_area()[parent]}
        far = self._far(p0)
        t = self._t()
        seq = self.peer_seq[parent] = self.peer_seq[parent] + 2
        self._broadcast(parent, seq, t, p0[0] + moved[parent][0], p0[1] + moved[parent][1])
        self._broadcast(parent, seq - 1, t, p0[0] + far[0], p0[1] + far[1])
        probes.append((self._fixes_at(p0, moved, gap), {**moved, parent: far}, "overtaken"))
        return probes

    def _far(self, p0):
        x, y = self.scale * 7 * self.rng.uniform(0.7, 1.0), self.scale * 7 * self.rng.uniform(-1, 1)
        return (x, y)

    def _fixes_at(self, p0, rel, gap) -> list[int]:
        seqs = []
        for _ in range(2):
            seqs.append(self.scene(rel, p0, silent=self.parents))
            time.sleep(gap / 2)
        return seqs

    def _judge_newest(self, cmds, probes) -> None:
        check = self.kit.checks["peer-newest"]
        for seqs, wrong, what in probes:
            law = self.kit.reference.command(wrong)
            # (a Twist names no fix: its law alone says it used the broadcast to ignore)
            used = [
                cmd for _, cmd in cmds if (self.ros2 or cmd.sense_seq in seqs) and close(cmd.u, law)
            ]
            if used:
                check.saw(
                    f"wall clock: command seq {used[0].seq} computed from a parent's broadcast "
                    f"it must ignore ({what})"
                )
        if not check.problems:
            check.ok("wall clock: an older seq and an overtaken one ignored")

    # ---- throttle -----------------------------------------------------------------------------

    def _bursts(self) -> int:
        for _ in range(BURSTS):
            for _ in range(BURST_SIZE):
                end = self.scene()
                time.sleep(self.period / 20)
            time.sleep(3 * self.period)
        return end

    # ---- stale and a parent's restart -----------------------------------------------------------

    def _judge_stale(self, cmds, silent_from, restarted_at, last_sent, stale_by) -> None:
        check = self.kit.checks["peer-stale"]
        quiet = self.parents[0]
        for label, since, until in (
            (f"parent {quiet} silent, the fix and the others fresh", silent_from, restarted_at),
            ("no more fixes", last_sent, None),
        ):
            late = [
                (at - since, cmd)
                for at, cmd in cmds
                if at > since and (until is None or at < until)
            ]
            moving = [(dt, cmd) for dt, cmd in late if dt > stale_by and cmd.u != (0.0, 0.0)]
            zeros = [dt for dt, cmd in late if cmd.u == (0.0, 0.0)]
            if moving:
                dt, cmd = moving[0]
                check.saw(
                    f"wall clock, {label}: u = [{cmd.u[0]:.6g}, {cmd.u[1]:.6g}] {dt:.3f} s "
                    f"after (stale_after {self.kit.config.stale_after:g} s)"
                )
            elif not zeros:
                check.saw(f"wall clock, {label}: no zero command")
            else:
                check.ok(f"wall clock: zero {zeros[0]:.3f} s after {label.split(',')[0]}")

    def _judge_restart(self, cmds, restart_from) -> None:
        check = self.kit.checks["restart"]
        quiet = self.parents[0]
        back = [cmd for _, cmd in cmds if (cmd.sense_seq or -1) >= restart_from]
        if any(self._follows(cmd) for cmd in back):
            check.ok(f"wall clock: parent {quiet} back from seq 0 after a silence: taken")
        else:
            check.saw(
                f"wall clock: parent {quiet} back with seq 0.. after its broadcast went stale: "
                f"none of {len(back)} commands follows it"
            )

    # ---- its broadcasts -----------------------------------------------------------------------

    def _publish(self, cmds, said) -> None:
        if self.ros2:
            self._publish_ros2(cmds, said)
            return
        check, kit = self.kit.checks["peer-publish"], self.kit
        seen: dict[int, list] = {}
        for message in _decoded(said, check):
            seen.setdefault(message.seq, []).append(message)
        fixed = {cmd.seq: cmd.sense_seq for _, cmd in cmds if cmd.sense_seq is not None}
        # (one more than the commands drained: the tick whose command was still on its way)
        last = max((cmd.seq for _, cmd in cmds), default=-1)
        strays = sorted(s for s in set(seen) - set(fixed) if s <= last)
        if len(strays) > (1 - PUBLISH_SHARE) * max(1, len(seen)):
            check.saw(
                f"wall clock: broadcasts with seq {strays[:5]}, which is no Cmd's seq "
                "(its broadcast's seq is its tick, its Cmd's seq)"
            )
        had = 0
        for seq, fix_seq in sorted(fixed.items()):
            messages = seen.get(seq, [])
            if len(messages) > 1:
                check.saw(f"wall clock: {len(messages)} broadcasts for its tick {seq}")
                break
            if not messages:
                continue
            had += 1
            m, (p0, _, t) = messages[0], self.scenes[fix_seq]
            if m.id != kit.agent or m.t != t or not close(m.p, p0):
                check.saw(
                    f"wall clock, tick {seq}: broadcast id {m.id}, t = {m.t!r}, p = {list(m.p)}; "
                    f"its fix (seq {fix_seq}) had t = {t!r}, p = {list(p0)}"
                )
                break
        if had < PUBLISH_SHARE * len(fixed):
            check.saw(f"wall clock: a broadcast for {had} of its {len(fixed)} ticks with a fix")
        if not check.problems:
            check.ok(f"wall clock: a broadcast for {had} of its {len(fixed)} ticks with a fix")

    def _publish_ros2(self, cmds, said) -> None:
        """The ROS 2 face: a Twist says no tick, so each broadcast is paired with the fix it
        carries by its time (to the nanosecond of `builtin_interfaces/Time`): its `p` must be
        that fix's, its `id` its own, its seqs rise (one per tick), and there is a broadcast
        for at least PUBLISH_SHARE of its Twists (each tick with a fix publishes both)."""
        check, kit = self.kit.checks["peer-publish"], self.kit
        fixes = {cdr.time_of(t): (seq, p0) for seq, (p0, _, t) in self.scenes.items()}
        seqs, had = [], 0
        for m in _decoded(said, check):
            seqs.append(m.seq)
            fix = fixes.get(cdr.time_of(m.t))
            if m.id != kit.agent or fix is None or not close(m.p, fix[1]):
                what = "no fix sent" if fix is None else f"fix {fix[0]} at p = {list(fix[1])}"
                check.saw(
                    f"wall clock: broadcast seq {m.seq}, id {m.id}, t = {m.t!r}, p = "
                    f"{list(m.p)}; a fix of that time: {what}"
                )
                break
            had += 1
        repeated = [b for a, b in zip(seqs, seqs[1:]) if b <= a]
        if repeated:
            check.saw(f"wall clock: broadcast seq {repeated[0]} after a higher or equal one")
        if had < PUBLISH_SHARE * len(cmds):
            check.saw(f"wall clock: {had} broadcasts for its {len(cmds)} Twists")
        if not check.problems:
            check.ok(f"wall clock: {had} broadcasts, each its fix's, for its {len(cmds)} Twists")

    # ---- the bridge's restart -------------------------------------------------------------------

    def _bridge_restart(self):
        """A new bridge: its fixes count from seq 1 and its plant time from 0 again, far
        below the held ones (stale by then); the agent must take them."""
        kit, check = self.kit, self.kit.checks["restart"]
        fresh = kit.replace_bridge(self.bridge, lockstep=False, clock="wall clock: ")
        if fresh is None:
            return None
        self.bridge, self.origin, self.last_t = fresh, time.monotonic() + WALL_T0, 0.0
        self.fix_seq, self.peer_seq = 0, {p: -1 for p in self.parents}
        first = self.fix_seq + 1
        if self.ros2:  # the new bridge's fixes only
            kit._sent_log = ros2_wall.SentLog(kit.reference)
        self._paced(10 * self.period)  # the first may beat its re-declared subscriptions
        deadline = time.monotonic() + 1.0
        while True:
            item = fresh.next_cmd(deadline - time.monotonic())
            if item is None:
                break
            cmd = self._one_cmd(item)
            if cmd is None:
                continue  # wall-clock names invalid commands
            if (cmd.sense_seq or 0) >= first and self._follows(cmd):
                check.ok(f"wall clock: rejoined; the law from the new bridge's fix {cmd.sense_seq}")
                return fresh
        check.saw(
            "wall clock: rejoined, but no command from the new bridge's scenes (fixes from seq 1, "
            "plant time from 0) within 1 s"
        )
        return fresh


def _decoded(said, check):
    """The broadcasts of `said` that decode; each one that does not is a problem of `check`."""
    for item in said:
        try:
            message = decode_peer(item.payload)
        except DecodeError as error:
            check.saw(f"wall clock: an invalid broadcast: {error}")
            continue
        yield message
