"""swarm.formation.certify: every equilibrium of a pinned triangle, and the thresholds over K."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from swarm.formation.certify import (
    PinnedTriangle,
    bound_radius,
    certify,
    cross_check,
    equilibria,
    pinned_triangles,
    threshold_map,
    thresholds,
)
from swarm.formation.config import load_config
from swarm.formation.graph import Formation
from swarm.formation.law import triangle_law

ROOT = Path(__file__).resolve().parents[1]
SQRT3 = math.sqrt(3)
K_SAFE_EQUILATERAL = 2 * SQRT3 - 2


def equilateral(d: float) -> PinnedTriangle:
    a = d / 2
    return PinnedTriangle.from_apex(0.0, SQRT3, half_base=a)


@pytest.mark.slow
@pytest.mark.parametrize("d", [1.0, 2.0, 7.5])
def test_equilateral_thresholds_are_the_papers_three_halves_and_two_root_three_minus_two(d):
    th = thresholds(equilateral(d))
    assert th.K_unique == pytest.approx(1.5, abs=1e-6)
    assert th.K_safe == pytest.approx(K_SAFE_EQUILATERAL, abs=1e-6)
    assert th.single_crossing == {"unique": True, "safe": True}
    assert th.unique_intervals == [(th.K_unique, math.inf)]


def test_the_paper_fig1_formation_is_certified_at_its_K_20():
    formation = Formation(load_config(ROOT / "configs" / "paper-fig1.yaml"))
    certificate = certify(formation)
    assert certificate.ok and certificate.K == 20
    assert len(certificate.triangles) == 8
    for report in certificate.triangles:
        assert report.thresholds.K_unique == pytest.approx(1.5, abs=1e-6)
        assert report.thresholds.K_safe == pytest.approx(K_SAFE_EQUILATERAL, abs=1e-6)
        (only,) = report.equilibria
        assert only.correct and only.kind == "stable"
        assert only.world == pytest.approx(
            tuple(formation.target[report.triangle.triangle[2] - 1]), abs=1e-9
        )


def hessian_paper(x, y, a, K):
    """The paper's Hessian (eq. Hessian in the proof of Theorem 2)."""
    return np.array(
        [
            [6 * x * x + 2 * y * y - 2 * a * a, 4 * x * y],
            [4 * x * y, 6 * y * y + 2 * x * x - 6 * a * a + K * a * a],
        ]
    )


@pytest.mark.parametrize("d", [1.0, 2.0])
@pytest.mark.parametrize("K", [0.6, 1.0, 1.4, 1.47, 1.5 - 1e-4, 1.6, 20.0])
def test_equilibria_and_their_kinds_match_the_proof_of_theorem_2(d, K):
    a = d / 2
    found = equilibria(equilateral(d), K)
    expected = [((0.0, SQRT3 * a), "stable")]  # p_a
    if K < 1.5:
        root = math.sqrt(0.75 - K / 2)
        h = 0.5 - K / 2 + math.sqrt(9 / 4 - 3 * K / 2)
        expected.append(
            ((0.0, (-root - SQRT3 / 2) * a), "stable" if K < K_SAFE_EQUILATERAL else "saddle")
        )  # p_b
        expected.append(((0.0, (root - SQRT3 / 2) * a), "unstable"))  # p_c
        eig_b = sorted([2 * a * a * h, 2 * a * a * (3 * h + K / 2)])
    if K < K_SAFE_EQUILATERAL:  # p_d on the circle x^2 + y^2 = a^2
        y = SQRT3 * K * a / (K - 4)
        x = math.sqrt(a * a - y * y)
        expected += [((-x, y), "saddle"), ((x, y), "saddle")]
    assert len(found) == len(expected)
    for position, kind in expected:
        (match,) = [e for e in found if np.allclose(e.position, position, atol=1e-9)]
        assert match.kind == kind
        paper = np.linalg.eigvalsh(hessian_paper(*position, a, K))
        assert match.eigenvalues == pytest.approx(tuple(paper), abs=1e-9)
        if K < 1.5 and position[1] < (-SQRT3 / 2) * a - 1e-12 and position[0] == 0:
            assert match.eigenvalues == pytest.approx(tuple(eig_b), abs=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("h", [0.5, 1.0, 1.5, SQRT3, 2.5, 5.0])
def test_isosceles_thresholds_follow_the_closed_forms_derived_in_docs_certify(h):
    th = thresholds(PinnedTriangle.from_apex(0.0, h))
    assert th.K_unique == pytest.approx(h * h / 2, rel=1e-7)
    if h * h >= 8 / 3:
        s = math.sqrt(h * h - 2)
        assert th.K_safe == pytest.approx(4 * s / (h + s), rel=1e-7)
    else:
        assert th.K_safe == pytest.approx(h * h / 2, rel=1e-7)


def test_the_count_of_equilibria_flips_within_a_millionth_of_each_equilateral_threshold():
    t = equilateral(1.0)
    assert len(equilibria(t, 1.5 - 1e-6)) == 3
    assert len(equilibria(t, 1.5 + 1e-6)) == 1
    below = [e.kind for e in equilibria(t, K_SAFE_EQUILATERAL - 1e-6) if not e.correct]
    above = [e.kind for e in equilibria(t, K_SAFE_EQUILATERAL + 1e-6) if not e.correct]
    assert sorted(below) == ["saddle", "saddle", "stable", "unstable"]
    assert sorted(above) == ["saddle", "unstable"]


def field_residual(t: PinnedTriangle, position, K) -> float:
    p = np.asarray(position, float)
    a = t.half_base
    u = triangle_law(np.array([-a, 0.0]) - p, np.array([a, 0.0]) - p, t.d_ki, t.d_kj, t.area, K)
    return float(np.linalg.norm(u))


def random_shapes(count: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield (
            PinnedTriangle.from_apex(
                rng.uniform(-4.5, 4.5),
                10 ** rng.uniform(-1.3, 0.7),
                half_base=10 ** rng.uniform(-0.5, 0.5),
            ),
            10 ** rng.uniform(-2.5, 2.5),
        )


def test_every_equilibrium_is_a_zero_of_the_real_law_inside_the_proven_radius():
    for t, K in random_shapes(60, seed=3):
        R = bound_radius(t, K)
        for e in equilibria(t, K):
            r = max(t.half_base, math.hypot(*e.position))
            scale = r**3 + (1 + K) * t.half_base**2 * r  # the size of the terms of the law
            assert math.hypot(*e.position) <= R
            assert field_residual(t, e.position, K) <= 1e-9 * scale


def test_a_dense_newton_search_finds_nothing_the_algebraic_solve_missed():
    for t, K in random_shapes(40, seed=7):
        check = cross_check(t, K, rings=12, spokes=24)
        assert check["missed"] == 0 and check["outside_radius"] == 0, (t, K, check)
        assert check["dense_found"] >= 1


def test_equilibria_are_mapped_back_to_the_config_frame():
    from test_certify_evidence import shapes_formation

    formation = shapes_formation()
    for t in pinned_triangles(formation):
        correct = next(e for e in equilibria(t, 0.7) if e.correct)
        assert correct.world == pytest.approx(tuple(formation.target[t.triangle[2] - 1]), abs=1e-9)


@pytest.mark.slow
def test_the_shape_map_agrees_with_the_per_triangle_thresholds():
    xs = np.array([-3.5, -1.0, 0.0, 1.8])
    ys = np.array([0.6, SQRT3, 3.0])
    K_unique, K_safe = threshold_map(xs, ys)
    for row, y in enumerate(ys):
        for col, x in enumerate(xs):
            th = thresholds(PinnedTriangle.from_apex(x, y))
            for mapped, exact in ((K_unique[row, col], th.K_unique), (K_safe[row, col], th.K_safe)):
                if math.isinf(exact):
                    assert math.isinf(mapped)
                else:
                    assert mapped == pytest.approx(exact, rel=1e-6)
    assert K_unique[1, 2] == pytest.approx(1.5, abs=1e-6)
    assert math.isinf(K_safe[0, 0])  # |x| > 2 sqrt 2


def test_a_clockwise_apex_is_refused():
    with pytest.raises(ValueError):
        PinnedTriangle.from_apex(0.0, -1.0)


@pytest.mark.slow
def test_thresholds_of_many_triangles_at_once_equal_those_one_at_a_time():
    from swarm.formation.certify import thresholds_many

    triangles = [
        PinnedTriangle.from_apex(x, y)
        for x, y in ((0.0, SQRT3), (3.5, 1.0), (1.8, 0.6), (0.3, 0.01))
    ]
    assert thresholds_many(triangles) == [thresholds(t) for t in triangles]
