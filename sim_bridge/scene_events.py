"""A scenario's events in the live view (docs/live.md): what each agent is going through
now, written beside it in `/scene` ("killed", "stopped", "blind"), and the latest event
above the formation, from the `/events` records the live server is handed anyway."""

from __future__ import annotations

import json

import numpy as np

_POINT = '{"x":%.4f,"y":%.4f,"z":%s}'
_TEXT = (
    '{"pose":{"position":%s,"orientation":{"x":0,"y":0,"z":0,"w":1}},"billboard":true,'
    '"font_size":%d,"scale_invariant":true,"color":%s,"text":%s}'
)
MARK = json.dumps({"r": 1.0, "g": 0.55, "b": 0.1, "a": 1.0})  # orange: something happens to it
# an /events kind -> what its agent is going through from then on (None: over)
STATES = {
    "agent_kill": "killed",
    "agent_stop": "stopped",
    "agent_continue": None,
    "agent_start": None,
    "blind_start": "blind",
    "blind_end": None,
}


class EventMarks:
    def __init__(self, formation):
        self.index = {a: k for k, a in enumerate(formation.ids)}
        self.lift = 0.3 * formation.config.d
        self.marks: dict[int, str] = {}  # agent row -> its state now
        self.latest = ""

    def note(self, record: dict) -> None:
        """One /events record (the bridge's thread: a dict update, no encoding)."""
        kind = record.get("kind")
        if "index" not in record:
            return
        self.latest = f"t = {record.get('t', 0):.2f} s: scenario[{record['index']}] {kind}"
        agent = record.get("agent")
        if kind in STATES and agent in self.index:
            state = STATES[kind]
            if state is None:
                self.marks.pop(self.index[agent], None)
            else:
                self.marks[self.index[agent]] = state

    def texts(self, p: np.ndarray) -> list[str]:
        out = [
            _TEXT % (_POINT % (p[k, 0], p[k, 1] - self.lift, "0.05"), 13, MARK, json.dumps(state))
            for k, state in list(self.marks.items())
        ]
        if self.latest:
            top = p[:, 1].max() + 2 * self.lift
            out.append(
                _TEXT % (_POINT % (p[:, 0].mean(), top, "0.1"), 15, MARK, json.dumps(self.latest))
            )
        return out
