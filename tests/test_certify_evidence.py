"""Evidence for `swarm certify`: simulate agent k of non-equilateral triangles.

One formation config with `target:` holds the shapes below, each triangle over an edge
of the previous ones, at assorted sizes and orientations. For each triangle the two
parents are pinned at their target positions and agent k follows the real law
(`formation.law.triangle_law`) from a grid of starts. Just above the certified threshold
every start must end at the correct point. Just below it, some start must end at a
wrong stable point that certify listed.

Two integrators:
- the offline simulator (`formation.simulate`, DOPRI5 on the whole formation in real
  time), on the cases that settle within a short simulated time;
- a small RK4 loop in rescaled time for the full 20 x 20 grids of every shape. Each row
  runs in its own time: the field is divided by a positive bound on its local stiffness.
  That leaves every orbit unchanged and only sets the pace, so the slow low-K cases
  (the drift is about K times slower than the distance terms) stay cheap.
  Both must end every shared start at the same point.

A start has *settled* at stable point m when it lies within 0.02 a of m and V is below
the value at every saddle and maximum. V never increases along the flow, so the start
cannot leave that sublevel component, which holds m and no other critical point. A start
that never settles (e.g. at an equilibrium certify missed) fails the test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.formation.certify import PinnedTriangle, equilibria, pinned_triangles, thresholds
from swarm.formation.config import parse_config
from swarm.formation.graph import Formation
from swarm.formation.law import triangle_law, triangle_potential
from swarm.formation.simulate import simulate

# Target apex of each triangle in its pinned frame, in units of half its base:
# parents at (-1, 0) and (1, 0).
SHAPES = {
    "equilateral": (0.0, math.sqrt(3)),
    "obtuse": (1.8, 0.6),  # obtuse at parent j
    "flat": (0.2, 0.15),
    "off-centre": (2.5, 1.0),
    "far off-centre": (3.5, 1.0),  # |x| > 2 sqrt 2: safe only inside a window of K
    "tall": (0.0, 5.0),  # isosceles: K_safe from a pitchfork, well below K_unique
}
# (i, j, k) per shape, a Henneberg sequence: every new agent joins an existing edge.
TRIANGLES = [(1, 2, 3), (3, 2, 4), (1, 3, 5), (4, 2, 6), (2, 4, 7), (5, 3, 8)]


def apex_over(p_i, p_j, x: float, y: float) -> np.ndarray:
    """World position of the apex (x, y), given in units of half the base i -> j."""
    p_i, p_j = np.asarray(p_i, float), np.asarray(p_j, float)
    half = (p_j - p_i) / 2
    normal = np.array([-half[1], half[0]])
    return p_i + half + x * half + y * normal


def shapes_document(K: float = 1.0) -> dict:
    """A formation config (as parsed YAML) whose triangles have the SHAPES, in order."""
    target = {
        1: np.array([0.3, -0.2]),
        2: np.array([0.3, -0.2]) + 1.7 * np.array([np.cos(0.6), np.sin(0.6)]),
    }
    for (i, j, k), (x, y) in zip(TRIANGLES, SHAPES.values()):
        target[k] = apex_over(target[i], target[j], x, y)
    return {
        "name": "certify-shapes",
        "d": 1.0,
        "K": K,
        "triangles": [list(t) for t in TRIANGLES],
        "target": {a: [float(v) for v in p] for a, p in target.items()},
    }


def shapes_formation(K: float = 1.0) -> Formation:
    return Formation(parse_config(shapes_document(K)))


class Outcome:
    """Where each start settled: index into `stable`, or -1 if it did not settle."""

    def __init__(self, formation: Formation, triangle: PinnedTriangle, K: float):
        i, j, _ = triangle.triangle
        self.p_i, self.p_j = formation.target[i - 1], formation.target[j - 1]
        self.triangle, self.K = triangle, K
        found = equilibria(triangle, K)
        self.stable = [e for e in found if e.kind == "stable"]
        self.correct = next(n for n, e in enumerate(self.stable) if e.correct)
        self.minima = np.array([e.world for e in self.stable])
        self.barrier = min(
            (self.potential(np.array(e.world)) for e in found if e.kind != "stable"), default=np.inf
        )

    def potential(self, p):
        t = self.triangle
        return triangle_potential(
            self.p_i, self.p_j, p, 2 * t.half_base, t.d_kj, t.d_ki, t.area, self.K
        )

    def label(self, p: np.ndarray) -> np.ndarray:
        """Settled: within 0.02 a of a stable point and below every saddle and maximum."""
        gaps = np.linalg.norm(p[:, None, :] - self.minima[None], axis=-1)
        done = (gaps.min(axis=1) < 0.02 * self.triangle.half_base) & (
            self.potential(p) < self.barrier
        )
        return np.where(done, gaps.argmin(axis=1), -1)


def grid_starts(triangle: PinnedTriangle, side: int) -> np.ndarray:
    """A side x side grid over [-3a, 3a]^2 of the pinned frame, in world coordinates."""
    a = triangle.half_base
    ticks = (np.linspace(-3, 3, side) + 0.0137) * a  # off the symmetry axis x = 0
    return np.array([triangle.to_world((x, y)) for x in ticks for y in ticks])


def settle_rescaled(
    outcome: Outcome, starts: np.ndarray, dt: float = 2.0, max_steps: int = 20000
) -> np.ndarray:
    """Agent k's flow by RK4 in rescaled time, each start until it settles."""
    t, K = outcome.triangle, outcome.K
    a = t.half_base

    def field(p):
        r_i, r_j = outcome.p_i - p, outcome.p_j - p
        u = triangle_law(r_i, r_j, t.d_ki, t.d_kj, t.area, K)
        # A bound on the stiffness: spectral radius of the Hessian of V, plus a cap of
        # about one length a per unit of rescaled time.
        e = np.sum(r_i * r_i, -1) - t.d_ki**2 + np.sum(r_j * r_j, -1) - t.d_kj**2
        g = 0.5 * np.stack([-(r_j - r_i)[:, 1], (r_j - r_i)[:, 0]], -1)
        h11 = e + 2 * (r_i[:, 0] ** 2 + r_j[:, 0] ** 2) + K * g[:, 0] ** 2
        h22 = e + 2 * (r_i[:, 1] ** 2 + r_j[:, 1] ** 2) + K * g[:, 1] ** 2
        h12 = 2 * (r_i[:, 0] * r_i[:, 1] + r_j[:, 0] * r_j[:, 1]) + K * g[:, 0] * g[:, 1]
        rho = np.abs(h11 + h22) / 2 + np.hypot((h11 - h22) / 2, h12)
        pace = rho + np.linalg.norm(u, axis=-1) / a + 1e-2 * (1 + K) * a * a
        return u / pace[:, None]

    p = starts.copy()
    settled = np.full(len(p), -1)
    for _ in range(max_steps):
        active = np.flatnonzero(settled < 0)
        if not active.size:
            break
        q = p[active]
        k1 = field(q)
        k2 = field(q + dt / 2 * k1)
        k3 = field(q + dt / 2 * k2)
        k4 = field(q + dt * k3)
        p[active] = q = q + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        settled[active] = outcome.label(q)
    return settled


def settle_offline(
    formation: Formation, outcome: Outcome, starts: np.ndarray, t_end: float
) -> np.ndarray:
    """The offline simulator on the whole formation: every agent starts at its target
    except agent k, so the agents above k stay put (their law is zero there) and k moves
    with its parents pinned. Agents below k follow it, but never act on it."""
    k = outcome.triangle.triangle[2]
    initial = np.repeat(formation.target[None], len(starts), axis=0)
    initial[:, k - 1] = starts
    result = simulate(
        formation, initial, t_end, K=outcome.K, v_max=None, times=np.array([0.0, t_end])
    )
    return outcome.label(result.final_positions[:, k - 1])


@pytest.fixture(scope="module")
def formation():
    return shapes_formation()


@pytest.fixture(scope="module")
def pinned(formation):
    return dict(zip(SHAPES, pinned_triangles(formation)))


def test_the_shapes_config_realises_the_intended_apexes(pinned):
    for name, (x, y) in SHAPES.items():
        apex = pinned[name].apex / pinned[name].half_base
        assert apex == pytest.approx([x, y], abs=1e-9), name


@pytest.mark.slow
@pytest.mark.parametrize("name", ["obtuse", "flat", "off-centre", "tall"])
def test_agent_k_converges_from_every_start_above_K_safe_and_can_stick_below_it(
    formation, pinned, name
):
    triangle = pinned[name]
    th = thresholds(triangle)
    assert th.single_crossing["safe"] and math.isfinite(th.K_safe)
    starts = grid_starts(triangle, 20)

    above = Outcome(formation, triangle, 1.05 * th.K_safe)
    settled = settle_rescaled(above, starts)
    assert (settled >= 0).all(), f"{(settled < 0).sum()} starts never settled"
    assert len(above.stable) == 1 and (settled == above.correct).all()

    below = Outcome(formation, triangle, 0.95 * th.K_safe)
    settled = settle_rescaled(below, starts)
    assert (settled >= 0).all(), f"{(settled < 0).sum()} starts never settled"
    assert len(below.stable) == 2
    assert (settled != below.correct).any(), "no start reached the certified wrong stable point"


@pytest.mark.slow
def test_a_far_off_centre_triangle_is_safe_only_inside_a_window_of_gains(formation, pinned):
    triangle = pinned["far off-centre"]
    th = thresholds(triangle)
    assert math.isinf(th.K_safe) and not th.single_crossing["safe"]
    ((low, high),) = th.safe_intervals
    assert 0.03 < low < 0.04 and 20 < high < 25

    starts = grid_starts(triangle, 20)
    for K, every_start_correct in (
        (1.05 * low, True),
        (0.95 * high, True),
        (1.05 * high, False),
        (30.0, False),
    ):
        outcome = Outcome(formation, triangle, K)
        settled = settle_rescaled(outcome, starts)
        assert (settled >= 0).all(), f"K = {K}: {(settled < 0).sum()} starts never settled"
        assert (settled == outcome.correct).all() == every_start_correct, K
    settled = settle_rescaled(Outcome(formation, triangle, 0.95 * low), grid_starts(triangle, 12))
    assert (settled >= 0).all() and (
        settled != Outcome(formation, triangle, 0.95 * low).correct
    ).any()


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, factor, t_end",
    [
        ("obtuse", 1.05, 200.0),
        ("obtuse", 0.95, 200.0),
        ("tall", 1.05, 200.0),
        ("far off-centre", 0.95, 50.0),
        ("far off-centre", 1.05, 50.0),
    ],
)
def test_the_offline_simulator_ends_every_start_where_the_certificate_says(
    formation, pinned, name, factor, t_end
):
    triangle = pinned[name]
    th = thresholds(triangle)
    edge = (
        th.K_safe if math.isfinite(th.K_safe) else th.safe_intervals[-1][1]
    )  # window: its upper end
    K = factor * edge
    safe_side = (factor > 1) == math.isfinite(th.K_safe)
    outcome = Outcome(formation, triangle, K)
    starts = grid_starts(triangle, 12)

    offline = settle_offline(formation, outcome, starts, t_end)
    assert (offline >= 0).all(), f"{(offline < 0).sum()} starts had not settled by t = {t_end}"
    assert (offline == outcome.correct).all() == safe_side
    # the same start ends at the same point with the rescaled RK4 loop
    assert (offline == settle_rescaled(outcome, starts)).all()
