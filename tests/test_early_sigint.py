"""A Ctrl-C while `swarm` starts, at an exact moment: the process signals itself from
inside an import (a meta-path finder that a sitecustomize of the test's own installs), so
the moment is the same on a quiet and on a loaded machine, and the probe leaves a file
saying that it fired.

Both moments gave something else than the documented one line and exit 1
(docs/running.md, "Stopping"):
- the console script importing the CLI: Python's KeyboardInterrupt traceback, exit 130
  (tools/cli/entry.py now handles SIGINT from its first line);
- `swarm validate` running its command: nothing at all on stderr, exit 130 (typer's
  KeyboardInterrupt handling; tools/cli/app.py now makes it an Abort first).
"""

from __future__ import annotations

import os

import pytest

import harness

pytestmark = pytest.mark.network

PROBE = '''
import os, signal, sys

class _SignalOnImport:
    """Sends this process SIGINT when the import system first looks for `AT`."""

    def find_spec(self, name, path=None, target=None):
        if name == os.environ["SIGINT_AT_IMPORT"]:
            sys.meta_path.remove(self)
            open(os.environ["SIGINT_FIRED"], "w").close()
            os.kill(os.getpid(), signal.SIGINT)
        return None

sys.meta_path.insert(0, _SignalOnImport())
'''


@pytest.mark.parametrize(
    "module",
    [
        "swarm.tools.cli.main",  # the console script's `from ... import main`, after entry.py
        "swarm.runtime.run_config",  # inside `validate`'s command, under typer
    ],
)
def test_a_sigint_at_an_import_while_swarm_starts_is_one_line_and_exit_1(tmp_path, module):
    (tmp_path / "sitecustomize.py").write_text(PROBE)
    fired = tmp_path / "fired"
    path = os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")]))
    env = dict(os.environ, PYTHONPATH=path, SIGINT_AT_IMPORT=module, SIGINT_FIRED=str(fired))
    result = harness.run_swarm("validate", harness.CONFIGS / "triangle.yaml", env=env, timeout=60)
    assert fired.exists(), f"the probe never saw {module} imported: {result.stderr}"
    assert (result.returncode, result.stderr, result.stdout) == (1, "error: interrupted\n", "")
