"""The formation graph: Henneberg validation, roles, target shape, cliques.

A config's `triangles` is a Henneberg sequence. The first entry `[i, j, k]` is
the root: `i` leads, `j` keeps its distance to `i`, `k` closes the triangle.
Every later entry adds a new agent `k` to two placed, adjacent agents `i, j`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Literal

import numpy as np

if TYPE_CHECKING:  # only for annotations: formation.config imports this module to validate
    from swarm.formation.config import FormationConfig

RoleKind = Literal["leader", "distance", "triangle"]

_ROTATE_60 = np.array([[0.5, -np.sqrt(3) / 2], [np.sqrt(3) / 2, 0.5]])


def signed_area(p_i, p_j, p_k) -> np.ndarray:
    """Z_ijk = 1/2 (p_j - p_i) x (p_k - p_i); positive when i, j, k run counter-clockwise."""
    a = np.asarray(p_j) - np.asarray(p_i)
    b = np.asarray(p_k) - np.asarray(p_i)
    return 0.5 * (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])


@dataclass(frozen=True)
class Role:
    """What one agent controls: nothing, one distance, or one triangle."""

    agent: int
    kind: RoleKind
    parents: tuple[int, ...]  # () for the leader, (i,) for distance, (i, j) for triangle
    distances: tuple[float, ...]  # desired |p_k - p_parent| per parent
    area: float  # desired signed area Z*_ijk (triangle role only, else 0)
    layer: int  # 1 for the leader; one more than the deepest parent otherwise


def graph_errors(config: FormationConfig) -> list[str]:
    """Every structural problem of a config, one `place: problem` line each."""
    errors: list[str] = []
    placed: dict[int, str] = {}
    edges: set[frozenset[int]] = set()

    for t, (i, j, k) in enumerate(config.triangles):
        where = f"triangles[{t}]"
        bad_ids = [a for a in (i, j, k) if a < 1]
        if bad_ids:
            errors.append(f"{where}: agent id {bad_ids[0]} is not positive (ids run 1..n)")
            continue
        if len({i, j, k}) < 3:
            errors.append(f"{where}: a triangle needs three different agents, got {[i, j, k]}")
            continue
        if t == 0:
            for a in (i, j, k):
                placed[a] = where
            edges |= {frozenset((i, j)), frozenset((j, k)), frozenset((i, k))}
            continue
        missing = [a for a in (i, j) if a not in placed]
        if missing:
            names = " and ".join(f"agent {a}" for a in missing)
            verb = "is" if len(missing) == 1 else "are"
            errors.append(f"{where}: agent {k} joins {names}, which {verb} not yet placed")
        elif frozenset((i, j)) not in edges:
            errors.append(f"{where}: agent {k} joins agents {i} and {j}, which are not adjacent")
        if k in placed:
            errors.append(f"{where}: agent {k} is added twice (first in {placed[k]})")
            continue
        placed[k] = where
        edges |= {frozenset((i, k)), frozenset((j, k))}

    extra: dict[frozenset[int], str] = {}
    for e, (a, b) in enumerate(config.extra_edges):
        where = f"extra_edges[{e}]"
        if a == b:
            errors.append(f"{where}: an edge needs two different agents, got [{a}, {b}]")
        elif a not in placed or b not in placed:
            unknown = a if a not in placed else b
            errors.append(f"{where}: agent {unknown} is not in any triangle")
        elif frozenset((a, b)) in extra:
            errors.append(
                f"{where}: ({a}, {b}) is listed twice (first in {extra[frozenset((a, b))]})"
            )
        elif frozenset((a, b)) in edges:
            errors.append(f"{where}: ({a}, {b}) is already an edge of the triangles")
        else:
            extra[frozenset((a, b))] = where

    if not placed:
        return errors
    # Ids named in some triangle that could not be placed (a triangle joining agents not yet
    # placed) are not missing: that triangle's own line says what is wrong with it.
    named = {a for triangle in config.triangles for a in triangle if a >= 1}
    n = max(named)
    if n != len(named):
        absent = _missing_ids(named, n)
        errors.append(
            f"triangles: agent ids must run 1..{n} with none missing; missing {_list(absent, n - len(named))}"
        )

    for field, mapping in (
        ("target", config.target),
        ("initial.positions", config.initial.positions),
    ):
        if mapping is None:
            continue
        unknown = sorted(a for a in mapping if a not in named)
        if unknown:
            errors.append(f"{field}: unknown agent {_list(unknown)}")
        if len(mapping) - len(unknown) < len(named):
            errors.append(f"{field}: missing agent {_list(_missing_ids(mapping, n, among=named))}")

    if errors:
        return errors
    scale = config.d
    tri = np.array(config.triangles, dtype=np.int64) - 1
    with np.errstate(all="ignore"):  # absurd but finite coordinates must not print warnings
        target = _target_positions(config, n)
        areas = signed_area(target[tri[:, 0]], target[tri[:, 1]], target[tri[:, 2]])
        pair = coinciding_pair(target, 1e-9 * scale)
    for t in np.flatnonzero(~(areas >= 1e-9 * scale * scale)):
        i, j, k = config.triangles[t]
        if abs(areas[t]) < 1e-9 * scale * scale:
            errors.append(
                f"triangles[{t}]: target triangle ({i}, {j}, {k}) is degenerate (zero area)"
            )
        else:
            errors.append(
                f"triangles[{t}]: target triangle ({i}, {j}, {k}) is clockwise; "
                "its signed area must be positive (swap i and j, or fix the target)"
            )
    if pair is not None:
        errors.append(f"target: agents {pair[0] + 1} and {pair[1] + 1} coincide")
    return errors


def _missing_ids(present, n: int, among=None, limit: int = 10) -> list[int]:
    """Up to `limit` ids of 1..n (or of `among`) not in `present`, without building 1..n.

    A typo such as agent 10**12 must not make validation allocate a range of that size.
    """
    candidates = sorted(among) if among is not None else None
    missing = []
    if candidates is not None:
        for a in candidates:
            if a not in present:
                missing.append(a)
                if len(missing) == limit:
                    break
        return missing
    expected = 1
    for a in sorted(present):
        while expected < a and len(missing) < limit:
            missing.append(expected)
            expected += 1
        if len(missing) == limit:
            break
        expected = a + 1
    return missing


def _list(values: list[int], total: int | None = None) -> str:
    text = ", ".join(str(v) for v in values)
    if total is not None and total > len(values):
        text += f" ({total} in all)"
    return text


def coinciding_pair(points: np.ndarray, tol: float) -> tuple[int, int] | None:
    """Two points closer than `tol`, or None: a hash grid of cell `tol`, O(n).

    Any such pair lies in the same or in neighbouring cells, so each point is
    compared only with the points of its 3 x 3 block of cells.
    """
    cells: dict[tuple[float, float], list[int]] = {}
    keys = np.floor(points / tol).tolist()
    for a, (cx, cy) in enumerate(keys):
        for dx in (-1.0, 0.0, 1.0):
            for dy in (-1.0, 0.0, 1.0):
                for b in cells.get((cx + dx, cy + dy), ()):
                    if np.hypot(*(points[a] - points[b])) < tol:
                        return (b, a)
        cells.setdefault((cx, cy), []).append(a)
    return None


def _target_positions(config: FormationConfig, n: int) -> np.ndarray:
    if config.target is not None:
        return np.array([config.target[a] for a in config.agent_ids], dtype=float)
    # Equilateral triangles of side d, each new agent to the left of i -> j.
    target = np.zeros((n, 2))
    i0, j0, _ = config.triangles[0]
    target[j0 - 1] = (config.d, 0.0)
    for i, j, k in config.triangles:
        target[k - 1] = target[i - 1] + _ROTATE_60 @ (target[j - 1] - target[i - 1])
    return target


class Formation:
    """A validated formation: ids 1..n, edges, roles, target shape and cliques.

    Arrays are indexed by `id - 1`.
    """

    def __init__(self, config: FormationConfig):
        problems = graph_errors(config)
        if problems:
            from swarm.formation.errors import ConfigError

            raise ConfigError(problems)
        self.config = config
        self.ids = config.agent_ids
        self.n = len(self.ids)
        self.target = _target_positions(config, self.n)
        self.triangles = [tuple(tri) for tri in config.triangles]

        control: list[tuple[int, int]] = []
        i0, j0, k0 = self.triangles[0]
        control += [(i0, j0), (i0, k0), (j0, k0)]
        for i, j, k in self.triangles[1:]:
            control += [(i, k), (j, k)]
        self.control_edges = [tuple(sorted(e)) for e in control]
        self.extra_edges = [tuple(sorted(e)) for e in config.extra_edges]
        self.edges = self.control_edges + self.extra_edges
        self.edge_index = np.array(self.edges, dtype=np.int64) - 1  # (E, 2)
        self.edge_lengths = np.linalg.norm(
            self.target[self.edge_index[:, 0]] - self.target[self.edge_index[:, 1]], axis=1
        )
        self.equilateral = config.target is None
        if self.equilateral:  # exact values, free of the construction's rounding
            self.edge_lengths = np.where(
                np.isclose(self.edge_lengths, config.d), config.d, self.edge_lengths
            )
        self.roles = self._roles()

    def _roles(self) -> dict[int, Role]:
        exact_area = float(np.sqrt(3) / 4 * self.config.d**2)

        def dist(a: int, b: int) -> float:
            if self.equilateral:
                return self.config.d
            return float(np.linalg.norm(self.target[a - 1] - self.target[b - 1]))

        i0, j0, k0 = self.triangles[0]
        roles = {
            i0: Role(i0, "leader", (), (), 0.0, 1),
            j0: Role(j0, "distance", (i0,), (dist(j0, i0),), 0.0, 2),
        }
        for i, j, k in self.triangles:
            area = (
                exact_area
                if self.equilateral
                else float(signed_area(self.target[i - 1], self.target[j - 1], self.target[k - 1]))
            )
            layer = 1 + max(roles[i].layer, roles[j].layer)
            roles[k] = Role(k, "triangle", (i, j), (dist(k, i), dist(k, j)), area, layer)
        return dict(sorted(roles.items()))

    @cached_property
    def neighbours(self) -> dict[int, list[int]]:
        """All graph neighbours of each agent (control and extra edges)."""
        table: dict[int, list[int]] = {a: [] for a in self.ids}
        for a, b in self.edges:
            table[a].append(b)
            table[b].append(a)
        return {a: sorted(v) for a, v in table.items()}

    @cached_property
    def cliques(self) -> list[tuple[int, int, int]]:
        """Every 3-clique of the graph, ordered so its target signed area is positive."""
        adjacency = {a: set(v) for a, v in self.neighbours.items()}
        found = []
        for a, b in sorted(self.edges):
            for c in sorted(adjacency[a] & adjacency[b]):
                if c > b:
                    found.append((a, b, c))
        if not found:
            return []
        idx = np.array(found, dtype=np.int64) - 1
        clockwise = (
            signed_area(self.target[idx[:, 0]], self.target[idx[:, 1]], self.target[idx[:, 2]]) < 0
        )
        return [(a, c, b) if cw else (a, b, c) for (a, b, c), cw in zip(found, clockwise.tolist())]

    @cached_property
    def clique_index(self) -> np.ndarray:
        return np.array(self.cliques, dtype=np.int64).reshape(-1, 3) - 1

    @cached_property
    def clique_areas(self) -> np.ndarray:
        idx = self.clique_index
        return signed_area(self.target[idx[:, 0]], self.target[idx[:, 1]], self.target[idx[:, 2]])

    def sensed_neighbours(self, agent: int) -> tuple[int, ...]:
        """The agents whose relative positions this agent's law needs."""
        return self.roles[agent].parents

    def initial_positions(self, samples: int = 1, seed: int | None = None) -> np.ndarray:
        """(samples, n, 2) starting positions from the config's `initial` section."""
        initial = self.config.initial
        if initial.positions is not None:
            one = np.array([initial.positions[a] for a in self.ids], dtype=float)
            return np.repeat(one[None], samples, axis=0)
        if initial.box is not None:
            x0, y0, x1, y1 = initial.box
        else:
            lo = self.target.min(axis=0) - self.config.d
            hi = self.target.max(axis=0) + self.config.d
            (x0, y0), (x1, y1) = lo, hi
        rng = np.random.default_rng(initial.seed if seed is None else seed)
        low = np.array([x0, y0])
        high = np.array([x1, y1])
        return low + (high - low) * rng.random((samples, self.n, 2))
