"""The twin's delivery schedule, planned at the start for the links that allow it.

A link that sends one message every control tick and draws one fate per message from
its own stream (`formation.fault_streams`) has every message's delivery fixed before
the run starts: message m is sent at tick m's time, its fate is the stream's m-th draw,
and the no-overtaking rule (`reorder: false`) only ever holds a message back to the
latest delivery before it, a running maximum. `Plan` computes all of them at once,
numpy over (link, message), and sorts them by the plant step they fall due in, so that
a plant step takes its messages as one slice instead of scheduling them tick by tick
(`formation.twin._Links` did that for every message, most of the twin's time).

What the plan cannot know is a message that is not sent: a measurement beyond
`MAX_ABS` (a run that diverges) is not submitted and draws nothing, so the link's later
messages take earlier draws. Such a link leaves the plan at that message (`leave`):
what the plan scheduled before it is still delivered from the plan, the rest goes
through `_Links`' own calendar, which the link enters with the draw count and the
latest delivery the plan had reached. Links that an outage or a fault window can touch
never enter the plan.

The order is the calendar's: in a step, per link, by delivery time, then submission
order; a message sent in the step it falls due in is delivered by the first delivery
after its submission, as the calendar does (`part` ids: 2 * step for the messages sent
before the step, 2 * step + 1 for the ones sent in it).
"""

from __future__ import annotations

from typing import Iterator, Optional

import numpy as np

from swarm.formation.fault_streams import TIME_EPS

MAX_EVENTS = 8_000_000  # planned messages of one direction at most (17 bytes each, kept)
CHUNK_LINKS = 64  # links planned at a time


def due_step(now, deliver_at: np.ndarray, hz: float) -> np.ndarray:
    """The first step s >= now whose time s / plant_hz reaches deliver_at, within
    TIME_EPS: the step in which a delivery finds the message due."""
    step = np.ceil((deliver_at - TIME_EPS) * hz) - 1.0  # one below, by rounding
    for _ in range(3):
        step = np.where(deliver_at <= step / hz + TIME_EPS, step, step + 1.0)
    return np.maximum(step, now).astype(np.int64)


def in_delivery_order(link, due, order, seq, payload) -> Iterator[tuple]:
    """Messages due in one step, one per link at a time: per link (b * n + a) by delivery
    time, then order. Yields (link, seq, payload)."""
    by = np.lexsort((order, due, link))
    ordered = link[by]
    if ordered.size < 2 or (ordered[1:] != ordered[:-1]).all():  # one message per link
        yield ordered, seq[by], payload[by]
        return
    start = np.r_[True, ordered[1:] != ordered[:-1]]
    index = np.arange(ordered.size)
    rank = index - np.maximum.accumulate(np.where(start, index, 0))
    for r in range(int(rank.max()) + 1):
        pick = by[rank == r]
        yield link[pick], seq[pick], payload[pick]


class Plan:
    """Every message of the links in `planned` (B, n), from the fates of `links`
    (`formation.twin._Links`' arrays), sent at the control ticks `ticks`."""

    def __init__(self, links, planned: np.ndarray, ticks: tuple[list, list, list], width: int):
        send_steps, times, seqs = ticks
        B, n = planned.shape
        self.n, self.links = n, links
        self.count = B * n  # links in the batch, planned or not
        self.planned = planned.copy()
        self.times = np.array(times)
        self.seqs = np.array(seqs, dtype=np.int64)
        self.broken_at = np.full(B * n, np.iinfo(np.int64).max)  # the message a link left at
        self.any_broken = False
        lk = np.flatnonzero(planned)  # b * n + a
        M = self.times.size
        K = 2 if links.dup.reshape(B * n, M)[lk].any() else 1
        if lk.size * M * K > MAX_EVENTS:
            raise OverflowError("too many messages to plan")
        # a few links at a time, so that the scratch arrays stay small
        chunks = [
            self._chunk(links, lk[i : i + CHUNK_LINKS], send_steps, K)
            for i in range(0, lk.size, CHUNK_LINKS)
        ]
        columns = list(zip(*chunks))
        link, m, kind, deliver_at, part = (np.concatenate(column) for column in columns[:5])
        self.depth = max(columns[5])
        # a stable sort by part keeps each part's messages by link, then message
        # (numpy sorts 16-bit keys by radix, four times faster than wider ones)
        key = part.astype(np.uint16) if part.size and part.max() < 2**16 else part
        by = np.argsort(key, kind="stable")
        part, link = part[by], link[by]
        self.bounds = np.searchsorted(part, np.arange(int(part[-1]) + 2 if part.size else 1))
        self.bounds = self.bounds.tolist()
        same = (part[1:] == part[:-1]) & (link[1:] == link[:-1])
        self.multi = set(np.unique(part[1:][same]).tolist())  # parts with a link twice
        self.link, self.m, self.kind, self.deliver_at = link, m[by], kind[by], deliver_at[by]
        self.ring = np.zeros((self.depth * B * n, width))  # row: (m % depth) * B * n + link
        self.step, self.taken = -1, [False, False]

    def _chunk(self, links, lk, send_steps, K: int) -> tuple:
        """The messages of links `lk` (b * n + a): (link, m, kind, deliver_at, part) in
        link-major order (link, message, kind), and the ring depth they need."""
        M = self.times.size

        def per_link(array):  # (L, M): these links' rows
            return array.reshape(-1, M)[lk]

        t = self.times[None, :]
        kept = ~per_link(links.lost)
        raw = [np.where(kept, t + per_link(links.delay_s), -np.inf)]
        if K == 2:
            again = kept & per_link(links.dup)
            raw.append(np.where(again, t + per_link(links.dup_delay_s), -np.inf))
        # (L, M, K): message m's first delivery, then its duplicate's, in submission order;
        # no overtaking holds each back to the latest delivery before it
        raw = np.stack(raw, axis=-1)
        L = lk.size
        latest = np.maximum.accumulate(raw.reshape(L, M * K), axis=1).reshape(raw.shape)
        hold = links.no_overtaking.reshape(-1)[lk]
        deliver_at = np.where(hold[:, None, None], latest, raw)
        index = np.flatnonzero(raw > -np.inf)
        li, rest = np.divmod(index, M * K)
        m, kind = np.divmod(rest, K)
        deliver_at = deliver_at.reshape(-1)[index]
        steps = np.array(send_steps, dtype=np.int64)
        now = steps[m]
        due = due_step(now, deliver_at, links.plant_hz)
        part = 2 * due + (due == now)
        # a message's payload is kept until the last delivery that can read it
        read_by = np.searchsorted(steps, due, side="right")
        depth = int((read_by - m).max()) if m.size else 1
        link = lk[li].astype(np.int32)
        return link, m.astype(np.int32), kind.astype(np.int8), deliver_at, part, depth

    def store(self, m: int, payload: np.ndarray) -> None:
        """Message m's payload (B, n, width), as it is submitted."""
        first = (m % self.depth) * self.count
        self.ring[first : first + self.count] = payload.reshape(self.count, -1)

    def messages(self, link: np.ndarray, m: np.ndarray) -> tuple:
        """(seq, payload) of the messages m of `link` (np.take: a quarter of indexing's time)."""
        rows = (m % self.depth) * self.count + link
        return np.take(self.seqs, m), np.take(self.ring, rows, axis=0)

    def leave(self, links: np.ndarray, m: int) -> None:
        """The links in `links` (B, n) leave the plan at message m (not sent): the plan
        delivers their messages before m; the caller's calendar takes the rest, from the
        draw count and latest delivery set here."""
        b, a = np.nonzero(links)
        self.planned[b, a] = False
        self.broken_at[b * self.n + a] = m
        self.any_broken = True
        owner = self.links
        t = self.times[:m]
        for bb, aa in zip(b.tolist(), a.tolist()):
            kept = ~owner.lost[bb, aa, :m]
            first = (t + owner.delay_s[bb, aa, :m])[kept]
            again = (t + owner.dup_delay_s[bb, aa, :m])[kept & owner.dup[bb, aa, :m]]
            latest = max(first.max(initial=-np.inf), again.max(initial=-np.inf))
            owner.last_deliver_at[bb, aa] = latest
            owner.drawn[bb, aa] = 0 if owner.trivial[bb, aa] else m

    def due(self, step: int, sent_now: bool) -> list[tuple]:
        """The parts that fall due in `step` and are not yet delivered: the messages sent
        before the step, and (once `sent_now`) the ones sent in it. Each part is
        (single, link, m, kind, deliver_at), single if no link is in it twice."""
        if step != self.step:
            self.step, self.taken = step, [False, False]
        out = []
        for which in (0, 1) if sent_now else (0,):
            if self.taken[which]:
                continue
            self.taken[which] = True
            part = 2 * step + which
            if part + 1 >= len(self.bounds):
                continue
            lo, hi = self.bounds[part], self.bounds[part + 1]
            if lo == hi:
                continue
            link, m = self.link[lo:hi], self.m[lo:hi]
            kind, deliver_at = self.kind[lo:hi], self.deliver_at[lo:hi]
            if self.any_broken:
                keep = m < self.broken_at[link]
                if not keep.all():
                    link, m, kind, deliver_at = link[keep], m[keep], kind[keep], deliver_at[keep]
                if not link.size:
                    continue
            out.append((part not in self.multi, link, m, kind, deliver_at))
        return out


def plan_or_none(links, planned: np.ndarray, ticks, width: int) -> Optional[Plan]:
    """A plan for `planned`, or None if no link is in it or it would be too large."""
    if not planned.any():
        return None
    try:
        return Plan(links, planned, ticks, width)
    except OverflowError:
        return None
