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
    from swarm.runtime.secure import load

    secure = load(path)
    secure.check_formation(formation_config.name, Formation(formation_config).ids)
    if formation_config.exchange == "peer":  # runtime/secure.py's peer rules
        _refuse_older(path, secure.router_file(), "/agent/*/loc", "peer mode's", "keys")
    return secure, secure.check_run(run)


def check_ros2_peer_rules(path) -> None:
    """`--ros2 --secure` in peer mode: the directory's router must have the ROS 2 face's
    peer rules (runtime/ros2_acl.py). A directory that is no secure one is load()'s to say."""
    from swarm.runtime import ros2_acl
    from swarm.runtime.secure import ROUTER_CONFIG

    router = Path(path) / ROUTER_CONFIG
    if router.is_file():
        _refuse_older(
            path, router, ros2_acl.PEER_RULES_MARK, "the ROS 2 face's peer-mode", "topics"
        )


def _refuse_older(path, router: Path, mark: str, rules: str, names: str) -> None:
    """SecureError for a directory made before `rules` access rules (its router file has
    no `mark`): that router would deny every localisation and broadcast, and the run
    never move."""
    from swarm.runtime.secure import SecureError

    if mark not in router.read_text():
        raise SecureError(
            f"--secure {path}: made before {rules} access rules (no loc, peer or heard "
            f"{names}): make it again with `swarm secure init CONFIG --out DIR`"
        )


def router_base_or_fail(path: Path):
    """(the secure directory, its router.json5) for `swarm router --secure`; or exit 1."""
    from swarm.runtime.secure import SecureError, load

    with user_errors(SecureError, prefix="router"):
        secure = load(path)
        return secure, secure.router_file()
