"""Simulated sensors: what each agent's law needs, in that agent's own frame.

Agent k measures `p_nb - p_k` for each neighbour `nb` of its law (its parents),
rotated into its frame by a fixed random rotation, seeded per run; its commands
come back in that frame and are rotated out again. All agents at once in numpy.
"""

from __future__ import annotations

import numpy as np

from swarm.formation.frames import ROTATION_STREAM, frame_angles  # noqa: F401 (re-exported)
from swarm.formation.graph import Formation
from swarm.runtime.messages import MAX_ABS, SenseBatchEncoder, SenseEncoder

# Up to this many (agent, neighbour) links a tick's measurement is computed on plain
# floats (`_measured`), beyond it in numpy (`measure`): for the paper formation's 17 links
# the floats take 2.7 us against numpy's 5.5 (measure, tolist and the range check), 4.5
# against 10.3 with the caches flushed; numpy's calls cost the same whatever the size, the
# floats' loop grows with it.
PLAIN_LINKS = 48


class Sensors:
    def __init__(self, formation: Formation, seed: int):
        self.formation = formation
        self.ids = formation.ids
        self.angles = frame_angles(formation.n, seed)
        c, s = np.cos(self.angles), np.sin(self.angles)
        self.neighbours = {a: formation.sensed_neighbours(a) for a in self.ids}
        pairs = [(a - 1, b - 1) for a in self.ids for b in self.neighbours[a]]
        self._k = np.array([k for k, _ in pairs], dtype=np.int64)
        self._nb = np.array([b for _, b in pairs], dtype=np.int64)
        self._c, self._s = c.tolist(), s.tolist()  # plain floats for one command at a time
        self._set_rotations(c, s)
        # `measure` gathers, from the flat positions, x_nb twice then y_nb twice (minuends),
        # then x_k twice and y_k twice (subtrahends): one subtraction gives dx, dx, dy, dy
        x_nb, y_nb, x_k, y_k = 2 * self._nb, 2 * self._nb + 1, 2 * self._k, 2 * self._k + 1
        self._take = np.concatenate([x_nb, x_nb, y_nb, y_nb, x_k, x_k, y_k, y_k]).astype(np.intp)
        # slices of the flat measurement vector belonging to each agent
        self._slices, start = {}, 0
        for a in self.ids:
            width = 2 * len(self.neighbours[a])
            self._slices[a] = (start, start + width)
            start += width
        self.links = len(pairs)  # (agent, neighbour) pairs measured: rows of `measure`
        # agent -> (first, end) rows of `measure(p).reshape(-1, 2)`: its neighbours in order
        self.rows = {a: (lo // 2, hi // 2) for a, (lo, hi) in self._slices.items()}
        self.encoders = {a: SenseEncoder(self.neighbours[a]) for a in self.ids}
        self._everyone = tuple(self.ids)
        self._batch = SenseBatchEncoder(self.neighbours)  # everyone's, in `ids` order
        self._values: list[float] = []  # the last `encode_all`'s measurement (`numbers_of`)
        self._p_seen = None  # (array, its flat memoryview): see `_flat`

    def set_angles(self, angles: np.ndarray) -> None:
        """Turn the agents' frames (a frame-rotation bias; a unicycle's body as it turns)."""
        self.angles = np.asarray(angles, dtype=float)
        c, s = np.cos(self.angles), np.sin(self.angles)
        self._c, self._s = c.tolist(), s.tolist()
        self._set_rotations(c, s)

    def _set_rotations(self, c: np.ndarray, s: np.ndarray) -> None:
        cos, sin = c[self._k], s[self._k]
        # into agent k's frame, the transpose of the rotation by its frame angle:
        # x' = cos dx + sin dy, y' = (-sin) dx + cos dy, both rows at once in `measure`
        self._of_dx = np.stack([cos, -sin])
        self._of_dy = np.stack([sin, cos])
        # the same per link on plain floats (`_measured`): where x_nb, y_nb, x_k, y_k sit in
        # the flat positions, and cos, sin, -sin of agent k's frame
        self._links = None
        if len(self._k) <= PLAIN_LINKS:
            self._links = tuple(
                (2 * nb, 2 * nb + 1, 2 * k, 2 * k + 1, co, si, -si)
                for k, nb, co, si in zip(
                    self._k.tolist(), self._nb.tolist(), cos.tolist(), sin.tolist()
                )
            )

    def measure(self, p: np.ndarray) -> np.ndarray:
        """Every (agent, neighbour) relative position in the agent's frame, flat [dx, dy, ...]."""
        q = np.ascontiguousarray(p, dtype=float).ravel().take(self._take)
        half = q.size // 2
        d = (q[:half] - q[half:]).reshape(4, -1)  # p_nb - p_k: dx, dx, dy, dy
        local = self._of_dx * d[0:2]
        local += self._of_dy * d[2:4]
        return local.T.ravel()

    def _measured(self, p: np.ndarray) -> list[float]:
        """`measure(p).tolist()` on plain floats, for few links (`PLAIN_LINKS`): the same
        numbers bit for bit, each rounded after every operation as numpy's are (cos dx,
        then + sin dy; no fused multiply-add in either), in the same order."""
        xy = self._flat(p)
        out: list[float] = []
        add = out.append
        for x_nb, y_nb, x_k, y_k, cos, sin, minus_sin in self._links:
            dx = xy[x_nb] - xy[x_k]
            dy = xy[y_nb] - xy[y_k]
            add(cos * dx + sin * dy)
            add(minus_sin * dx + cos * dy)
        return out

    def _flat(self, p: np.ndarray):
        """p's numbers, flat: for the plant's own array (the same object every tick, changed
        in place) a memoryview made once, read without a numpy call (with the caches cold,
        as a lockstep bridge's are once its agents computed, `tolist` and its conversions
        were some 3 us of `encode_all`); for any other array its `tolist`."""
        seen = self._p_seen
        if seen is not None and seen[0] is p:
            return seen[1]
        if type(p) is np.ndarray and p.dtype == np.float64 and p.flags.c_contiguous:
            view = memoryview(p).cast("B").cast("d")
            self._p_seen = (p, view)
            return view
        return np.asarray(p, dtype=float).ravel().tolist()

    def rel(self, p: np.ndarray, agent: int) -> dict[int, tuple[float, float]]:
        """One agent's measurement as a dict (for tests and viewers)."""
        flat = self.measure(p)
        lo, hi = self._slices[agent]
        values = flat[lo:hi].tolist()
        return {
            nb: (values[2 * i], values[2 * i + 1]) for i, nb in enumerate(self.neighbours[agent])
        }

    def encode_all(self, seq: int, t: float, p: np.ndarray, agents) -> dict[int, bytes]:
        """The sense message of each of `agents`; an agent whose numbers are not finite or
        out of range (a blown-up plant) gets none."""
        if self._links is not None:
            values = self._values = self._measured(p)
            total = sum(values)  # NaN if any is, or if both infinities are there
            in_range = total == total and (
                not values or (max(values) <= MAX_ABS and min(values) >= -MAX_ABS)
            )
            flat = None
        else:
            flat = self.measure(p)
            values = self._values = flat.tolist()
            in_range = np.abs(flat).max(initial=0.0) <= MAX_ABS
        # the usual tick, everyone measured and every number in range (NaN is not): one batch
        if in_range and tuple(agents) == self._everyone:
            return dict(zip(self._everyone, self._batch.encode(seq, t, values)))
        if flat is None:
            flat = np.array(values, dtype=float)
        ok_pairs = np.abs(flat) <= MAX_ABS
        all_ok = bool(ok_pairs.all())
        out = {}
        for a in agents:
            lo, hi = self._slices[a]
            if all_ok or ok_pairs[lo:hi].all():
                out[a] = self.encoders[a].encode(seq, t, values[lo:hi])
        return out

    def numbers_of(self, seq: int, t: float, agents) -> dict[int, tuple]:
        """The numbers of the measurements the last `encode_all` encoded for `agents` (its
        keys): agent -> (seq, t, neighbours, [dx_1, dy_1, ...]), for a bus that encodes
        them itself (`BridgeBus.takes_numbers`)."""
        values, slices, neighbours = self._values, self._slices, self.neighbours
        out = {}
        for a in agents:
            lo, hi = slices[a]
            out[a] = (seq, t, neighbours[a], values[lo:hi])
        return out

    def cosines(self) -> tuple[list[float], list[float]]:
        """cos and sin of every agent's frame angle, in id order (plain floats, `to_world`'s)."""
        return self._c, self._s

    def to_world(self, agent: int, ux: float, uy: float) -> tuple[float, float]:
        """A command from agent's frame into the world frame."""
        c, s = self._c[agent - 1], self._s[agent - 1]
        return c * ux - s * uy, s * ux + c * uy
