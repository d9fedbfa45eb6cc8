"""Many rows of draws from one numpy stream at once, with exactly the bits of a loop.

A link's stream is used one message at a time by the bridge: each message takes `u`
uniforms (`rng.random`) and then `z` standard normals (`rng.standard_normal`) from a
PCG64 generator (`formation.fault_streams`). The twin needs every message of a run, and
a Python loop of two numpy calls per message was half of its time. `rows` takes the
stream's raw 64-bit words in one call and turns them into the same numbers as numpy's C
code does:

- a uniform is one word: `(word >> 11) * 2**-53` (numpy's `next_double` for PCG64);
- a normal is numpy's ziggurat (`random_standard_normal`): one word, accepted about 99 %
  of the time (vectorised here), else a rejection step that reads more words (done here
  one value at a time, in the C code's order and with the same libm functions).

A row whose normals all take the one-word path is `u + z` consecutive words. Only the
rows that meet a rejected word are walked one at a time (a few in a hundred); then every
row is gathered from the word array at its offset in one go. The stream is left where
the loop would leave it (its state is put back and advanced by the words used).
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from swarm.formation.ziggurat_tables import FI, KI, NOR_INV_R, NOR_R, WI

TO_DOUBLE = 1.0 / 9007199254740992.0  # 2**-53, as numpy's next_double
SPARE = 64  # words drawn beyond the one-word estimate (at least): rejections read more
_KI = np.array(KI, dtype=np.uint64)
_WI = np.array(WI, dtype=np.float64)
_LOW_52 = np.uint64(0x000FFFFFFFFFFFFF)


class _Words:
    """The stream's words drawn so far, and where a one-word normal would be rejected."""

    def __init__(self, bitgen: np.random.PCG64, count: int):
        self.bitgen = bitgen
        self.words = np.empty(0, dtype=np.uint64)
        self.bad: list[int] = []  # sorted positions of words a normal would reject
        self.ensure(count)

    def ensure(self, count: int) -> None:
        """At least `count` words (the generator continues from the last word drawn)."""
        more = count - self.words.size
        if more <= 0:
            return
        new = self.bitgen.random_raw(more + max(SPARE, count // 64))
        idx = (new & np.uint64(0xFF)).astype(np.intp)
        rabs = (new >> np.uint64(9)) & _LOW_52
        self.bad += (np.flatnonzero(rabs >= _KI[idx]) + self.words.size).tolist()
        self.words = np.concatenate([self.words, new])

    def double(self, at: int) -> float:
        if at >= self.words.size:
            self.ensure(at + 1)
        return (int(self.words[at]) >> 11) * TO_DOUBLE

    def normal(self, at: int) -> tuple[float, int]:
        """numpy's `random_standard_normal` from word `at` on: (value, next word)."""
        while True:
            if at >= self.words.size:
                self.ensure(at + 1)
            r = int(self.words[at])
            at += 1
            idx = r & 0xFF
            r >>= 8
            rabs = (r >> 1) & 0x000FFFFFFFFFFFFF
            x = rabs * WI[idx]
            if r & 0x1:
                x = -x
            if rabs < KI[idx]:
                return x, at
            if idx == 0:
                while True:
                    xx = -NOR_INV_R * math.log1p(-self.double(at))
                    yy = -math.log1p(-self.double(at + 1))
                    at += 2
                    if yy + yy > xx * xx:
                        return (-(NOR_R + xx) if (rabs >> 8) & 0x1 else NOR_R + xx), at
            else:
                accept = (FI[idx - 1] - FI[idx]) * self.double(at) + FI[idx] < math.exp(
                    -0.5 * x * x
                )
                at += 1
                if accept:
                    return x, at


def _uniforms(words: np.ndarray) -> np.ndarray:
    return (words >> np.uint64(11)) * TO_DOUBLE  # words >> 11 < 2**53: exact as doubles


def _one_word_normals(words: np.ndarray) -> np.ndarray:
    idx = (words & np.uint64(0xFF)).astype(np.intp)
    r = words >> np.uint64(8)
    x = ((r >> np.uint64(1)) & _LOW_52).astype(np.float64) * _WI[idx]  # < 2**52: exact
    return np.where((r & np.uint64(1)).astype(bool), -x, x)


def rows(rng: np.random.Generator, count: int, u: int, z: int) -> Optional[np.ndarray]:
    """(count, u + z): row m is the m-th of `count` loops of `rng.random(u)` then
    `rng.standard_normal(z)`, bit for bit, and `rng` is left as that loop leaves it.
    None if the stream is not PCG64 (the caller then loops)."""
    bitgen = rng.bit_generator
    if type(bitgen) is not np.random.PCG64:
        return None
    width = u + z
    start = bitgen.state
    words = _Words(bitgen, width * count)
    bad = words.bad  # grows in place as more words are drawn
    used = np.full(count, width, dtype=np.int64)  # words each row takes
    slow: list[tuple[int, list[float]]] = []  # rows that meet a rejection, and their normals
    m = at = seen = 0  # row m starts at word `at`; bad[:seen] lie before `at`
    while True:
        row = None  # the next row with a rejected word where it reads a normal
        while seen < len(bad):
            ahead, column = divmod(bad[seen] - at, width)
            if m + ahead >= count:
                break
            if column >= u:
                row = m + ahead
                break
            seen += 1  # a rejected word read as a uniform: nothing to do
        if row is None:
            break
        first = at + (row - m) * width
        at, values = first + u, []
        for _ in range(z):
            value, at = words.normal(at)
            values.append(value)
        used[row] = at - first
        slow.append((row, values))
        m = row + 1
        while seen < len(bad) and bad[seen] < at:
            seen += 1
        words.ensure(at + width * (count - m))
    end = at + width * (count - m)
    words.ensure(end)
    offsets = np.concatenate(([0], np.cumsum(used[:-1])))
    out = np.empty((count, width))
    out[:, :u] = _uniforms(words.words[offsets[:, None] + np.arange(u)])
    out[:, u:] = _one_word_normals(words.words[offsets[:, None] + np.arange(u, width)])
    for row, values in slow:
        out[row, u:] = values
    bitgen.state = start
    bitgen.advance(end)
    return out
