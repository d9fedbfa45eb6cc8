"""The plant: single integrators p' = u in the world frame, zero-order hold.

All agents at once in numpy: `hold` sets an agent's command (held until the next),
`watchdog` zeroes the commands of agents silent for longer than `cmd_timeout`, and
`step` integrates every agent over one plant step.
"""

from __future__ import annotations

import numpy as np

# `watchdog`'s answer while every command is fresh (nearly every step): one read-only empty
# array instead of a new one each time
_NONE_ZEROED = np.empty(0, dtype=np.intp)
_NONE_ZEROED.flags.writeable = False


class Plant:
    def __init__(self, positions: np.ndarray):
        self.p = np.array(positions, dtype=float, copy=True)  # (n, 2) world frame
        n = self.p.shape[0]
        self.u = np.zeros((n, 2))
        self.held_since = np.full(n, -np.inf)  # plant time of each agent's latest command
        self.watchdog_zeroed = np.zeros(n, dtype=np.int64)  # times the watchdog stepped in
        self._silent = np.zeros(n, dtype=bool)
        self._any_silent = False  # whether `_silent` holds a True
        self._fresh_since = -np.inf  # never later than any `held_since` (see `watchdog`)
        self._made_views = None  # see `_views`

    @property
    def n(self) -> int:
        return self.p.shape[0]

    def hold(self, index: int, ux: float, uy: float, t: float) -> None:
        self.u[index, 0] = ux
        self.u[index, 1] = uy
        self.held_since[index] = t
        self._silent[index] = False
        self._fresh_since = min(self._fresh_since, t)

    def hold_rows(self, rows: list[int], ux: list[float], uy: list[float], t: float) -> None:
        """`hold` of each of `rows` (distinct) at once, written through memoryviews of `u` and
        `held_since` (`_views`): with the caches cold, as a lockstep bridge's are once its
        agents computed, ten rows take 4.5-5.7 us against 8.9 in four numpy slice writes
        (benchmarks/README.md, "The bridge's serial part"). The same doubles either way."""
        u, held = self._views()
        for row, x, y in zip(rows, ux, uy):
            u[2 * row] = x
            u[2 * row + 1] = y
            held[row] = t
        if self._any_silent:  # else `_silent` holds no True to clear
            self._silent[rows] = False
        self._fresh_since = min(self._fresh_since, t)

    def held_times(self) -> memoryview:
        """`held_since` as a memoryview: each agent's as a float, without a numpy call."""
        return self._views()[1]

    def _views(self) -> tuple[memoryview, memoryview]:
        """Flat memoryviews of `u` (x_1, y_1, x_2, ...) and `held_since`, made again if
        either array was replaced."""
        views = self._made_views
        if views is None or views[0] is not self.u or views[1] is not self.held_since:
            u, held = self.u, self.held_since
            assert u.dtype == held.dtype == np.float64 and u.flags.c_contiguous
            views = self._made_views = (
                u,
                held,
                memoryview(u).cast("B").cast("d"),
                memoryview(held),
            )
        return views[2], views[3]

    def zero(self, index: int) -> None:
        self.u[index] = 0.0

    def displace(self, rows, dx: float, dy: float) -> None:
        """Move agents `rows` by (dx, dy): a scenario's gust (formation/scenario.py)."""
        self.p[rows, 0] += dx
        self.p[rows, 1] += dy

    def place(self, index: int, x: float, y: float) -> None:
        """Put agent `index` at (x, y): a leader driven along its trajectory."""
        self.p[index, 0] = x
        self.p[index, 1] = y

    def watchdog(self, t: float, cmd_timeout: float) -> np.ndarray:
        """Zero the command of every agent whose latest one is older than `cmd_timeout`;
        return the indices zeroed just now (each silence counts once)."""
        # While no agent is silent and every command is fresh, there is nothing to do: a
        # comparison of floats instead of the array operations below, at every plant step.
        if not self._any_silent:
            if t - self._fresh_since <= cmd_timeout:
                return _NONE_ZEROED
            self._fresh_since = float(self.held_since.min())
            if t - self._fresh_since <= cmd_timeout:
                return _NONE_ZEROED
        silent = (t - self.held_since) > cmd_timeout
        newly = silent & ~self._silent & np.isfinite(self.held_since)
        self._silent = silent
        self._any_silent = bool(silent.any())
        if self._any_silent:
            self.u[silent] = 0.0
        self.watchdog_zeroed += newly
        return np.flatnonzero(newly)

    def step(self, dt: float, steps: int = 1) -> None:
        if steps == 1:  # every step but a wall-clock run's skipped ones: no loop
            self.p += dt * self.u
            return
        for _ in range(steps):
            self.p += dt * self.u

    def headings(self):
        """Each agent's heading (rad), for models that have one (sim_bridge/realism.py)."""
        return None
