"""A run's `--secure DIR`, checked against its formation, for the verbs that take it
(docs/security.md); `swarm secure init` writes the directory (tools/cli/cmd_secure.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from swarm.tools.errors import user_errors


def load_secure(path: str, formation_config, run: Optional[str] = None):
    """The secure directory checked against the formation (with any --exchange laid over
    it), and the run id it fixes (SecureError if they do not fit)."""
    from swarm.formation.graph import Formation
    from swarm.runtime.secure import SecureError, load

    secure = load(path)
    secure.check_formation(formation_config.name, Formation(formation_config).ids)
    if formation_config.exchange == "peer":
        # runtime/secure.py's access rules grant sensed mode's keys only: a peer run would
        # start, its localisation and broadcasts denied, and never move
        raise SecureError(
            "--secure: not yet with exchange: peer (the secured router's access rules "
            "have no loc, peer or heard keys)"
        )
    return secure, secure.check_run(run)


def router_base_or_fail(path: Path):
    """(the secure directory, its router.json5) for `swarm router --secure`; or exit 1."""
    from swarm.runtime.secure import SecureError, load

    with user_errors(SecureError, prefix="router"):
        secure = load(path)
        return secure, secure.router_file()
