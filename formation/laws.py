"""Control laws by name: the config's `law:` field (docs/laws.md).

A law says what each non-leader agent commands from what it measures in its own
frame, written as two vectorised functions over arrays of shape (..., 2):

    distance(r_i, d, kappa) -> u          the distance agent, parent i
    triangle(r_i, r_j, d_ki, d_kj, area, K, kappa) -> u
                                          a triangle agent k with parents i, j

The leader never moves, and the speed limit `v_max` is applied to whatever a law
returns (by the caller), so a law never sees either. The same functions serve one
agent (shape (2,)) and whole batches, so one definition runs in the offline
simulator, in `swarm agent` and as the conformance kit's reference.

Built in:
- `hierarchical`: the paper's law (`formation.law`), the default;
- `distance_only`: the gradient of each agent's distance potentials alone, with no
  signed-area term; both a triangle and its mirror image are stable equilibria of
  it, so it admits reflections (the paper's baseline).
Users add laws through the Python entry point group `swarm.laws`, each entry point
naming a `Law` object.

`layered_K` marks a law that is the layered law of `formation.law` with some area
gain: then the simulator's fast kernels (numpy or numba) and the agents' plain-float
code compute it. A law without it runs through its own functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from swarm.formation.errors import FormationError
from swarm.formation.law import distance_law, saturate, triangle_law

ENTRY_POINT_GROUP = "swarm.laws"
DEFAULT_LAW = "hierarchical"


class LawError(FormationError, ValueError):
    """A law name that does not resolve to a usable law; the text is one `law: ...` line."""


@dataclass(frozen=True)
class Law:
    """A formation-control law: the distance agent's and a triangle agent's command."""

    distance: Callable[..., np.ndarray]
    triangle: Callable[..., np.ndarray]
    layered_K: Optional[Callable[[float], float]] = None  # see the module docstring

    def local(self, role, K: float, kappa: float, v_max: Optional[float]):
        """The command of the agent with `role` as a function of its measurement `rel`
        ({neighbour id: (x, y)} in its own frame), saturated at v_max: the reference
        a single agent is checked against."""
        if role.kind == "leader":
            return lambda rel: (0.0, 0.0)
        if role.kind == "distance":
            (i,) = role.parents
            d = role.distances[0]

            def distance(rel) -> tuple[float, float]:
                return _pair(saturate(self.distance(np.asarray(rel[i], float), d, kappa), v_max))

            return distance
        i, j = role.parents
        d_ki, d_kj = role.distances
        area = role.area

        def triangle(rel) -> tuple[float, float]:
            u = self.triangle(
                np.asarray(rel[i], float), np.asarray(rel[j], float), d_ki, d_kj, area, K, kappa
            )
            return _pair(saturate(u, v_max))

        return triangle


def _pair(u: np.ndarray) -> tuple[float, float]:
    return float(u[0]), float(u[1])


def distance_only_triangle(r_i, r_j, d_ki, d_kj, area, K, kappa=1.0):
    """-kappa dV/dp_k for V = V_(i,k) + V_(k,j): the triangle law without its area term
    (`area` and `K` are ignored)."""
    return distance_law(r_i, d_ki, kappa) + distance_law(r_j, d_kj, kappa)


def _same_gain(K: float) -> float:
    return K


def _no_area_term(K: float) -> float:
    return 0.0


HIERARCHICAL = Law(distance=distance_law, triangle=triangle_law, layered_K=_same_gain)
DISTANCE_ONLY = Law(distance=distance_law, triangle=distance_only_triangle, layered_K=_no_area_term)
BUILT_IN = {"hierarchical": HIERARCHICAL, "distance_only": DISTANCE_ONLY}


def _entry_points() -> dict:
    from importlib.metadata import entry_points

    return {point.name: point for point in entry_points(group=ENTRY_POINT_GROUP)}


def known_laws() -> list[str]:
    """The built-in laws, then every registered one, by name."""
    return [*BUILT_IN, *sorted(set(_entry_points()) - set(BUILT_IN))]


def law_by_name(name: str) -> Law:
    """The law called `name`: built in, or loaded from its `swarm.laws` entry point and
    tried once on a small input. Raises LawError saying what is wrong."""
    if name in BUILT_IN:
        return BUILT_IN[name]
    point = _entry_points().get(name)
    if point is None:
        raise LawError(f"law: unknown law {name!r} (known: {', '.join(known_laws())})")
    try:
        law = point.load()
    except Exception as error:  # the user's module: any failure is theirs to see
        raise LawError(
            f"law: cannot load {name!r} from {point.value}: "
            f"{type(error).__name__}: {_one_line(error)}"
        ) from None
    if not isinstance(law, Law):
        raise LawError(
            f"law: entry point {name!r} ({point.value}) is a {type(law).__name__}, "
            "not a formation.laws.Law"
        )
    _try_out(name, law)
    return law


def law_errors(name: str) -> list[str]:
    """Config validation: [] if `name` resolves to a usable law, else its one problem."""
    try:
        law_by_name(name)
    except LawError as error:
        return [str(error)]
    return []


def _try_out(name: str, law: Law) -> None:
    """Call both functions on one agent and on a batch: a law that fails or returns the
    wrong shape is reported now, not in the middle of a run."""
    r_i = np.array([[0.9, 0.1], [1.2, -0.3]])
    r_j = np.array([[0.4, 0.8], [-0.2, 1.1]])
    for shape, args in (
        ((2,), (r_i[0], r_j[0], 1.0, 1.0, 0.43)),
        ((2, 2), (r_i, r_j, np.ones(2), np.ones(2), np.full(2, 0.43))),
    ):
        for part, call in (
            ("distance", lambda a=args: law.distance(a[0], a[2], 1.0)),
            ("triangle", lambda a=args: law.triangle(*a, 20.0, 1.0)),
        ):
            try:
                u = np.asarray(call(), dtype=float)
            except Exception as error:
                raise LawError(
                    f"law: {name!r}: its {part} function fails on inputs of shape "
                    f"{shape}: {type(error).__name__}: {_one_line(error)}"
                ) from None
            if u.shape != shape:
                raise LawError(
                    f"law: {name!r}: its {part} function returns shape {u.shape} "
                    f"for inputs of shape {shape} (expected the same shape)"
                )


def _one_line(error: Exception) -> str:
    return " ".join(str(error).split())
