"""`swarm secure init` writes only files of its own, in a directory only its user can write
(issue 26): a symlink planted in an existing `--out` is replaced, never followed, and an
`--out` another user owns or can write is refused."""

from __future__ import annotations

import os
import stat

import pytest
from test_secure import TRIANGLE
from typer.testing import CliRunner

from swarm.tools.cli.main import app


def secure_init(out):
    return CliRunner().invoke(app, ["secure", "init", str(TRIANGLE), "--out", str(out)])


def test_a_symlink_planted_in_the_out_directory_is_replaced_not_written_through(tmp_path):
    out = tmp_path / "secure"
    assert secure_init(out).exit_code == 0
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    for name in ("agent-1.json5", "users.txt", "secure.json"):
        (out / name).unlink()
        (out / name).symlink_to(victim)
    result = secure_init(out)  # rotating the credentials over the planted links
    assert result.exit_code == 0, result.output
    assert victim.read_text() == "precious\n"
    for name in ("agent-1.json5", "users.txt"):
        info = os.lstat(out / name)
        assert stat.S_ISREG(info.st_mode) and stat.S_IMODE(info.st_mode) == 0o600
    assert "agent-1" in (out / "agent-1.json5").read_text()
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []  # no leftovers


def test_an_out_directory_others_can_write_is_refused_in_one_line(tmp_path):
    out = tmp_path / "shared"
    out.mkdir()
    out.chmod(0o777)
    result = secure_init(out)
    assert result.exit_code == 1
    assert (
        result.output.strip() == f"error: --out {out}: others can write it (mode 777); not writing"
    )
    assert list(out.iterdir()) == []


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to give a directory to another user")
def test_an_out_directory_another_user_owns_is_refused_in_one_line(tmp_path):
    out = tmp_path / "theirs"
    out.mkdir(mode=0o700)
    os.chown(out, 4242, 4242)
    result = secure_init(out)
    assert result.exit_code == 1
    assert (
        result.output.strip()
        == f"error: --out {out}: owned by another user (uid 4242); not writing"
    )
    assert list(out.iterdir()) == []
