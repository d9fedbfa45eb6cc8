"""The pure core's errors. `FormationError` is the base of every one of them; the CLI
(`tools/cli/main.py`) turns any of them into `error: ...` lines and exit 1 (docs/design.md,
"Errors and exit codes")."""


class FormationError(Exception):
    """A problem of the pure core; `str(error)` is one line (ConfigError has `lines`)."""


MAX_PROBLEMS = 100  # problems a ConfigError holds; past them, one line says how many more


class ConfigError(FormationError):
    """A config failed validation. `lines` holds one `place: problem` line each, at most
    `MAX_PROBLEMS` and a last one counting the rest."""

    def __init__(self, lines: list[str]):
        lines = list(lines)
        if len(lines) > MAX_PROBLEMS:
            more = len(lines) - MAX_PROBLEMS
            lines = [
                *lines[:MAX_PROBLEMS],
                f"... and {more} more problems (the first {MAX_PROBLEMS} shown)",
            ]
        self.lines = lines
        super().__init__("\n".join(self.lines))


class SimulationError(FormationError):
    """The offline integration could not finish (step budget spent, non-finite state)."""
