"""Errors the pure core raises; the CLI turns them into one line each and exit 1."""


class ConfigError(Exception):
    """A config failed validation. `lines` holds one `place: problem` line each."""

    def __init__(self, lines: list[str]):
        self.lines = list(lines)
        super().__init__("\n".join(self.lines))


class SimulationError(Exception):
    """The offline integration could not finish (step budget spent, non-finite state)."""
