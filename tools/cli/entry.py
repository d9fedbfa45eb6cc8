"""The `swarm` program's first code: its console script imports this module (pyproject's
[project.scripts]) and nothing else does, so what it does to SIGINT is the program's
alone, never that of a process that imports the package (pytest, a user's script).

A Ctrl-C that lands anywhere from here on ends the process the documented way, one line
`error: interrupted` and exit 1 (docs/running.md, "Stopping"): while the rest of the CLI is
imported, on the console script's own lines, and in `main`, which hands SIGINT back to
Python's handler inside its `try` (tools/cli/main.py then reports a KeyboardInterrupt the
same way). Before this module's first line a SIGINT is the interpreter's and cannot be
handled by our code: Python's start (the default action, death by the signal), the `site`
import with every .pth file of the environment ("Fatal Python error: init_import_site"),
and the import system finding this module (Python's KeyboardInterrupt traceback).
"""

# _signal, not signal: the signal module imports enum, and every line before the handler
# below is part of the window that belongs to the interpreter.
import _signal


def _interrupted_while_starting(signum, frame) -> None:
    """Nothing has started yet: say so and end now, wherever the import stands (a
    KeyboardInterrupt raised in an import would escape as a traceback)."""
    import os

    os.write(2, b"error: interrupted\n")
    os._exit(1)  # EXIT_ERROR; swarm.runtime.exit_codes may itself be half imported


# A SIGINT inherited ignored (a background job of a shell script) stays ignored.
if _signal.getsignal(_signal.SIGINT) is _signal.default_int_handler:
    _signal.signal(_signal.SIGINT, _interrupted_while_starting)

from swarm.tools.cli.main import interrupted  # noqa: E402
from swarm.tools.cli.main import main as cli_main  # noqa: E402


def main() -> None:
    try:
        if _signal.getsignal(_signal.SIGINT) is _interrupted_while_starting:
            _signal.signal(_signal.SIGINT, _signal.default_int_handler)
        cli_main()
    except KeyboardInterrupt:  # on cli_main's own lines before its `try`
        interrupted()
