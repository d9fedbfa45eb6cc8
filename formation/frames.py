"""Each agent's own frame: a fixed random rotation per agent, seeded per run.

One owner for the bridge's sensors (`sim_bridge.sensors`) and the offline twin
(`formation.twin`).
"""

from __future__ import annotations

import numpy as np

ROTATION_STREAM = (
    0x5E7507  # keeps the rotations' random stream apart from others drawn from the seed
)


def frame_angles(n: int, seed: int) -> np.ndarray:
    """Each agent's frame angle (rad, world -> agent is a rotation by -angle)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed & 0xFFFFFFFF, ROTATION_STREAM]))
    return rng.uniform(0.0, 2.0 * np.pi, n)
