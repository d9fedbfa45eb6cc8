"""Topics of a run's MCAP recording and the JSON Schema of each (README "Recordings").

Every channel uses message encoding `json` and schema encoding `jsonschema`.
"""

from __future__ import annotations

STATE = "/state"
SCENE = "/scene"
STATUS = "/status"
FAULTS = "/faults"
EVENTS = "/events"
PLANT = "/plant"  # only with a `plant:` model other than single_integrator, or a disturbance

RUN_METADATA = "run"
VERDICT_METADATA = "verdict"
FORMAT = "swarm-recording/1"


def sense_topic(agent: int) -> str:
    return f"/agent/{agent}/sense"


def cmd_topic(agent: int) -> str:
    return f"/agent/{agent}/cmd"


_NUMBER = {"type": "number"}
_VECTOR = {"type": "array", "items": _NUMBER, "minItems": 2, "maxItems": 2}
_SECONDS_OR_NULL = {"type": ["number", "null"]}
_DELIVERY = {
    "sent_at": {"type": "number", "description": "plant time (s) the message was sent"},
    "delivered_at": {**_SECONDS_OR_NULL, "description": "plant time (s) it was delivered; null if dropped"},
    "age": {**_SECONDS_OR_NULL, "description": "delivered_at - sent_at (s); null if dropped"},
    "fault": {"type": ["string", "null"], "description": "the fault applied to this message, if any"},
}

STATE_SCHEMA = {
    "title": "swarm.State",
    "description": "Ground truth: every agent's position in the world frame at plant time t",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "plant time (s)"},
        "positions": {
            "type": "object",
            "patternProperties": {"^[1-9][0-9]*$": {"type": "array", "items": {"type": ["number", "null"]},
                                                     "minItems": 2, "maxItems": 2}},
            "additionalProperties": False,
        },
    },
    "required": ["t", "positions"],
    "additionalProperties": False,
}

SENSE_SCHEMA = {
    "title": "swarm.Sense",
    "description": "A measurement sent to an agent (its own rotated frame), with its delivery",
    "type": "object",
    "properties": {
        "v": {"type": "integer"},
        "seq": {"type": "integer"},
        "t": {"type": "number", "description": "plant time of the measurement (s)"},
        "rel": {"type": "object", "additionalProperties": _VECTOR,
                "description": "neighbour id -> [dx, dy] in the agent's frame"},
        "unseen": {"type": "array", "items": {"type": "integer"},
                   "description": "neighbours out of sensor range (only with sensing.range)"},
        "true_rel": {"type": "object", "additionalProperties": _VECTOR,
                     "description": "with a `sensing:` model: the true vectors, agent's frame"},
        **_DELIVERY,
    },
    "required": ["t", "sent_at", "delivered_at", "age", "fault"],
}

CMD_SCHEMA = {
    "title": "swarm.Cmd",
    "description": "A command sent by an agent (its own rotated frame), with its delivery",
    "type": "object",
    "properties": {
        "v": {"type": "integer"},
        "seq": {"type": "integer"},
        "t": {"type": "number"},
        "u": _VECTOR,
        "sense_seq": {"type": ["integer", "null"]},
        **_DELIVERY,
    },
    "required": ["t", "sent_at", "delivered_at", "age", "fault"],
}

STATUS_SCHEMA = {
    "title": "swarm.Status",
    "description": "An agent's loop statistics, as it published them",
    "type": "object",
    "properties": {
        "id": {"type": "integer"},
        "ticks": {"type": "integer"},
        "overruns": {"type": "integer"},
        "max_lateness_us": {"type": "number"},
        "stale_ticks": {"type": "integer"},
        "malformed": {"type": "integer"},
    },
}

FAULT_SCHEMA = {
    "title": "swarm.Fault",
    "description": "One applied fault: drop, delay, duplicate or outage",
    "type": "object",
    "properties": {
        "t": {"type": "number"},
        "kind": {"type": "string"},
        "agent": {"type": ["integer", "null"]},
        "direction": {"type": ["string", "null"], "description": "sense or cmd"},
        "seq": {"type": ["integer", "null"]},
    },
    "required": ["t", "kind"],
}

EVENT_SCHEMA = {
    "title": "swarm.Event",
    "description": "Run start and stop, agents joining and dying, falling behind real time",
    "type": "object",
    "properties": {
        "t": {"type": "number"},
        "kind": {"type": "string", "enum": ["joined", "died", "start", "stop", "falling_behind"]},
        "agent": {"type": ["integer", "null"]},
        "realtime": {"type": "object", "description": "falling_behind: the assessment so far "
                     "(docs/realtime.md)"},
    },
    "required": ["t", "kind"],
}

PLANT_SCHEMA = {
    "title": "swarm.Plant",
    "description": "The robots' state beyond /state's positions, at plant time t (docs/realism.md)",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "plant time (s)"},
        "model": {"type": "string",
                  "enum": ["single_integrator", "first_order", "double_integrator", "unicycle"]},
        "agents": {
            "type": "object",
            "patternProperties": {"^[1-9][0-9]*$": {
                "type": "object",
                "properties": {
                    "disturbance": {**_VECTOR, "description": "velocity added by the disturbance"},
                    "velocity": {**_VECTOR, "description": "lag models: the velocity"},
                    "heading": {"type": "number", "description": "unicycle: heading (rad, world)"},
                    "v": {"type": "number", "description": "unicycle: forward speed held"},
                    "w": {"type": "number", "description": "unicycle: turn rate held (rad/s)"},
                },
                "required": ["disturbance"],
            }},
            "additionalProperties": False,
        },
    },
    "required": ["t", "model", "agents"],
}
