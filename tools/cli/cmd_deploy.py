"""`swarm router` (a zenoh router, no extra binary) and `swarm compose` (the
docker-compose file for any formation)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from swarm.tools.errors import cannot_write, fail, load_config_or_fail, user_errors
from swarm.tools.flags.table import argv


def router(
    listen: list[str] = typer.Option(
        [],
        "--listen",
        help="endpoint to accept sessions on, repeatable (default tcp/127.0.0.1:7447)",
    ),
    connect: list[str] = typer.Option(
        [], "--connect", help="another router to link to, repeatable"
    ),
    zenoh_config_file: Optional[Path] = typer.Option(
        None,
        "--zenoh-config",
        "--config",
        envvar="ZENOH_CONFIG",
        help="zenoh JSON5 config file (TLS, access control, endpoints); also $ZENOH_CONFIG",
    ),
    lowlatency: bool = typer.Option(
        False,
        "--lowlatency",
        help="zenoh's low-latency transport, for formations with transport.lowlatency",
    ),
    secure: Optional[Path] = typer.Option(
        None,
        "--secure",
        help="credentials directory (swarm secure init): authenticate sessions, enforce its ACL",
    ),
) -> None:
    """Run a zenoh router until SIGINT or SIGTERM; prints the endpoints it listens on."""
    from swarm.formation.errors import ConfigError
    from swarm.runtime.run_config import TransportConfig
    from swarm.runtime.session import TransportError, bound_endpoints, open_session, zenoh_config
    from swarm.runtime.signals import StopFlag, on_stop_signals

    secure_dir = None
    if secure is not None:
        from swarm.tools.deploy.credentials import router_base_or_fail

        if zenoh_config_file is not None:
            fail(
                "router: --secure and --zenoh-config: the secured router's config is "
                "the directory's router.json5"
            )
        if connect:
            fail(SECURE_LINK_NOT_YET)
        secure_dir, zenoh_config_file = router_base_or_fail(secure)
    try:
        transport = TransportConfig(
            config_file=str(zenoh_config_file) if zenoh_config_file else None, lowlatency=lowlatency
        )
        config = zenoh_config(transport, "router", listen=listen, connect=connect)
        if secure_dir is not None:
            from swarm.runtime.secure import secured_router

            config = secured_router(config, secure_dir)
    except ConfigError as error:
        fail(*(f"router: {line.replace('transport.config_file: ', '', 1)}" for line in error.lines))

    stop = StopFlag()  # a handler must not take a lock (runtime/signals.py)
    on_stop_signals(stop.set)
    try:
        session = open_session(config)
    except TransportError as error:
        where = " ".join([*(f"listen {e}" for e in listen), *(f"connect {e}" for e in connect)])
        fail(f"router: cannot start{' (' + where + ')' if where else ''}: {error}")
    try:
        listener = session.info.declare_transport_events_listener(
            _print_transport_event, history=True
        )
        for locator in bound_endpoints(session):
            print(f"router {session.zid()}: listening on {locator}", flush=True)
        for endpoint in connect:
            print(f"router {session.zid()}: linking to {endpoint}", flush=True)
        print("router ready", flush=True)
        while not stop.wait(0.5):
            pass
        listener.undeclare()
    finally:
        session.close()
    print("router stopped", flush=True)


# With usrpwd only the router that opens a link is authenticated; the other end has no
# username for it, so its default-deny ACL drops everything on that link (docs/security.md).
SECURE_LINK_NOT_YET = (
    "not yet: linking secured routers (--connect, compose sites) needs "
    "both ends authenticated; run one secured router"
)


def _print_transport_event(event) -> None:
    import zenoh

    verb = "opened" if event.kind == zenoh.SampleKind.PUT else "closed"
    kind = str(event.transport.whatami).split(".")[-1].lower()
    print(f"session {verb}: {kind} {event.transport.zid}", flush=True)


def _image_tag() -> str:
    """The project's version: a concrete tag (not `latest`), so an image is never mistaken for
    another release's."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("swarm-formation")
    except PackageNotFoundError:
        return "dev"


DEFAULT_IMAGE = f"swarm-formation:{_image_tag()}"
# `--ros2`: the same Dockerfile with the `ros2` extra (xxhash, for rmw_zenoh's GIDs), under
# a tag of its own, so that an image built without it is never taken for it
ROS2_IMAGE = f"{DEFAULT_IMAGE}-ros2"
ROS2_EXTRAS = "[ros2]"


def compose(
    config: Path = typer.Argument(..., help="formation YAML file"),
    sites: Optional[int] = typer.Option(
        None,
        "--sites",
        min=1,
        help="sites in the `sites` profile (1 for none; default 2, 1 with --secure)",
    ),
    output: Optional[Path] = typer.Option(
        None, "-o", "--output", help="write here instead of stdout"
    ),
    image: str = typer.Option(DEFAULT_IMAGE, "--image", help="image every service runs"),
    secure: Optional[Path] = typer.Option(
        None,
        "--secure",
        help="credentials directory (swarm secure init): each service gets its own as a secret",
    ),
    compat: str = typer.Option(
        "v2", "--compat", help="v2 (Compose v2.20+), or v1: a file docker-compose 1.29 accepts"
    ),
    agent_cmd: Optional[str] = typer.Option(
        None, "--agent-cmd", help="your agent's command template for every agent (docs/protocol.md)"
    ),
    agent_cmd_for: Optional[list[str]] = typer.Option(
        None, "--agent-cmd-for", help="IDS=TEMPLATE: your agent for these agents only (repeatable)"
    ),
    agent_image: Optional[str] = typer.Option(
        None, "--agent-image", help="the image your agents (--agent-cmd) run in; default: --image"
    ),
    impair: Optional[str] = typer.Option(
        None,
        "--impair",
        help="kernel impairments on the containers' links: checked here, applied once the "
        "project is up by `swarm compose-impair` (docs/containers.md)",
    ),
    ros2: bool = typer.Option(
        False,
        "--ros2",
        help="the ROS 2 face (docs/ros2.md) in every service; its image is built with the "
        "ros2 extra, tagged -ros2",
    ),
    exchange: Optional[str] = typer.Option(
        None,
        "--exchange",
        help="sensed or peer: override the config's exchange: in every service "
        "(docs/exchange.md); the carriage is the config's peer_carriage",
    ),
) -> None:
    """Write the docker-compose file running CONFIG: routers, the bridge, one service per agent."""
    from swarm.formation.graph import Formation
    from swarm.tools.deploy.compose_compat import COMPAT_LEVELS

    if impair is not None:
        from swarm.tools.launch.impair_spec import parse

        with user_errors(ValueError, prefix="--impair"):
            impair = parse(impair).text()
    if compat not in COMPAT_LEVELS:
        fail(f"--compat: {compat!r} is not one of {', '.join(COMPAT_LEVELS)}")
    if sites is None:
        sites = 1 if secure is not None else 2
    elif secure is not None and sites > 1:
        fail(f"--sites {sites}: {SECURE_LINK_NOT_YET}")
    formation_config = load_config_or_fail(config)
    if exchange is not None:
        if exchange not in ("sensed", "peer"):
            fail(f"--exchange: must be sensed or peer, got {exchange!r}")
        from swarm.formation.config import with_overrides
        from swarm.formation.errors import ConfigError

        try:  # the services pass --exchange on; a foreign agent's JSON config carries it
            formation_config = with_overrides(formation_config, exchange=exchange)
        except ConfigError as error:
            fail(f"--exchange {exchange}: {error.lines[0]}")
    if ros2:
        from swarm.tools.launch.run_verbs import check_ros2

        check_ros2(ros2, formation_config, secure)
        if image == DEFAULT_IMAGE:
            image = ROS2_IMAGE
    formation = Formation(formation_config)
    out_dir = (output.parent if output else Path.cwd()).resolve()
    if sites > formation.n:
        fail(f"--sites: {sites} sites for {formation.n} agents; at most one site per agent")
    if sites > len(SITE_LETTERS):
        fail(f"--sites: at most {len(SITE_LETTERS)} sites")
    if secure is not None:
        from swarm.tools.deploy.credentials import load_secure
        from swarm.tools.deploy.secure_compose import inside

        load_secure(str(secure), formation_config)
        if inside(secure, PROJECT_ROOT) and (PROJECT_ROOT / "Dockerfile").is_file():
            fail(
                f"--secure {secure}: inside the image's build context ({PROJECT_ROOT}), so the "
                "credentials would be copied into the image; keep the directory elsewhere"
            )
    foreign = None
    if agent_cmd is not None or agent_cmd_for:
        from swarm.tools.launch.foreign_agents import ForeignAgents

        if compat == "v1" and output is None:
            fail(
                "--compat v1 with --agent-cmd: give -o FILE; the agents' JSON config is "
                "written beside it (Compose v1 has no inline configs)"
            )
        with user_errors(ValueError):
            foreign = ForeignAgents.parse(
                agent_cmd, agent_cmd_for or [], formation.ids, local=False
            )
    elif agent_image is not None:
        fail("--agent-image: needs --agent-cmd or --agent-cmd-for")
    beside: dict[str, str] = {}  # files the compose file needs next to it (--compat v1)
    text = compose_text(
        formation,
        config,
        out_dir,
        sites=sites,
        image=image,
        secure=secure,
        compat=compat,
        foreign=foreign,
        agent_image=agent_image,
        beside=beside,
        inline_stem=output.stem if output else "compose",
        exchange=exchange,
        ros2=ros2,
    )
    if output is None:
        typer.echo(text, nl=False)
        return
    with cannot_write(output):
        output.parent.mkdir(parents=True, exist_ok=True)  # as --record does
        output.write_text(text)
    for name, content in beside.items():
        with cannot_write(output.parent / name):
            (output.parent / name).write_text(content + "\n")
    typer.echo(
        f"wrote {output} ({formation.n} agents; {sites} sites in profile `sites`)"
        if sites > 1
        else f"wrote {output} ({formation.n} agents)",
        err=True,
    )
    if impair is not None:
        # The image has no netfilter tools and runs unprivileged, so the file is the same
        # and the host applies the impairment to the running containers (docs/containers.md).
        project = compose_project_name(formation.config.name)
        typer.echo(
            f"--impair: after `docker compose -f {output} up -d`, run as root: "
            f"swarm compose-impair -p {project} --until {project}-bridge-1 --impair '{impair}'",
            err=True,
        )


# --- the compose file -------------------------------------------------------------
# Every container runs the same image; the formation file is mounted (compose `configs`)
# so any formation, inside the project or not, runs without rebuilding the image.

ROUTER_PORT = 7447
CONFIG_TARGET = "/etc/swarm/formation.yaml"
RECORDINGS_DIR = "/data"
SITE_LETTERS = "abcdefghijklmnopqrstuvwxyz"
PROJECT_ROOT = Path(__file__).resolve().parents[2]


def router_endpoint(host: str) -> str:
    return f"tcp/{host}:{ROUTER_PORT}"


def site_router(site: int) -> str:
    """Site 0 is served by the main `router`; site s > 0 by `router-<letter>`."""
    return "router" if site == 0 else f"router-{SITE_LETTERS[site]}"


def agent_sites(ids: list[int], sites: int) -> dict[int, int]:
    """Agents split over the sites in contiguous blocks of near-equal size."""
    return {agent: index * sites // len(ids) for index, agent in enumerate(ids)}


def router_command(connect: list[str], lowlatency: bool = False) -> list[str]:
    command = ["swarm", "router", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}"]
    for endpoint in connect:
        command += ["--connect", endpoint]
    # Routers use the formation's transport, so every hop of a low-latency formation is low-latency.
    return command + ["--lowlatency"] if lowlatency else command


def bridge_command(
    config_path: str,
    connect: list[str],
    record: str,
    exchange: Optional[str] = None,
    ros2: bool = False,
) -> list[str]:
    # Runs until the formation has converged (then 1 s more), so `docker compose up
    # --exit-code-from bridge` exits with the verdict: 0 converged, 3 not within 60 s.
    flags = argv(
        "bridge",
        config_path,
        connect=connect,
        record=record,
        until_converged=True,
        exchange=exchange,
        ros2=ros2,
    )
    return ["swarm", *flags]


def agent_command(
    config_path: str,
    agent: int,
    connect: list[str],
    exchange: Optional[str] = None,
    ros2: bool = False,
) -> list[str]:
    line = argv("agent", config_path, agent_id=agent, connect=connect, exchange=exchange, ros2=ros2)
    return ["swarm", *line]


def _healthcheck() -> dict:
    probe = f"import socket; socket.create_connection(('127.0.0.1', {ROUTER_PORT}), 1)"
    return {
        "test": ["CMD", "python3", "-c", probe],
        "interval": "2s",
        "timeout": "2s",
        "retries": 15,
    }


def compose_project_name(name: str) -> str:
    import re

    slug = re.sub(r"[^a-z0-9_-]+", "-", name.lower()).strip("-_")
    return f"swarm-{slug}" if slug else "swarm"


def recording_path(name: str) -> str:
    return f"{RECORDINGS_DIR}/{compose_project_name(name)}.mcap"


def compose_document(
    formation,
    config_source: str,
    build_context: Optional[str],
    sites: int,
    image: str,
    exchange: Optional[str] = None,
    ros2: bool = False,
) -> dict:
    """The compose file as a dict. config_source: the formation file, relative to the compose
    file. `exchange`: --exchange, passed on to the bridge and every agent (the mounted file
    is the user's own, unchanged). `ros2`: the bridge and every agent speak the ROS 2 face
    (docs/ros2.md), from an image built with the `ros2` extra."""
    name = formation.config.name
    record = recording_path(name)
    lowlatency = formation.config.transport.lowlatency
    base = {"image": image}
    if build_context is not None:
        base["build"] = (
            {"context": build_context, "args": {"EXTRAS": ROS2_EXTRAS}} if ros2 else build_context
        )
    mount = [{"source": "formation", "target": CONFIG_TARGET}]
    healthy_router = {"router": {"condition": "service_healthy"}}

    services: dict = {
        "router": {
            **base,
            "command": router_command([], lowlatency),
            "ports": [f"127.0.0.1:{ROUTER_PORT}:{ROUTER_PORT}"],
            "healthcheck": _healthcheck(),
            "labels": {"swarm.role": "router", "swarm.site": "a"},
            "networks": ["swarm"],
        }
    }
    for site in range(1, sites):
        services[site_router(site)] = {
            **base,
            "command": router_command([router_endpoint("router")], lowlatency),
            "healthcheck": _healthcheck(),
            "depends_on": healthy_router,
            "profiles": ["sites"],
            "labels": {"swarm.role": "router", "swarm.site": SITE_LETTERS[site]},
            "networks": ["swarm"],
        }
    services["bridge"] = {
        **base,
        "command": bridge_command(
            CONFIG_TARGET, [router_endpoint("router")], record, exchange, ros2
        ),
        "configs": mount,
        "volumes": [f"recordings:{RECORDINGS_DIR}"],
        "depends_on": healthy_router,
        "stop_grace_period": "10s",
        "labels": {"swarm.role": "bridge", "swarm.site": "a"},
        "networks": ["swarm"],
    }
    for agent, site in agent_sites(list(formation.ids), sites).items():
        # A site's agents try their own router first and fall back to the main one, so
        # the same service runs with and without the `sites` profile.
        connect = [router_endpoint(site_router(site))]
        depends_on = dict(healthy_router)
        if site > 0:
            connect.append(router_endpoint("router"))
            depends_on[site_router(site)] = {"condition": "service_healthy", "required": False}
        services[f"agent-{agent}"] = {
            **base,
            "command": agent_command(CONFIG_TARGET, agent, connect, exchange, ros2),
            "configs": mount,
            "depends_on": depends_on,
            "restart": "on-failure",
            "labels": {
                "swarm.role": "agent",
                "swarm.site": SITE_LETTERS[site],
                "swarm.agent": str(agent),
            },
            "networks": ["swarm"],
        }
    services["analyze"] = {
        **base,
        "command": ["swarm", "analyze", record],
        "volumes": [f"recordings:{RECORDINGS_DIR}:ro"],
        "profiles": ["analyze"],
        "labels": {"swarm.role": "analyze"},
        "networks": ["swarm"],
    }
    return {
        "name": compose_project_name(name),
        "services": services,
        "configs": {"formation": {"file": config_source}},
        "volumes": {"recordings": {}},
        "networks": {"swarm": {}},
    }


def compose_text(
    formation,
    config_path: Path,
    out_dir: Path,
    sites: int,
    image: str,
    secure: Optional[Path] = None,
    compat: str = "v2",
    foreign=None,
    agent_image: Optional[str] = None,
    beside: Optional[dict] = None,
    inline_stem: str = "compose",
    exchange: Optional[str] = None,
    ros2: bool = False,
) -> str:
    """The compose file as written: a header saying how it was made, then the YAML."""
    import os

    import yaml

    def relative(path: Path) -> str:
        rel = Path(os.path.relpath(path.resolve(), out_dir)).as_posix()
        return rel if rel.startswith((".", "/")) else f"./{rel}"

    build_context = relative(PROJECT_ROOT) if (PROJECT_ROOT / "Dockerfile").is_file() else None
    document = compose_document(
        formation, relative(config_path), build_context, sites, image, exchange, ros2
    )
    if secure is not None:
        from swarm.tools.deploy.secure_compose import secure_document

        document = secure_document(document, secure, relative(secure))
    if foreign is not None:  # the user's agents (tools/launch/foreign_agents.py)
        from swarm.tools.launch.foreign_agents import compose_foreign_agents

        compose_foreign_agents(
            document,
            formation.config,
            foreign,
            agent_image,
            router_endpoint("router"),
            secure=secure is not None,
            ros2=ros2,
        )
    made_by = f"swarm compose {config_path.as_posix()}"
    made_by += f" --sites {sites}" if sites != 2 else ""
    made_by += f" --image {image}" if image != (ROS2_IMAGE if ros2 else DEFAULT_IMAGE) else ""
    made_by += f" --secure {secure.as_posix()}" if secure is not None else ""
    made_by += f" --compat {compat}" if compat != "v2" else ""
    made_by += " --agent-cmd ..." if foreign is not None else ""
    made_by += f" --exchange {exchange}" if exchange is not None else ""
    made_by += " --ros2" if ros2 else ""
    header = [
        f"# Generated by `{made_by}` for formation "
        f"{formation.config.name!r} ({formation.n} agents); regenerate rather than edit.",
        "# docker compose up --exit-code-from bridge   router, bridge, one service per agent; exits with the verdict",
        f"# docker compose --profile sites up ...        agents split over {sites} sites, routers linked",
        "# docker compose run --rm analyze             the verdict from the recording",
    ]
    if sites == 1:
        del header[2]
    if compat == "v1":
        from swarm.tools.deploy.compose_compat import v1_document, v1_header

        header += v1_header(document["name"])
        document, inline = v1_document(document, inline_stem)
        if beside is not None:
            beside.update(inline)

    class Dumper(yaml.SafeDumper):
        def ignore_aliases(self, data) -> bool:  # repeat shared blocks instead of &id001 anchors
            return True

    return (
        "\n".join(header)
        + "\n"
        + yaml.dump(document, Dumper=Dumper, sort_keys=False, default_flow_style=None, width=120)
    )


def register(app: typer.Typer) -> None:
    app.command("router")(router)
    app.command("compose")(compose)
