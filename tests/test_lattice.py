"""Triangular-lattice formations: valid Henneberg sequences of any size, both shapes."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.formation.config import load_config, parse_config
from swarm.formation.errors import ConfigError
from swarm.formation.graph import Formation, signed_area
from swarm.formation.lattice import config_yaml, lattice_config, lattice_positions
from swarm.formation.simulate import simulate


def aligned(points: np.ndarray) -> np.ndarray:
    """Move agent 1 to the origin and agent 2 onto +x (the equilateral target's frame)."""
    v = points[1] - points[0]
    c, s = v / np.linalg.norm(v)
    return (points - points[0]) @ np.array([[c, -s], [s, c]])


@pytest.mark.parametrize("shape", ["hex", "strip"])
@pytest.mark.parametrize("n", [3, 4, 5, 7, 8, 19, 20, 37, 100, 331])
def test_a_lattice_config_is_a_valid_henneberg_sequence_on_the_lattice(shape, n):
    document = lattice_config(n, shape)
    config = parse_config(document)  # raises on any structural problem
    formation = Formation(config)
    assert formation.n == n
    positions = np.array(lattice_positions(n, shape))
    # the target built from the sequence alone is the lattice itself
    assert np.allclose(aligned(positions), formation.target, atol=1e-9)
    # every triangle counter-clockwise as written, every edge of length d
    for i, j, k in config.triangles:
        assert signed_area(*(positions[a - 1] for a in (i, j, k))) > 0
    assert np.allclose(formation.edge_lengths, 1.0)
    # the graph is the whole lattice: every pair of neighbours is an edge
    gaps = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    neighbours = np.argwhere(np.triu(np.isclose(gaps, 1.0), 1)) + 1
    assert {tuple(e) for e in neighbours.tolist()} == set(formation.edges)


def test_a_hexagonal_patch_fills_rings_around_its_leader():
    positions = np.array(lattice_positions(37, "hex"))  # rings 0..3, complete
    assert np.allclose(positions[0], 0)
    radius = np.linalg.norm(positions, axis=-1)
    assert radius.max() == pytest.approx(3.0)
    assert len(Formation(parse_config(lattice_config(37, "hex"))).cliques) == 54  # 6 * 3^2


def test_a_strip_is_a_band_of_the_asked_height():
    positions = np.array(lattice_positions(40, "strip", rows=4))
    heights = np.unique(np.round(positions[:, 1] / (np.sqrt(3) / 2)).astype(int))
    assert heights.tolist() == [0, 1, 2, 3]
    assert parse_config(lattice_config(40, "strip", rows=4))


@pytest.mark.slow
def test_ten_thousand_agent_lattices_generate_and_validate():
    for shape in ("hex", "strip"):
        formation = Formation(parse_config(lattice_config(10_000, shape)))
        assert formation.n == 10_000
        assert all(formation.clique_areas > 0)


def test_the_coincidence_check_covers_large_formations():
    """The old pairwise check skipped formations above 3,000 agents."""
    document = lattice_config(4000, "hex")
    document["triangles"].append([1, 2, 4001])  # lands exactly on agent 3
    with pytest.raises(ConfigError) as caught:
        parse_config(document)
    assert caught.value.lines == ["target: agents 3 and 4001 coincide"]


def test_close_points_are_found_across_grid_cells():
    from swarm.formation.graph import coinciding_pair

    points = np.array([[5.0, 5.0], [0.99, 2.0], [3.0, 0.0], [1.01, 2.0]])  # 1 and 3 straddle x = 1
    assert coinciding_pair(points, tol=1.0) == (1, 3)
    assert coinciding_pair(points, tol=0.01) is None
    assert (
        coinciding_pair(np.array([[0.0, 0.0], [0.8, 0.8]]), tol=1.0) is None
    )  # neighbouring cells, too far


def test_the_yaml_round_trips(tmp_path):
    document = lattice_config(50, "hex", d=2.5, K=7.0)
    path = tmp_path / "lattice.yaml"
    path.write_text(config_yaml(document))
    config = load_config(path)
    assert config.d == 2.5 and config.K == 7.0 and config.name == "lattice-hex-50"
    assert [list(t) for t in config.triangles] == document["triangles"]
    assert [list(e) for e in config.extra_edges] == document["extra_edges"]


@pytest.mark.slow
@pytest.mark.parametrize("shape", ["hex", "strip"])
def test_a_small_lattice_converges_from_random_starts(shape):
    formation = Formation(parse_config(lattice_config(19, shape)))
    result = simulate(formation, formation.initial_positions(10, seed=1), 60.0)
    assert result.converged.all()
    assert result.flipped_triangles == [[]] * 10


@pytest.mark.parametrize(
    "n, shape, rows, message",
    [
        (2, "hex", 2, "at least 3 agents"),
        (10, "star", 2, "unknown lattice shape"),
        (10, "strip", 1, "at least 2 rows"),
    ],
)
def test_impossible_lattices_are_refused(n, shape, rows, message):
    with pytest.raises(ValueError, match=message):
        lattice_config(n, shape, rows=rows)
