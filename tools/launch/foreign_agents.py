"""Agents of the user's own (`swarm up --agent-cmd`, `--agent-cmd-for`): any executable
that speaks docs/protocol.md, started from a command template in place of `swarm agent`.

    foreign = ForeignAgents.parse(agent_cmd, agent_cmd_for, formation.ids)   # ValueError if bad
    foreign.prepare(config, record, secure)  # writes the config as JSON, picks the log folder
    foreign.args(3, run=..., connect=..., rate_hz=..., lockstep=...)         # argv, or None
    foreign.output(3)                        # Popen stdout/stderr into agent-3's log file

The template is split like a shell command line (`shlex`, no shell runs it) and each
word is filled in with `str.format`; `{{` and `}}` stand for literal braces.

`{zenoh_config}` is the agent's zenoh session config (JSON5): `{"mode": "client"}` in a
plain run; in a `--secure` run its own identity file of the secure directory (client
mode, its user and password), which is what lets a foreign agent pass the router's ACL.
The agent adds the endpoint (`{connect}`) and the rest (docs/protocol.md, "Transport").
"""

from __future__ import annotations

import json
import shlex
import shutil
import string
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Optional

PLAIN_SESSION = {"mode": "client"}  # `{zenoh_config}` of a run without --secure
PLACEHOLDERS = (
    "id",
    "run",
    "connect",
    "config",
    "rate_hz",
    "lockstep",
    "lockstep_flag",
    "zenoh_config",
    "ros_namespace",
)


def ros_namespace(run: str, agent: int) -> str:
    """The ROS namespace of an agent's node in a `--ros2` run (docs/ros2.md)."""
    from swarm.runtime.ros2_face import Ros2Names

    return Ros2Names(run).agent_namespace(agent)


def fill(
    words: list[str],
    *,
    agent: int,
    run: str,
    connect: str,
    config: str,
    rate_hz: float,
    lockstep: bool,
    zenoh_config: str = "",
) -> list[str]:
    """The command line: each word with its placeholders filled in. `{lockstep_flag}` is
    `--lockstep` in lockstep runs; a word that is only `{lockstep_flag}` vanishes otherwise.
    `{zenoh_config}`: the agent's session config file (its identity in a secured run)."""
    values = {
        "id": agent,
        "run": run,
        "connect": connect,
        "config": config,
        "rate_hz": repr(float(rate_hz)),
        "lockstep": "true" if lockstep else "false",
        "lockstep_flag": "--lockstep" if lockstep else "",
        "zenoh_config": zenoh_config,
        "ros_namespace": ros_namespace(run, agent),
    }
    return [word.format(**values) for word in words if lockstep or word != "{lockstep_flag}"]


def check_template(template: str, where: str, local: bool = True) -> list[str]:
    """The template's words; ValueError naming the problem if it is empty, unbalanced,
    uses a placeholder other than PLACEHOLDERS or (`local`) names no program found here."""
    try:
        words = shlex.split(template)
    except ValueError as error:
        raise ValueError(f"{where}: {error} in {template!r}") from None
    if not words:
        raise ValueError(f"{where}: the command template is empty")
    for word in words:
        try:
            names = [
                name for _, name, spec, conv in string.Formatter().parse(word) if name is not None
            ]
        except ValueError as error:
            raise ValueError(
                f"{where}: {error} in {word!r} (write {{{{ and }}}} for literal braces)"
            ) from None
        for name in names:
            if name not in PLACEHOLDERS:
                known = ", ".join("{" + p + "}" for p in PLACEHOLDERS)
                raise ValueError(
                    f"{where}: unknown placeholder {{{name}}} in {template!r}; known: {known}"
                )
    program = words[0]
    if local and "{" not in program and shutil.which(program) is None:
        raise ValueError(
            f"{where}: cannot find the program {program!r} (not an executable file or on PATH)"
        )
    return words


def parse_ids(text: str, ids: Iterable[int], where: str) -> list[int]:
    valid = set(ids)
    chosen = []
    for part in text.split(","):
        part = part.strip()
        if not part.isdigit() or int(part) not in valid:
            raise ValueError(
                f"{where}: {part!r} is not an agent id of this formation (1..{max(valid)})"
            )
        chosen.append(int(part))
    return chosen


@dataclass
class ForeignAgents:
    templates: dict[int, list[str]]  # agent id -> template words
    folder: Optional[Path] = None
    config_path: Optional[Path] = None
    logs: dict[int, Path] = field(default_factory=dict)
    zenoh_configs: dict[int, Path] = field(default_factory=dict)
    _stem: str = "agent"

    @classmethod
    def parse(
        cls, every: Optional[str], some: Iterable[str], ids: Iterable[int], local: bool = True
    ) -> Optional[ForeignAgents]:
        """From `--agent-cmd TEMPLATE` and each `--agent-cmd-for IDS=TEMPLATE` (these win).
        `local=False`: the programs run elsewhere (in an image), so none is looked for here."""
        ids = list(ids)
        templates: dict[int, list[str]] = {}
        if every is not None:
            words = check_template(every, "--agent-cmd", local)
            templates = {agent: words for agent in ids}
        for spec in some:
            head, sep, template = spec.partition("=")
            if not sep:
                raise ValueError(
                    f"--agent-cmd-for: {spec!r} must be IDS=TEMPLATE, "
                    "e.g. 4,5,6='my-agent --id {id}'"
                )
            words = check_template(template, "--agent-cmd-for", local)
            for agent in parse_ids(head, ids, "--agent-cmd-for"):
                templates[agent] = words
        return cls(templates) if templates else None

    def prepare(self, config, record: Optional[str], secure: Optional[str] = None) -> None:
        """Write the validated config as JSON and choose where the logs go: beside the
        recording (`<stem>.agent-<id>.log`), else in a new temporary folder. `secure`:
        the run's secure directory, whose identity files become the agents' `{zenoh_config}`."""
        if record:
            self.folder = Path(record).resolve().parent
            self._stem = Path(record).stem
        else:
            self.folder = Path(tempfile.mkdtemp(prefix="swarm-agents-"))
            self._stem = "run"
        self.folder.mkdir(parents=True, exist_ok=True)
        self.config_path = self.folder / f"{self._stem}.config.json"
        self.config_path.write_text(json.dumps(config.model_dump(mode="json"), indent=2) + "\n")
        self.logs = {
            agent: self.folder / f"{self._stem}.agent-{agent}.log"
            for agent in sorted(self.templates)
        }
        if secure is not None:
            from swarm.runtime.secure import agent_identity, load

            directory = load(secure)
            self.zenoh_configs = {
                agent: directory.identity_file(agent_identity(agent)).resolve()
                for agent in self.templates
            }
        else:
            plain = self.folder / f"{self._stem}.zenoh.json5"
            plain.write_text(json.dumps(PLAIN_SESSION) + "\n")
            self.zenoh_configs = dict.fromkeys(self.templates, plain)

    def covers(self, agent: int) -> bool:
        return agent in self.templates

    def args(
        self, agent: int, *, run: str, connect: str, rate_hz: float, lockstep: bool
    ) -> Optional[list[str]]:
        if agent not in self.templates:
            return None
        return fill(
            self.templates[agent],
            agent=agent,
            run=run,
            connect=connect,
            config=str(self.config_path),
            rate_hz=rate_hz,
            lockstep=lockstep,
            zenoh_config=str(self.zenoh_configs.get(agent, "")),
        )

    def output(self, agent: int) -> dict:
        """Popen keywords sending the agent's stdout and stderr to its log file."""
        handle = open(self.logs[agent], "wb")  # a new run, a new log (as the recording)
        return {"stdout": handle, "stderr": subprocess.STDOUT}


def ros2_environment(router: str, zenoh_config: str) -> dict[str, str]:
    """What points an rmw_zenoh_cpp node at `router` (docs/ros2.md, "Pointing a node at the
    run"): its session config (`{zenoh_config}`: client mode, and in a secured run its
    user and password) and the router's endpoint on top of it."""
    return {
        "RMW_IMPLEMENTATION": "rmw_zenoh_cpp",
        "ZENOH_SESSION_CONFIG_URI": zenoh_config,
        "ZENOH_CONFIG_OVERRIDE": (
            f'connect/endpoints=["{router}"];scouting/multicast/enabled=false'
        ),
    }


COMPOSE_CONFIG_JSON = "/etc/swarm/formation.json"
COMPOSE_ZENOH_CONFIG = "/etc/swarm/zenoh.json5"  # {zenoh_config} of a compose file without --secure
COMPOSE_SECRETS = "/run/secrets"  # where compose mounts a service's secrets


def compose_foreign_agents(
    document: dict,
    config,
    foreign: ForeignAgents,
    image: Optional[str],
    router: str,
    secure: bool = False,
    ros2: bool = False,
) -> None:
    """`swarm compose --agent-cmd ...`: the foreign agents' services run the template (in
    `image`, if given) against the main router, with the config as JSON mounted at
    COMPOSE_CONFIG_JSON. Compose runs on the wall clock ({lockstep} is false).
    `{zenoh_config}`: with `secure`, the agent's identity among its secrets (which
    `secure_document` gave it); else a plain client config mounted at COMPOSE_ZENOH_CONFIG.
    `ros2`: each also gets the environment that points an rmw_zenoh node at the router
    (`ros2_environment`), so a ROS 2 node's image runs as is."""
    from swarm.runtime.keys import run_id_from_name
    from swarm.runtime.secure import agent_identity

    run = run_id_from_name(config.name)
    for agent, words in sorted(foreign.templates.items()):
        service = document["services"][f"agent-{agent}"]
        zenoh_config = (
            f"{COMPOSE_SECRETS}/{agent_identity(agent)}.json5" if secure else COMPOSE_ZENOH_CONFIG
        )
        service["command"] = fill(
            words,
            agent=agent,
            run=run,
            connect=router,
            config=COMPOSE_CONFIG_JSON,
            rate_hz=config.rate_hz,
            lockstep=False,
            zenoh_config=zenoh_config,
        )
        if image is not None:
            service["image"] = image
            service.pop("build", None)
        service["configs"] = [{"source": "formation-json", "target": COMPOSE_CONFIG_JSON}]
        if not secure:
            service["configs"].append({"source": "zenoh-client", "target": COMPOSE_ZENOH_CONFIG})
        service["labels"]["swarm.agent-cmd"] = "yes"
        if ros2:
            service["environment"] = ros2_environment(router, zenoh_config)
    document["configs"]["formation-json"] = {"content": json.dumps(config.model_dump(mode="json"))}
    if not secure:
        document["configs"]["zenoh-client"] = {"content": json.dumps(PLAIN_SESSION)}
