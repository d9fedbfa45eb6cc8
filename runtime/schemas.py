"""JSON Schemas of the wire messages, generated from their models in `runtime.messages`.

One owner: the pydantic models. `wire_schemas()` gives what is on the bus (what
`swarm schema --out DIR` writes); `recorded_schema(name)` gives the same schema with
the fields the bridge's recorder adds to sense and cmd records (when the message was
sent and delivered, and the fault applied), which is what the MCAP recordings embed.
"""

from __future__ import annotations

import copy
import json
from functools import cache
from pathlib import Path

from swarm.runtime.messages import Cmd, Sense, State, Status, Tick, Wire
from swarm.runtime.peer_messages import Loc, Peer

DIALECT = "https://json-schema.org/draft/2020-12/schema"
MODELS: dict[str, type[Wire]] = {
    "sense": Sense,
    "cmd": Cmd,
    "status": Status,
    "tick": Tick,
    "state": State,
    "loc": Loc,  # peer mode (docs/exchange.md)
    "peer": Peer,
}

_SECONDS_OR_NULL = {"type": ["number", "null"]}
DELIVERY_FIELDS = {
    "sent_at": {"type": "number", "description": "plant time (s) the message was sent"},
    "delivered_at": {
        **_SECONDS_OR_NULL,
        "description": "plant time (s) it was delivered; null if dropped",
    },
    "age": {**_SECONDS_OR_NULL, "description": "delivered_at - sent_at (s); null if dropped"},
    "fault": {
        "type": ["string", "null"],
        "description": "the fault applied to this message, if any",
    },
}
RECORDED_WITH_DELIVERY = ("sense", "cmd", "loc", "peer")
_VECTOR = {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2}
RECORDED_ONLY = {  # optional fields the recorder adds, never on the wire
    "sense": {
        "true_rel": {
            "type": "object",
            "additionalProperties": _VECTOR,
            "description": "with a `sensing:` model: the true vectors, in the agent's frame",
        },
    },
    "loc": {
        "true_p": {**_VECTOR, "description": "the agent's true position, world frame"},
        "true_heading": {"type": "number", "description": "its frame's true heading (rad)"},
    },
    "peer": {
        "to": {"type": "integer", "description": "the receiver of this copy"},
        "distance": {
            "type": ["number", "null"],
            "description": "true distance sender-receiver when it was sent",
        },
    },
}


@cache
def _generated(name: str) -> str:
    model = MODELS[name]
    schema = model.model_json_schema()
    document = {
        "$schema": DIALECT,
        "$id": f"swarm/protocol/v1/{name}.json",
        **schema,
        "title": f"swarm.{model.__name__}",
    }
    return json.dumps(document)


def wire_schema(name: str) -> dict:
    """The JSON Schema of one wire message (`sense`, `cmd`, `status`, `tick`, `state`)."""
    if name not in MODELS:
        raise KeyError(f"no wire message {name!r}; known: {', '.join(MODELS)}")
    return json.loads(_generated(name))


def wire_schemas() -> dict[str, dict]:
    return {name: wire_schema(name) for name in MODELS}


def recorded_schema(name: str) -> dict:
    """The schema of a recorded message: for sense and cmd, the wire schema plus the
    recorder's delivery fields (all required)."""
    schema = wire_schema(name)
    if name in RECORDED_WITH_DELIVERY:
        schema["properties"].update(copy.deepcopy(DELIVERY_FIELDS))
        schema["required"] = [*schema["required"], *DELIVERY_FIELDS]
        schema["properties"].update(copy.deepcopy(RECORDED_ONLY.get(name, {})))
        schema["description"] = schema.get("description", "") + " Recorded with its delivery."
        schema["$id"] = f"swarm/recording/v1/{name}.json"
    return schema


def write_schemas(folder) -> list[Path]:
    """Write `<name>.json` for every wire message into `folder`; return the paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, schema in wire_schemas().items():
        path = folder / f"{name}.json"
        path.write_text(json.dumps(schema, indent=2) + "\n")
        paths.append(path)
    return paths
