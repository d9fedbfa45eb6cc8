"""Bodies and obstacles in the `/scene` (sim_bridge/foxglove_scene.py): each agent drawn at
its body's size, red while it overlaps another body or an obstacle, with a label at the
contact; obstacles in grey (discs flat on the ground, polygons as outlines).

A collision between two scene frames (the scene is drawn at `scene_hz`) is in the verdict
(formation/bodies.py), which follows the motion between samples; the scene shows what
overlaps at the frames it draws.
"""

from __future__ import annotations

import json

import numpy as np

from swarm.formation.bodies import radii_of

COLLISION = {"r": 1.0, "g": 0.1, "b": 0.1, "a": 1.0}
OBSTACLE = {"r": 0.45, "g": 0.45, "b": 0.5, "a": 0.8}
_POINT = '{"x":%.4f,"y":%.4f,"z":%s}'
_POSE = '{"position":%s,"orientation":{"x":0,"y":0,"z":0,"w":1}}'


def _json(value) -> str:
    return json.dumps(value, separators=(",", ":"))


def layer_for(formation):
    """A BodyLayer if the config gives bodies or obstacles, else None (the scene as before)."""
    config = formation.config
    if getattr(config, "body", None) is None and not getattr(config, "obstacles", None):
        return None
    return BodyLayer(formation)


class BodyLayer:
    def __init__(self, formation):
        config = formation.config
        self.has_bodies = config.body is not None
        self.radii = radii_of(formation, config.body)
        self.ids = formation.ids
        self.a, self.b = np.triu_indices(formation.n, k=1)
        self.discs = [o.disc for o in config.obstacles if o.disc is not None]
        self.polygons = [np.asarray(o.polygon, float) for o in config.obstacles if o.polygon]
        self.hit_colour = _json(COLLISION)

    def sphere_size(self, index: int, default: float) -> str:
        """The sphere's size (its diameter) for agent `index`."""
        size = 2.0 * self.radii[index] if self.has_bodies else default
        return _json({"x": size, "y": size, "z": size})

    def overlaps(self, p: np.ndarray) -> tuple[set[int], list[tuple[int, int]]]:
        """Agent indices overlapping anything now, and the overlapping agent pairs (indices)."""
        hit: set[int] = set()
        pairs = []
        if self.has_bodies and len(self.a):
            gap = np.hypot(*(p[self.a] - p[self.b]).T) - (self.radii[self.a] + self.radii[self.b])
            for k in np.flatnonzero(gap < 0.0).tolist():
                pairs.append((int(self.a[k]), int(self.b[k])))
                hit.update(pairs[-1])
        for disc in self.discs:
            inside = np.hypot(*(p - np.asarray(disc.centre)).T) < disc.radius + self.radii
            hit.update(np.flatnonzero(inside).tolist())
        if self.polygons:
            from swarm.formation.bodies import polygon_approach

            for vertices in self.polygons:
                _, distance = polygon_approach(p, p, vertices)
                hit.update(np.flatnonzero(distance < self.radii).tolist())
        return hit, pairs

    def obstacle_spheres(self) -> list[str]:
        return [
            '{"pose":%s,"size":%s,"color":%s}'
            % (
                _POSE % (_POINT % (disc.centre[0], disc.centre[1], "-0.02")),
                _json({"x": 2 * disc.radius, "y": 2 * disc.radius, "z": 0.02}),
                _json(OBSTACLE),
            )
            for disc in self.discs
        ]

    def obstacle_points(self) -> list[list[str]]:
        """Each polygon's outline as the point pairs of a line list."""
        outlines = []
        for vertices in self.polygons:
            ends = zip(vertices.tolist(), np.roll(vertices, -1, axis=0).tolist())
            outlines.append([_POINT % (x, y, "0") for start, end in ends for x, y in (start, end)])
        return outlines

    def collision_texts(self, p: np.ndarray, pairs, text_colour: str) -> list[str]:
        return [
            '{"pose":%s,"billboard":true,"font_size":16,"scale_invariant":true,"color":%s,'
            '"text":"collision %d-%d"}'
            % (
                _POSE % (_POINT % (*((p[i] + p[j]) / 2).tolist(), "0.1")),
                self.hit_colour,
                self.ids[i],
                self.ids[j],
            )
            for i, j in pairs
        ]
