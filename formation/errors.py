"""The pure core's errors. `FormationError` is the base of every one of them; the CLI
(`tools/cli/main.py`) turns any of them into `error: ...` lines and exit 1 (docs/design.md,
"Errors and exit codes")."""


class FormationError(Exception):
    """A problem of the pure core; `str(error)` is one line (ConfigError has `lines`)."""


class ConfigError(FormationError):
    """A config failed validation. `lines` holds one `place: problem` line each."""

    def __init__(self, lines: list[str]):
        self.lines = list(lines)
        super().__init__("\n".join(self.lines))


class SimulationError(FormationError):
    """The offline integration could not finish (step budget spent, non-finite state)."""
