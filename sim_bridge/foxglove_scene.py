"""The `/scene` topic: a `foxglove.SceneUpdate` (JSON encoding) of the formation.

One entity, `formation`, in frame `world`: a sphere and a label per agent, the
graph's edges as line lists (green within tolerance, grey otherwise), and the
cliques as filled triangles, blue when their signed area has the target's sign
and red when flipped. The JSON Schema below is the subset of Foxglove's
published `foxglove.SceneUpdate` schema that these messages use, inlined
(no `$ref`) the way Foxglove publishes its own.
"""

from __future__ import annotations

import json

import numpy as np

from swarm.formation.graph import Formation
from swarm.formation.metrics import EDGE_TOL, clique_areas, edge_errors
from swarm.sim_bridge.scene_bodies import COLLISION, OBSTACLE, layer_for

SCHEMA_NAME = "foxglove.SceneUpdate"

LINE_LIST = 2

AGENT = {"r": 0.93, "g": 0.93, "b": 0.95, "a": 1.0}
LEADER = {"r": 1.0, "g": 0.75, "b": 0.1, "a": 1.0}
EDGE_OK = {"r": 0.2, "g": 0.8, "b": 0.3, "a": 1.0}
EDGE_OFF = {"r": 0.6, "g": 0.6, "b": 0.6, "a": 1.0}
RIGHT_SIDE = {"r": 0.2, "g": 0.45, "b": 0.95, "a": 0.35}
FLIPPED = {"r": 0.95, "g": 0.15, "b": 0.15, "a": 0.55}
TEXT = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}
HEADING = {"r": 1.0, "g": 0.45, "b": 0.0, "a": 1.0}
# peer mode: each agent-to-agent link by its delivery ratio since the last scene
PEER_LINKS = (
    (0.9, {"r": 0.1, "g": 0.85, "b": 0.95, "a": 0.8}),  # >= 90 % delivered: cyan
    (0.5, {"r": 1.0, "g": 0.8, "b": 0.1, "a": 0.8}),  # >= 50 %: amber
    (-1.0, {"r": 0.9, "g": 0.1, "b": 0.6, "a": 0.8}),  # less, or nothing sent: magenta
)


def _json(value) -> str:
    return json.dumps(value, separators=(",", ":"))


# The message is assembled from JSON text fragments: the structure is fixed per
# formation, only coordinates and colours change, and this is ~7x cheaper than
# building and encoding nested dicts. Coordinates are written to 0.1 mm.
_POINT = '{"x":%.4f,"y":%.4f,"z":%s}'
_IDENTITY = '{"position":{"x":0,"y":0,"z":0},"orientation":{"x":0,"y":0,"z":0,"w":1}}'
_LINES = (
    '{"type":%d,"pose":%s,"thickness":3,"scale_invariant":true,"points":[%%s],"color":%%s,'
    '"colors":[],"indices":[]}' % (LINE_LIST, _IDENTITY)
)
_TRIANGLES = '{"pose":%s,"points":[%%s],"color":%%s,"colors":[],"indices":[]}' % _IDENTITY


class SceneEncoder:
    """Turns positions (n, 2) at plant time t into `foxglove.SceneUpdate` JSON text.

    One entity, `formation`, in frame `world`.
    """

    def __init__(self, formation: Formation, tol: float = EDGE_TOL):
        self.formation = formation
        self.tol = tol
        size = 0.12 * formation.config.d
        self._label_offset = size
        leader = next(a for a, role in formation.roles.items() if role.kind == "leader")
        box = _json({"x": size, "y": size, "z": size})
        # bodies at their size, red while they overlap (sim_bridge/scene_bodies.py); or None
        self._bodies = layer_for(formation)
        sizes = [
            box if self._bodies is None else self._bodies.sphere_size(index, size)
            for index in range(formation.n)
        ]
        # each sphere and label is its agent's point between fixed text
        self._spheres = [
            (
                '{"pose":{"position":',
                ',"orientation":{"x":0,"y":0,"z":0,"w":1}},"size":'
                + sizes[index]
                + ',"color":'
                + _json(LEADER if a == leader else AGENT)
                + "}",
            )
            for index, a in enumerate(formation.ids)
        ]
        if self._bodies is not None:
            self._hit_spheres = [
                (head, tail.rsplit(',"color":', 1)[0] + ',"color":' + _json(COLLISION) + "}")
                for head, tail in self._spheres
            ]
        self._texts = [
            (
                '{"pose":{"position":',
                ',"orientation":{"x":0,"y":0,"z":0,"w":1}},"billboard":true,"font_size":14,'
                '"scale_invariant":true,"color":' + _json(TEXT) + ',"text":"%d"}' % a,
            )
            for a in formation.ids
        ]
        self._edge_ends = [(a - 1, b - 1) for a, b in formation.edges]
        self._corners = [tuple(a - 1 for a in clique) for clique in formation.cliques]
        self._colours = {
            name: _json(colour)
            for name, colour in (
                ("ok", EDGE_OK),
                ("off", EDGE_OFF),
                ("right", RIGHT_SIDE),
                ("flipped", FLIPPED),
            )
        }

    def __call__(
        self, t: float, positions: np.ndarray, headings=None, links=None, marks=None
    ) -> str | None:
        """The JSON text, or None if a position is not finite (nothing sensible to draw).

        With `headings` (rad, one per agent: unicycles) each agent also gets an orange
        line along its heading. With `links` (peer mode: a callable giving each
        agent-to-agent link as (sender, receiver, delivery ratio or None)) each link is a
        line a little above the edges, coloured by its delivery ratio (`PEER_LINKS`).
        With `marks` (the live view's `sim_bridge.scene_events.EventMarks`) the scenario's
        events are written beside the agents they touch.
        """
        p = np.asarray(positions, dtype=float)
        if not np.isfinite(p).all():
            return None
        xy = p.tolist()
        nanoseconds = max(0, int(round(t * 1e9)))
        # every point is formatted once per agent, then only joined
        on_ground = [_POINT % (x, y, "0") for x, y in xy]
        below = [_POINT % (x, y, "-0.01") for x, y in xy]
        lift = self._label_offset
        labelled = [_POINT % (x, y + lift, "0.05") for x, y in xy]
        templates, extra_texts = self._spheres, []
        if self._bodies is not None:
            hit, pairs = self._bodies.overlaps(p)
            templates = [
                self._hit_spheres[i] if i in hit else template
                for i, template in enumerate(self._spheres)
            ]
            extra_texts = self._bodies.collision_texts(p, pairs, _json(TEXT))
        if marks is not None:
            extra_texts = extra_texts + marks.texts(p)
        spheres = ",".join(
            [head + point + tail for (head, tail), point in zip(templates, on_ground)]
            + ([] if self._bodies is None else self._bodies.obstacle_spheres())
        )
        texts = ",".join(
            [head + point + tail for (head, tail), point in zip(self._texts, labelled)]
            + extra_texts
        )

        within = (edge_errors(self.formation, p) <= self.tol).tolist()
        lines = []
        for name, wanted in (("ok", True), ("off", False)):
            points = [
                on_ground[end]
                for ends, ok in zip(self._edge_ends, within)
                if ok == wanted
                for end in ends
            ]
            if points:
                lines.append(_LINES % (",".join(points), self._colours[name]))
        if self._bodies is not None:
            for outline in self._bodies.obstacle_points():
                lines.append(_LINES % (",".join(outline), _json(OBSTACLE)))
        if headings is not None:
            length = 3.0 * self._label_offset
            tips = p + length * np.stack([np.cos(headings), np.sin(headings)], -1)
            points = [
                point + "," + _POINT % (x, y, "0")
                for point, (x, y) in zip(on_ground, tips.tolist())
            ]
            lines.append(_LINES % (",".join(points), _json(HEADING)))
        if links is not None:
            lines += self._peer_lines(xy, links())

        right_side = (clique_areas(self.formation, p) > 0).tolist()
        triangles = []
        for name, wanted in (("right", True), ("flipped", False)):
            points = [
                below[corner]
                for corners, ok in zip(self._corners, right_side)
                if ok == wanted
                for corner in corners
            ]
            if points:
                triangles.append(_TRIANGLES % (",".join(points), self._colours[name]))

        return (
            '{"deletions":[],"entities":[{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"world","id":"formation",'
            '"lifetime":{"sec":0,"nsec":0},"frame_locked":false,"metadata":[],"arrows":[],"cubes":[],'
            '"spheres":[%s],"cylinders":[],"lines":[%s],"triangles":[%s],"texts":[%s],"models":[]}]}'
            % (
                nanoseconds // 1_000_000_000,
                nanoseconds % 1_000_000_000,
                spheres,
                ",".join(lines),
                ",".join(triangles),
                texts,
            )
        )

    @staticmethod
    def _peer_lines(xy, links) -> list[str]:
        groups: list[list[str]] = [[] for _ in PEER_LINKS]
        for sender, receiver, ratio in links:
            value = -1.0 if ratio is None else ratio
            group = next(i for i, (floor, _) in enumerate(PEER_LINKS) if value >= floor)
            for agent in (sender, receiver):
                x, y = xy[agent - 1]
                groups[group].append(_POINT % (x, y, "0.02"))
        return [
            _LINES % (",".join(points), _json(colour))
            for points, (_, colour) in zip(groups, PEER_LINKS)
            if points
        ]


# ---- JSON Schema (the subset of foxglove.SceneUpdate used above) -------------------------------


def _object(title: str, properties: dict, required: list[str] | None = None) -> dict:
    return {
        "title": title,
        "type": "object",
        "properties": properties,
        "required": list(properties) if required is None else required,
    }


def _numbers(*names: str) -> dict:
    return {name: {"type": "number"} for name in names}


def _time(title: str, signed: bool = False) -> dict:
    sec = {"type": "integer"} if signed else {"type": "integer", "minimum": 0}
    return {
        "type": "object",
        "title": title,
        "properties": {"sec": sec, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
    }


def _color() -> dict:
    return _object("foxglove.Color", _numbers("r", "g", "b", "a"))


def _vector3() -> dict:
    return _object("foxglove.Vector3", _numbers("x", "y", "z"))


def _point3() -> dict:
    return _object("foxglove.Point3", _numbers("x", "y", "z"))


def _pose_schema() -> dict:
    return _object(
        "foxglove.Pose",
        {
            "position": _vector3(),
            "orientation": _object("foxglove.Quaternion", _numbers("x", "y", "z", "w")),
        },
    )


def _array(items: dict) -> dict:
    return {"type": "array", "items": items}


def _indices() -> dict:
    return _array({"type": "integer", "minimum": 0})


def _scene_update_schema() -> dict:
    sphere = _object(
        "foxglove.SpherePrimitive", {"pose": _pose_schema(), "size": _vector3(), "color": _color()}
    )
    line = _object(
        "foxglove.LinePrimitive",
        {
            "type": {
                "title": "foxglove.LineType",
                "oneOf": [
                    {"title": "LINE_STRIP", "const": 0},
                    {"title": "LINE_LOOP", "const": 1},
                    {"title": "LINE_LIST", "const": 2},
                ],
            },
            "pose": _pose_schema(),
            "thickness": {"type": "number", "minimum": 0},
            "scale_invariant": {"type": "boolean"},
            "points": _array(_point3()),
            "color": _color(),
            "colors": _array(_color()),
            "indices": _indices(),
        },
    )
    triangles = _object(
        "foxglove.TriangleListPrimitive",
        {
            "pose": _pose_schema(),
            "points": _array(_point3()),
            "color": _color(),
            "colors": _array(_color()),
            "indices": _indices(),
        },
    )
    text = _object(
        "foxglove.TextPrimitive",
        {
            "pose": _pose_schema(),
            "billboard": {"type": "boolean"},
            "font_size": {"type": "number"},
            "scale_invariant": {"type": "boolean"},
            "color": _color(),
            "text": {"type": "string"},
        },
    )
    key_value = _object(
        "foxglove.KeyValuePair", {"key": {"type": "string"}, "value": {"type": "string"}}
    )
    # Primitive kinds this recorder never emits stay as always-empty arrays.
    unused = {"type": "array", "maxItems": 0}
    entity = _object(
        "foxglove.SceneEntity",
        {
            "timestamp": _time("time"),
            "frame_id": {"type": "string"},
            "id": {"type": "string"},
            "lifetime": _time("duration", signed=True),
            "frame_locked": {"type": "boolean"},
            "metadata": _array(key_value),
            "arrows": unused,
            "cubes": unused,
            "spheres": _array(sphere),
            "cylinders": unused,
            "lines": _array(line),
            "triangles": _array(triangles),
            "texts": _array(text),
            "models": unused,
        },
    )
    deletion = _object(
        "foxglove.SceneEntityDeletion",
        {
            "timestamp": _time("time"),
            "type": {
                "title": "foxglove.SceneEntityDeletionType",
                "oneOf": [{"title": "MATCHING_ID", "const": 0}, {"title": "ALL", "const": 1}],
            },
            "id": {"type": "string"},
        },
    )
    schema = _object(SCHEMA_NAME, {"deletions": _array(deletion), "entities": _array(entity)})
    schema["description"] = "An update to the entities displayed in a 3D scene"
    return schema


SCENE_UPDATE_SCHEMA = _scene_update_schema()
