"""The `swarm` command line. Each group of verbs lives in its own module and
registers itself in the typer app (tools/cli/app.py). A process imports only the module of
its own verb, and heavy imports stay inside the commands, so that spawning a `swarm agent`
process stays cheap (docs/performance.md, "Start-up"). The processes `swarm up` starts skip
typer altogether when their command line is well formed (tools/launch/lean_entry.py), and
`swarm --help` prints the help typer would (tools/cli/help_text.py). The console script
reaches `main` through tools/cli/entry.py, which covers a Ctrl-C while this module loads."""

from __future__ import annotations

import sys

from swarm.runtime.exit_codes import EXIT_ERROR, EXIT_OK

# verb -> the module that registers it, in the order `swarm --help` lists them
VERBS = {
    "validate": "swarm.tools.cli.cmd_config",
    "make-config": "swarm.tools.cli.cmd_config",
    "simulate": "swarm.tools.cli.cmd_offline",
    "plot-basin": "swarm.tools.cli.cmd_offline",
    "bridge": "swarm.tools.cli.cmd_run",
    "agent": "swarm.tools.cli.cmd_run",
    "up": "swarm.tools.cli.cmd_run",
    "host": "swarm.tools.cli.cmd_host",
    "analyze": "swarm.tools.cli.cmd_analyze",
    "plot": "swarm.tools.cli.cmd_analyze",
    "certify": "swarm.tools.cli.cmd_certify",
    "sweep": "swarm.tools.cli.cmd_sweep",
    "pool-bridge": "swarm.tools.cli.cmd_pool",  # hidden: the processes `swarm sweep --pool` keeps warm
    "pool-agent": "swarm.tools.cli.cmd_pool",
    "router": "swarm.tools.cli.cmd_deploy",
    "compose": "swarm.tools.cli.cmd_deploy",
    "compose-impair": "swarm.tools.cli.cmd_compose_impair",
    "bench": "swarm.tools.cli.cmd_bench",
    "schema": "swarm.tools.cli.cmd_schema",  # the agent protocol (docs/protocol.md)
    "conformance": "swarm.tools.cli.cmd_conformance",
    "docs": "swarm.tools.cli.cmd_docs",
    "secure": "swarm.tools.cli.cmd_secure",
}

# the verbs of the processes `swarm up` and `swarm sweep --pool` start (and `swarm up`
# itself): tools/launch/lean_entry.py
LEAN_VERBS = ("bridge", "agent", "host", "up", "pool-bridge", "pool-agent")


def __getattr__(name: str):
    if name == "app":  # every verb, built on first use (tests drive it with CliRunner)
        from swarm.tools.cli.app import build_app

        app = globals()["app"] = build_app()
        return app
    if name in ("build_app", "OneLineErrors"):  # typer's side, imported only when used
        from swarm.tools.cli import app as cli_app

        return getattr(cli_app, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def with_live_port(argv: list[str]) -> list[str]:
    """`--live` without a port means Foxglove's default port (click has no optional values)."""
    out = []
    for index, arg in enumerate(argv):
        out.append(arg)
        if arg == "--live":
            following = argv[index + 1] if index + 1 < len(argv) else ""
            if not following.lstrip("-").isdigit():
                out.append("8765")
    return out


def _kept_help_fits() -> bool:
    """Whether typer would print `swarm --help` as tools/cli/help_text.py keeps it: click
    formats help at most 80 columns wide, narrower on a narrower terminal."""
    import shutil

    return shutil.get_terminal_size().columns >= 80


def main() -> None:
    args = with_live_port(sys.argv[1:])
    verb = args[0] if args and not args[0].startswith("-") else None
    try:
        if args == ["--help"] and _kept_help_fits():
            from swarm.tools.cli.help_text import TOP_HELP

            sys.stdout.write(TOP_HELP)
            return
        if verb in LEAN_VERBS:
            from swarm.tools.launch.lean_entry import run_lean

            status = run_lean(verb, args[1:])  # None: a line for typer to read
            if status is not None:
                sys.exit(status)
        from swarm.tools.cli.app import build_app

        try:
            build_app(verb)(args=args)
        except SystemExit as stop:
            if verb in QUICK_EXIT_VERBS:
                _exit_now(stop.code)
            raise
    except KeyboardInterrupt:  # before click runs, or after it returned
        interrupted()
    except BrokenPipeError:  # the reader of our stdout went away (`| head -1`)
        from swarm.tools.errors import drop_stdout

        drop_stdout()
        print("error: stdout closed before the output ended", file=sys.stderr)
        sys.exit(EXIT_ERROR)


def interrupted() -> None:
    """A Ctrl-C before a verb took over its signals: one line, exit 1 (docs/running.md,
    "Stopping")."""
    import signal

    # A second Ctrl-C now would escape this handler, and Python would die of the
    # signal (exit 130): the first one is being handled.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print("error: interrupted", file=sys.stderr)
    sys.exit(EXIT_ERROR)


# Verbs whose process, once done, ends without tearing its modules down: a sweep holds
# matplotlib, numpy and zenoh, whose teardown is a noticeable part of a short sweep.
QUICK_EXIT_VERBS = ("sweep",)


def _exit_now(code) -> None:
    """End the process with `code` (a SystemExit's) as Python would, the exit functions
    (atexit, weakref.finalize) run and the output flushed, but without its teardown of
    every module. Returns (the caller then exits normally) while another thread that
    exit would wait for still runs."""
    import atexit
    import os
    import threading

    here = threading.current_thread()
    if any(thread is not here and not thread.daemon for thread in threading.enumerate()):
        return
    if code is None:
        status = EXIT_OK
    elif isinstance(code, int):
        status = code
    else:
        print(code, file=sys.stderr)
        status = EXIT_ERROR
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more to say there
            pass
    os._exit(status)
