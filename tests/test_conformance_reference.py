"""The conformance kit's reference and scripted measurements (no processes)."""

from __future__ import annotations

import math

from harness import CONFIGS
from swarm.agent.law import make_local_law
from swarm.formation.config import load_config
from swarm.formation.graph import Formation
from swarm.tools.conformance.reference import Measurements, Reference, close, rotate


def test_the_reference_is_the_paper_law_of_each_role_and_the_scripted_areas_are_as_stated():
    formation = Formation(load_config(CONFIGS / "paper-fig1.yaml"))
    config = formation.config
    for agent in formation.ids:
        reference = Reference(formation, agent)
        role = formation.roles[agent]
        ours = make_local_law(role, config.K, config.kappa, config.v_max)
        scripted = Measurements(reference, seed=agent)
        for _ in range(20):
            rel = scripted.on_target_area()
            assert set(rel) == set(role.parents)
            assert reference.area_term(rel) < 1e-12
            assert close(ours(rel), reference.command(rel))
            if role.kind == "triangle":
                off = scripted.off_target_area()
                assert reference.area_term(off) > 0.2 * role.area
                assert close(ours(off), reference.command(off))
                flipped = make_local_law(role, -config.K, config.kappa, config.v_max)
                assert not close(flipped(off), reference.command(off))  # law-area can tell the sign


def test_the_reference_law_turns_with_the_frame():
    formation = Formation(load_config(CONFIGS / "triangle.yaml"))
    reference = Reference(formation, 3)
    rel = Measurements(reference, seed=1).on_target_area()
    angle = 2.0
    turned = {nb: rotate(v, -angle) for nb, v in rel.items()}
    assert close(reference.command(turned), rotate(reference.command(rel), -angle))
    assert not close(reference.command(turned), reference.command(rel))
    assert math.isclose(math.hypot(*reference.command(turned)), math.hypot(*reference.command(rel)))


def test_the_reference_follows_the_configs_law():
    from swarm.formation.laws import law_by_name

    paper = Reference(Formation(load_config(CONFIGS / "paper-fig1.yaml")), 4)
    baseline = Reference(Formation(load_config(CONFIGS / "paper-fig1-distance-only.yaml")), 4)
    rel = {paper.parents[0]: (0.7, 0.0), paper.parents[1]: (0.2, 0.6)}
    config = baseline.config
    expected = law_by_name("distance_only").local(
        baseline.role, config.K, config.kappa, config.v_max
    )(rel)
    assert baseline.command(rel) == tuple(float(x) for x in expected)
    assert paper.area_term(rel) > 0.1  # off its area, so the two laws must differ here
    assert baseline.command(rel) != paper.command(rel)
