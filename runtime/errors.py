"""The base of the errors of what processes share (wire messages, sessions, credentials).

The CLI (`tools/cli/main.py`) turns any of them into `error: ...` lines and exit 1
(docs/design.md, "Errors and exit codes")."""


class SwarmRuntimeError(Exception):
    """A problem of the shared runtime; `str(error)` is one line."""
