"""A user's laws for tests: a module and a dist-info declaring `swarm.laws` entry points,
written under a temporary directory that goes on sys.path or PYTHONPATH (nothing is
installed anywhere else)."""

from __future__ import annotations

from pathlib import Path

LAW_MODULE = """
import numpy as np
from swarm.formation.law import distance_law, triangle_law
from swarm.formation.laws import Law

def _distance(r_i, d, kappa):
    return 0.5 * distance_law(r_i, d, kappa)

def _triangle(r_i, r_j, d_ki, d_kj, area, K, kappa):
    # half the paper's gradient: a slower law with the same equilibria
    e_i = np.sum(r_i * r_i, axis=-1) - np.square(d_ki)
    e_j = np.sum(r_j * r_j, axis=-1) - np.square(d_kj)
    z = 0.5 * (r_i[..., 0] * r_j[..., 1] - r_i[..., 1] * r_j[..., 0]) - area
    w = r_j - r_i
    jw = np.stack([-w[..., 1], w[..., 0]], axis=-1)
    u = e_i[..., None] * r_i + e_j[..., None] * r_j - (0.5 * K * z)[..., None] * jw
    return 0.5 * kappa * u

slow = Law(distance=_distance, triangle=_triangle)
not_a_law = 42
wrong_shape = Law(distance=distance_law, triangle=lambda r_i, r_j, *rest: r_i[..., 0])
# the paper's law steering to the mirror image: agents that run it end flipped
mirrored = Law(distance=distance_law,
               triangle=lambda r_i, r_j, d_ki, d_kj, area, K, kappa:
               triangle_law(r_i, r_j, d_ki, d_kj, -area, K, kappa))
"""


def install_laws(root: Path, **points: str) -> Path:
    """A module `tmp_laws` and a dist-info declaring `points` (name -> object) in group
    swarm.laws under `root`; nothing is installed anywhere else."""
    (root / "tmp_laws.py").write_text(LAW_MODULE)
    info = root / "tmp_laws-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: tmp-laws\nVersion: 0.1\n")
    lines = [f"{name} = {target}" for name, target in points.items()]
    (info / "entry_points.txt").write_text("[swarm.laws]\n" + "\n".join(lines) + "\n")
    return root
