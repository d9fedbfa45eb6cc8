"""The offline verbs through the real CLI: simulate, plot-basin, make-config, bench."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from swarm.formation.config import load_config
from swarm.tools.cli.main import app

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper-fig1.yaml"
TRIANGLE = ROOT / "configs" / "triangle.yaml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def error_line(result) -> str:
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    (line,) = result.stderr.splitlines()
    return line


def test_simulate_prints_a_verdict_and_writes_the_results_json(tmp_path):
    out = tmp_path / "run.json"
    result = invoke("simulate", PAPER, "--samples", 4, "--seed", 3, "--t-end", 25, "--out", out)
    assert result.exit_code == 0, result.output
    assert result.stdout.splitlines()[0].startswith(
        "paper-fig1: 4 of 4 samples converged by t = 25 s"
    )
    assert "verdict: converged" in result.stdout
    report = json.loads(out.read_text())
    assert np.array(report["final_positions"]).shape == (4, 10, 2)
    assert report["converged"] == [True] * 4
    assert len(report["convergence_time"]) == 4 and all(
        0 < t <= 25 for t in report["convergence_time"]
    )
    assert report["flipped_triangles"] == [[], [], [], []]
    assert report["ids"] == list(range(1, 11)) and report["K"] == 20 and report["seed"] == 3


def test_simulate_from_an_init_file_exits_3_when_a_sample_ends_wrong(tmp_path):
    # agents 1, 2 pinned at distance d; agent 3 starts below, and K = 0.6 keeps it there
    wrong = [[0, 0], [1, 0], [0.5, -0.5]]
    right = [[0, 0], [1, 0], [0.5, 0.5]]
    init = tmp_path / "init.json"
    init.write_text(json.dumps([right, wrong]))
    out = tmp_path / "run.json"
    result = invoke("simulate", TRIANGLE, "--K", 0.6, "--init", init, "--t-end", 30, "--out", out)
    assert result.exit_code == 3, result.output
    assert "sample 1: not converged: 1 triangle flipped (1, 2, 3)" in result.stdout
    assert "verdict: NOT converged (1 of 2)" in result.stdout
    report = json.loads(out.read_text())
    assert report["converged"] == [True, False]
    assert report["convergence_time"][1] is None
    assert report["flipped_triangles"] == [[], [[1, 2, 3]]]
    assert report["K"] == 0.6 and report["init"] == str(init) and report["seed"] is None
    assert np.array(report["final_positions"]).shape == (2, 3, 2)


@pytest.mark.parametrize(
    "content, expected",
    [
        ("[[[0, 0], [1, 0]]]", "{path}: sample 0 has 2 entries; expected a list of samples, each a list of 3 [x, y] "
                               "(one per agent, in id order)"),
        ("[[[0, 0], [1, 0], [0.5, true]]]", "{path}: sample 0, agent 3: expected [x, y] with two finite numbers, "
                                            "got [0.5, true]"),
        ("[[[0, 0], [1, 0], [0.5]]]", "{path}: sample 0, agent 3: expected [x, y] with two finite numbers, got [0.5]"),
        ("{\"a\": 1}", "{path}: expected a list of samples, each a list of 3 [x, y] (one per agent, in id order)"),
        ("[]", "{path}: expected a list of samples, each a list of 3 [x, y] (one per agent, in id order)"),
        ("[[[0, 0],\n [1, 0", "{path}:2: not valid JSON (Expecting ',' delimiter)"),
    ],
)  # fmt: skip
def test_a_bad_init_file_is_one_line_and_exit_1(tmp_path, content, expected):
    init = tmp_path / "init.json"
    init.write_text(content)
    assert error_line(invoke("simulate", TRIANGLE, "--init", init)) == "error: " + expected.format(
        path=init
    )


@pytest.mark.parametrize(
    "args, expected",
    [
        (
            ["--init", "x.json", "--samples", "3"],
            "error: --init: give either --init or --samples/--seed, not both",
        ),
        (["--samples", "0"], "error: --samples: must be at least 1, got 0"),
        (["--t-end", "-1"], "error: --t-end: must be a positive number, got -1"),
        (["--K", "0"], "error: --K: must be a positive number, got 0"),
        (
            ["--init", "missing.json"],
            "error: missing.json: cannot read (No such file or directory)",
        ),
    ],
)
def test_bad_simulate_options_are_one_line_and_exit_1(args, expected):
    assert error_line(invoke("simulate", TRIANGLE, *args)) == expected


@pytest.mark.slow
def test_simulate_draws_formation_snapshots(tmp_path):
    plot = tmp_path / "snapshots.png"
    result = invoke("simulate", PAPER, "--samples", 2, "--t-end", 5, "--plot", plot)
    assert result.exit_code in (0, 3), result.output
    assert plot.read_bytes().startswith(PNG_MAGIC) and plot.stat().st_size > 20_000


@pytest.mark.slow
@pytest.mark.parametrize("K, correct", [(0.6, None), (20, 25)])
def test_plot_basin_draws_agent_k_from_a_grid_of_starts(tmp_path, K, correct):
    plot = tmp_path / "basin.png"
    result = invoke("plot-basin", TRIANGLE, "--K", K, "--grid", 5, "--t-end", 20, "-o", plot)
    ended_right = int(result.stdout.split(" of ")[0])
    assert result.exit_code == (0 if ended_right == 25 else 3), result.output  # as simulate
    if correct is None:
        assert 0 < ended_right < 25  # K = 0.6: some starts end at the wrong equilibrium
    else:
        assert ended_right == correct
    assert plot.read_bytes().startswith(PNG_MAGIC) and plot.stat().st_size > 20_000


def test_make_config_prints_a_lattice_that_validates(tmp_path):
    result = invoke("make-config", "lattice", "--n", 100, "--shape", "hex")
    assert result.exit_code == 0, result.output
    path = tmp_path / "hex.yaml"
    path.write_text(result.stdout)
    config = load_config(path)
    assert config.name == "lattice-hex-100" and len(config.triangles) == 98
    checked = invoke("validate", path)
    assert checked.exit_code == 0 and checked.stdout.startswith(f"{path}: ok (100 agents")


@pytest.mark.parametrize(
    "args, expected",
    [
        (["grid", "--n", "5"], "error: make-config: unknown kind 'grid' (known: lattice)"),
        (["lattice", "--n", "2"], "error: --n: a lattice formation needs at least 3 agents, got 2"),
        (
            ["lattice", "--n", "9", "--shape", "ring"],
            "error: --shape: unknown shape 'ring' (known: hex, strip)",
        ),
        (
            ["lattice", "--n", "9", "--shape", "strip", "--rows", "1"],
            "error: --rows: a strip needs at least 2 rows, got 1",
        ),
        (["lattice", "--n", "9", "--d", "0"], "error: --d: must be a positive number, got 0"),
    ],
)
def test_bad_make_config_options_are_one_line_and_exit_1(args, expected):
    assert error_line(invoke("make-config", *args)) == expected


def test_bench_runs_the_registry_and_prints_json(monkeypatch):
    from swarm.tools import bench

    calls = []
    monkeypatch.setattr(bench, "BENCHMARKS", {
        "first": lambda: calls.append("first") or {"first_rate": 1.5},
        "second": lambda: calls.append("second") or {"second_rate": {"x": 2}},
    })  # fmt: skip
    result = invoke("bench", "--json")
    assert result.exit_code == 0 and json.loads(result.stdout) == {
        "first_rate": 1.5,
        "second_rate": {"x": 2},
    }
    calls.clear()
    result = invoke("bench", "--only", "second")
    assert result.exit_code == 0 and calls == ["second"] and "second_rate:" in result.stdout
    assert (
        error_line(invoke("bench", "--only", "third"))
        == "error: --only: unknown benchmark 'third' (known: first, second)"
    )


def test_the_offline_benchmark_measures_both_loops_and_checks_they_agree():
    from swarm.tools.bench import BENCHMARKS
    from swarm.tools.bench.offline import measure

    assert "offline" in BENCHMARKS
    numbers = measure(seconds=0.02, lattice_n=50, lattice_batch=2, triangle_samples=40)
    assert numbers["naive_matches_vectorised"] is True
    for key in (
        "lattice_50",
        "lattice_50_x2",
        "triangle_batch_40",
        "naive_lattice_50",
        "naive_triangle_batch",
    ):
        assert numbers[key] > 0
    assert (
        numbers["ratio_triangle_batch"]
        == numbers["triangle_batch_40"] / numbers["naive_triangle_batch"]
    )
