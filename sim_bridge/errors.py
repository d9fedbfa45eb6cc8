"""The base of the plant process's own errors (the live server, a run that never started).

The CLI (`tools/cli/main.py`) turns any of them into `error: ...` lines and exit 1
(docs/design.md, "Errors and exit codes")."""


class BridgeError(Exception):
    """A problem of the bridge process; `str(error)` is one line."""
