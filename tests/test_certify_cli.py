"""`swarm certify` through the real CLI (typer CliRunner): table, warnings, --K, --json,
--plot and exit codes (0 safe, 3 some triangle unsafe, 1 errors)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_certify_evidence import SHAPES, TRIANGLES, shapes_document
from typer.testing import CliRunner

from swarm.tools.cli import cmd_certify
from swarm.tools.cli.main import app
from swarm.tools.plots.formats import figure_formats

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper-fig1.yaml"
NAMES = dict(zip(SHAPES, (f"({i}, {j}, {k})" for i, j, k in TRIANGLES)))


def invoke(*args):
    return CliRunner().invoke(app, ["certify", *[str(a) for a in args]])


@pytest.fixture
def shapes(tmp_path) -> Path:
    path = tmp_path / "shapes.yaml"
    path.write_text(yaml.safe_dump(shapes_document(K=1.0)))
    return path


def test_the_paper_config_prints_one_ok_row_per_triangle_and_exits_0():
    result = invoke(PAPER)
    assert result.exit_code == 0, result.output
    rows = [line.split() for line in result.stdout.splitlines() if line.startswith("(")]
    assert len(rows) == 8
    for row in rows:
        assert row[-4:] == ["1.500000", "1.464102", "20", "ok"]
    assert "ok: K = 20 is safe for every triangle" in result.stdout
    assert result.stderr == ""


@pytest.mark.slow
def test_a_gain_below_K_safe_warns_naming_each_unsafe_triangle_and_exits_3(shapes):
    result = invoke(shapes)  # K = 1: below K_safe of the equilateral and the tall triangle
    assert result.exit_code == 3, result.output
    warnings = result.stderr.strip().splitlines()
    assert len(warnings) == 2
    assert warnings[0].startswith(
        f"warning: triangle {NAMES['equilateral']}: K = 1 is not safe (K_safe = 1.464102)"
    )
    assert warnings[1].startswith(f"warning: triangle {NAMES['tall']}: K = 1 is not safe")
    statuses = {
        line.split(")")[0] + ")": line.split()[-1]
        for line in result.stdout.splitlines()
        if line.startswith("(")
    }
    assert statuses == {
        NAMES[n]: ("WARN" if n in ("equilateral", "tall") else "ok") for n in SHAPES
    }


@pytest.mark.slow
def test_a_window_of_safe_gains_is_reported_and_a_gain_above_it_exits_3(shapes):
    inside = invoke(shapes, "--K", 5)
    assert inside.exit_code == 0, inside.output
    note = [
        line
        for line in inside.stdout.splitlines()
        if line.startswith(f"note: triangle {NAMES['far off-centre']}")
    ]
    assert any("only stable equilibrium for K in [0.0363" in line for line in note), inside.stdout

    above = invoke(shapes, "--K", 30)
    assert above.exit_code == 3
    (warning,) = above.stderr.strip().splitlines()
    assert warning.startswith(f"warning: triangle {NAMES['far off-centre']}: K = 30 is not safe")
    assert "safe only for K in [0.0363" in warning


def test_with_K_every_equilibrium_is_listed_with_its_kind_and_eigenvalues():
    result = invoke(PAPER, "--K", 1.0)
    assert result.exit_code == 3
    block = result.stdout.split("triangle (1, 2, 3), agent 3, K = 1: 5 equilibria")[1].splitlines()[
        1:7
    ]
    kinds = [line.split()[2] for line in block[:5]]
    assert sorted(kinds) == ["saddle", "saddle", "stable", "stable", "unstable"]
    assert block[0].split()[:3] == ["(+0.000000,", "+0.866025)", "stable"] and block[0].endswith(
        "correct"
    )
    assert "0 missed by the algebraic solve" in block[5]


@pytest.mark.slow
def test_json_gives_the_same_certificate(shapes):
    result = invoke(shapes, "--json", "--K", 1.0)
    assert result.exit_code == 3
    document = json.loads(result.stdout)
    assert document["ok"] is False and document["K"] == 1.0
    by_name = dict(zip(SHAPES, document["triangles"]))
    assert by_name["equilateral"]["K_safe"] == pytest.approx(2 * math.sqrt(3) - 2, abs=1e-6)
    assert by_name["equilateral"]["status"] == "warn"
    assert by_name["obtuse"]["status"] == "ok" and by_name["obtuse"]["single_crossing"] == {
        "unique": True,
        "safe": True,
    }
    window = by_name["far off-centre"]
    assert window["K_safe"] is None and window["single_crossing"]["safe"] is False
    assert len(window["safe_intervals"]) == 1 and window["safe_intervals"][0][1] == pytest.approx(
        22.7459, abs=1e-3
    )
    tall = by_name["tall"]
    assert [e["kind"] for e in tall["equilibria"]].count("stable") == 2
    assert all(
        set(e) == {"position", "world", "kind", "eigenvalues", "correct"}
        for e in tall["equilibria"]
    )
    assert document["K_safe_max"] is None and document["K_safe_triangle"] == [
        int(a) for a in NAMES["far off-centre"][1:-1].split(",")
    ]


@pytest.mark.slow
def test_plot_writes_a_readable_png(tmp_path, monkeypatch):
    import matplotlib.image

    real = cmd_certify.write_plot
    monkeypatch.setattr(
        cmd_certify, "write_plot", lambda path, certificate: real(path, certificate, nx=17, ny=8)
    )
    out = tmp_path / "map.png"
    result = invoke(PAPER, "--plot", out)
    assert result.exit_code == 0, result.output
    image = matplotlib.image.imread(out)
    assert image.shape[0] > 500 and image.shape[1] > 500
    assert np.std(image[..., :3]) > 0.05  # not blank


@pytest.mark.parametrize(
    "args, message",
    [
        (["--K", "0"], "error: --K: must be a positive number, got 0"),
        (["--K", "nan"], "error: --K: must be a positive number, got nan"),
        (
            ["--plot", "map.docx"],
            "error: --plot: map.docx: unknown figure format 'docx' "
            f"(matplotlib writes: {', '.join(figure_formats())})",
        ),
        (["--plot", "no/such/dir/map.png"], "error: --plot: directory no/such/dir does not exist"),
    ],
)
def test_bad_arguments_are_one_line_errors_with_exit_1(args, message):
    result = invoke(PAPER, *args)
    assert result.exit_code == 1
    assert result.output.strip() == message


def test_a_bad_config_is_one_line_error_with_exit_1(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({**shapes_document(), "triangles": [[1, 2, 3], [4, 5, 6]]}))
    result = invoke(path)
    assert result.exit_code == 1
    assert all(line.startswith("error: ") for line in result.output.strip().splitlines())
    assert "Traceback" not in result.output


@pytest.mark.network
@pytest.mark.timeout(240)
def test_the_installed_swarm_command_exits_3_with_json_on_stdout_and_warnings_on_stderr(shapes):
    import subprocess
    import sys

    process = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "from swarm.tools.cli.main import main; main()",
            "certify",
            str(shapes),
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = process.communicate(timeout=180)
    finally:
        if process.poll() is None:
            import os
            import signal

            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert process.returncode == 3, stderr
    assert json.loads(stdout)["ok"] is False
    assert [line.split(":")[0] for line in stderr.strip().splitlines()] == ["warning", "warning"]
