"""Topics of a run's MCAP recording and the JSON Schema of each (docs/recordings.md).

Every channel uses message encoding `json` and schema encoding `jsonschema`.
"""

from __future__ import annotations

from swarm.runtime.schemas import recorded_schema

_VECTOR = {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2}

STATE = "/state"
SCENE = "/scene"
STATUS = "/status"
FAULTS = "/faults"
EVENTS = "/events"
PEER = "/peer"  # peer mode: every copy of every broadcast, with its delivery
PLANT = "/plant"  # only with a `plant:` model other than single_integrator, or a disturbance

RUN_METADATA = "run"
VERDICT_METADATA = "verdict"
FORMAT = "swarm-recording/1"


def sense_topic(agent: int) -> str:
    return f"/agent/{agent}/sense"


def cmd_topic(agent: int) -> str:
    return f"/agent/{agent}/cmd"


def loc_topic(agent: int) -> str:
    """Peer mode: the agent's own localisation, in place of its sense topic."""
    return f"/agent/{agent}/loc"


# The recorded wire messages embed the schemas generated from the message models
# (runtime/schemas.py); sense and cmd records carry their delivery fields as well.
STATE_SCHEMA = recorded_schema("state")
SENSE_SCHEMA = recorded_schema("sense")
CMD_SCHEMA = recorded_schema("cmd")
STATUS_SCHEMA = recorded_schema("status")
LOC_SCHEMA = recorded_schema("loc")
PEER_SCHEMA = recorded_schema("peer")

FAULT_SCHEMA = {
    "title": "swarm.Fault",
    "description": "One applied fault: drop, delay, duplicate or outage",
    "type": "object",
    "properties": {
        "t": {"type": "number"},
        "kind": {"type": "string"},
        "agent": {"type": ["integer", "null"]},
        "direction": {"type": ["string", "null"], "description": "sense, cmd or peer"},
        "from": {"type": "integer", "description": "peer faults: the sending agent"},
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
        "kind": {
            "type": "string",
            "enum": [
                "joined",
                "died",
                "start",
                "stop",
                "falling_behind",
                "gust_start",
                "gust_end",
                "fault_start",
                "fault_end",
                "blind_start",
                "blind_end",
                "waypoint",
                "agent_kill",
                "agent_stop",
                "agent_continue",
                "agent_start",
            ],
        },
        "agent": {"type": ["integer", "null"]},
        "index": {"type": "integer", "description": "scenario events: its index in `scenario:`"},
        "parents": {"type": "array", "description": "blind_start: the parents unseen"},
        "realtime": {
            "type": "object",
            "description": "falling_behind: the assessment so far (docs/realtime.md)",
        },
    },
    "required": ["t", "kind"],
}


def plant_schema() -> dict:
    """`/plant`'s schema: its `model` names and per-agent fields come from the plant models'
    registry (formation/plant_models.py), so a model added there is in it."""
    from swarm.formation.plant_models import known_plants, recorded_fields

    return {
        "title": "swarm.Plant",
        "description": "The robots' state beyond /state's positions, at plant time t "
        "(docs/realism.md)",
        "type": "object",
        "properties": {
            "t": {"type": "number", "description": "plant time (s)"},
            "model": {"type": "string", "enum": known_plants()},
            "agents": {
                "type": "object",
                "patternProperties": {
                    "^[1-9][0-9]*$": {
                        "type": "object",
                        "properties": {
                            "disturbance": {
                                **_VECTOR,
                                "description": "velocity added by the disturbance",
                            },
                            **recorded_fields(),
                        },
                        "required": ["disturbance"],
                    }
                },
                "additionalProperties": False,
            },
        },
        "required": ["t", "model", "agents"],
    }
