"""Triangular-lattice formations of any size: a strip or a hexagonal patch.

Points live on the unit triangular lattice in axial coordinates (q, r), at
`d * (q + r/2, r * sqrt(3)/2)`. A shape ranks its points (which come first); the
generator then places them greedily: the next agent is the best-ranked point that
touches two placed points which are neighbours of each other, so every triangle
`[i, j, k]` adds a new `k` to an edge `i-j` that already exists. Of the possible
parent edges it takes the one highest in the hierarchy (smallest layer), which
keeps the cascade shallow. Each triangle is written counter-clockwise, so the
equilateral target built from the sequence alone is the lattice itself and the
config needs no explicit `target`.

Costs O(n log n); 10,000 agents take a fraction of a second.
"""

from __future__ import annotations

import heapq
import math
from typing import Literal

Shape = Literal["hex", "strip"]
SHAPES = ("hex", "strip")

# The six neighbours of a lattice point, counter-clockwise from +x: consecutive
# entries (cyclically) are neighbours of each other, i.e. form a triangle with it.
_NEIGHBOURS = ((1, 0), (0, 1), (-1, 1), (-1, 0), (0, -1), (1, -1))


def lattice_points(n: int, shape: Shape = "hex", rows: int = 2) -> list[tuple[int, int]]:
    """The n axial points of a shape, best-ranked first."""
    if n < 3:
        raise ValueError(f"a lattice formation needs at least 3 agents, got {n}")
    if shape == "hex":
        return _hex_points(n)
    if shape == "strip":
        if rows < 2:
            raise ValueError(f"a strip needs at least 2 rows, got {rows}")
        return _strip_points(n, rows)
    raise ValueError(f"unknown lattice shape {shape!r} (known: {', '.join(SHAPES)})")


def _hex_points(n: int) -> list[tuple[int, int]]:
    """Rings around the origin. Each ring starts just after a corner, so that every
    prefix of it stays buildable (a corner alone touches only one inner point)."""
    points = [(0, 0)]
    radius = 0
    while len(points) < n:
        radius += 1
        # walk ring `radius` counter-clockwise starting at corner (radius, 0)
        q, r = radius, 0
        ring = []
        for dq, dr in ((-1, 1), (-1, 0), (0, -1), (1, -1), (1, 0), (0, 1)):
            for _ in range(radius):
                ring.append((q, r))
                q, r = q + dq, r + dr
        points += ring[1:] + ring[:1]
    return points[:n]


def _strip_points(n: int, rows: int) -> list[tuple[int, int]]:
    """A band `rows` high, growing along +x, ranked by x then y."""
    columns = math.ceil(n / rows) + 1
    cells = []
    for r in range(rows):
        shift = r // 2  # keep the band rectangular rather than slanted
        for c in range(columns):
            q = c - shift
            cells.append(((2 * q + r, r), (q, r)))  # 2 x (lattice x), y
    cells.sort()
    return [cell for _, cell in cells[:n]]


def position(point: tuple[int, int], d: float = 1.0) -> tuple[float, float]:
    q, r = point
    return (d * (q + 0.5 * r), d * (math.sqrt(3) / 2) * r)


def _place(points):
    """(triangles, extra edges, the points in agent-id order).

    The extra edges are the lattice's remaining neighbour pairs (such as the edge
    closing a ring), so that the graph is the whole lattice and every lattice
    triangle is a clique the metrics check."""
    rank = {p: i for i, p in enumerate(points)}
    if len(rank) != len(points):
        raise ValueError("lattice points must be distinct")
    ids: dict[tuple[int, int], int] = {}
    layer: dict[tuple[int, int], int] = {}
    edges: set[frozenset] = set()  # control edges so far, as pairs of points

    def around(p):
        return [(p[0] + dq, p[1] + dr) for dq, dr in _NEIGHBOURS]

    # Root: the best point and its best pair of mutually adjacent neighbours.
    first = points[0]
    ring = around(first)
    options = [
        (max(rank[ring[m]], rank[ring[(m + 1) % 6]]), m)
        for m in range(6)
        if ring[m] in rank and ring[(m + 1) % 6] in rank
    ]
    if not options:
        raise ValueError("the first lattice point is in no triangle")
    _, m = min(options)
    a, b = ring[m], ring[(m + 1) % 6]  # first, a, b run counter-clockwise
    triangles = [(1, 2, 3)]
    for agent, p in enumerate((first, a, b), start=1):
        ids[p] = agent
    layer.update({first: 1, a: 2, b: 3})
    edges |= {frozenset((first, a)), frozenset((a, b)), frozenset((first, b))}

    def best_parents(p):
        """The neighbour pair of p joined by a control edge, highest in the hierarchy,
        as (i, j) with i, j, p counter-clockwise; None if there is none."""
        ring = around(p)
        best = None
        for m in range(6):
            u, v = ring[m], ring[(m + 1) % 6]
            if frozenset((u, v)) in edges:
                key = (max(layer[u], layer[v]), layer[u] + layer[v], ids[u] + ids[v])
                if best is None or key < best[0]:
                    best = (key, u, v)  # p, u, v run counter-clockwise, so u, v, p do too
        return None if best is None else best[1:]

    heap: list[int] = []
    queued: set[tuple[int, int]] = set()

    def offer_neighbours(p):
        for s in around(p):
            if s in rank and s not in ids and s not in queued and best_parents(s) is not None:
                heapq.heappush(heap, rank[s])
                queued.add(s)

    for p in (first, a, b):
        offer_neighbours(p)
    while heap:
        p = points[heapq.heappop(heap)]
        i, j = best_parents(p)
        ids[p] = len(ids) + 1
        layer[p] = 1 + max(layer[i], layer[j])
        triangles.append((ids[i], ids[j], ids[p]))
        edges.update((frozenset((i, p)), frozenset((j, p))))
        offer_neighbours(p)
    if len(ids) != len(points):
        raise ValueError(
            f"only {len(ids)} of {len(points)} lattice points are reachable by triangles"
        )
    placed = sorted(ids, key=ids.get)
    extra = sorted(
        (ids[p], ids[s])
        for p in placed
        for s in around(p)
        if s in ids and ids[p] < ids[s] and frozenset((p, s)) not in edges
    )
    return triangles, extra, placed


def lattice_config(
    n: int,
    shape: Shape = "hex",
    *,
    d: float = 1.0,
    K: float = 20.0,
    rows: int = 2,
    name: str | None = None,
    v_max: float | None = None,
) -> dict:
    """A formation config document (a plain dict, as YAML would load it)."""
    triangles, extra, _ = _place(lattice_points(n, shape, rows))
    return {
        "name": name or f"lattice-{shape}-{n}",
        "d": float(d),
        "K": float(K),
        "kappa": 1.0,
        "v_max": None if v_max is None else float(v_max),
        "triangles": [list(t) for t in triangles],
        "extra_edges": [list(e) for e in extra],
        "initial": {"seed": 0},
    }


def lattice_positions(
    n: int, shape: Shape = "hex", *, d: float = 1.0, rows: int = 2
) -> list[tuple[float, float]]:
    """Where `lattice_config`'s agents sit, in id order (the config's target up to a rigid motion)."""
    _, _, placed = _place(lattice_points(n, shape, rows))
    return [position(p, d) for p in placed]


def config_yaml(config: dict) -> str:
    """The config as YAML, written directly: fast for 10,000+ triangles and readable
    (one `[i, j, k]` per line)."""
    lines = [
        f"# A triangular-lattice formation ({len(config['triangles']) + 2} agents), "
        "made by `swarm make-config lattice`.",
        f"name: {config['name']}",
        f"d: {config['d']!r}",
        f"K: {config['K']!r}",
        f"kappa: {config['kappa']!r}",
        "v_max: null" if config["v_max"] is None else f"v_max: {config['v_max']!r}",
        "triangles:",
    ]
    lines += [f"  - [{i}, {j}, {k}]" for i, j, k in config["triangles"]]
    if config["extra_edges"]:
        lines.append("extra_edges:  # lattice neighbours the control does not use")
        lines += [f"  - [{a}, {b}]" for a, b in config["extra_edges"]]
    else:
        lines.append("extra_edges: []")
    lines += ["initial:", f"  seed: {config['initial']['seed']}"]
    return "\n".join(lines) + "\n"
