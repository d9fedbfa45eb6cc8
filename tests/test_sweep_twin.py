"""`swarm sweep --engine twin` (tools/sweep/twin_engine.py): same files as the process engine,
batches never split a cell, and `--check` against real lockstep processes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import harness
from swarm.tools.sweep import grid as sweeps
from swarm.tools.sweep import twin_engine as sweep_twin

ROOT = Path(__file__).resolve().parents[1]
TRIANGLE = ROOT / "configs" / "triangle.yaml"

GRID = (
    "--delay-ms",
    "0,40",
    "--drop",
    "0,0.3",
    "--K",
    "20",
    "--lockstep",
    "--duration",
    "3",
    "--repeats",
    "2",
)


def twin_sweep(out: Path, *extra: str, timeout: float = 240) -> harness.Result:
    return harness.run_swarm(
        "sweep",
        TRIANGLE,
        *GRID,
        "--out",
        out,
        "--engine",
        "twin",
        "--no-progress",
        *extra,
        timeout=timeout,
    )


def test_batches_hold_whole_cells():
    cells = sweeps.grid([2.0], [0.0, 25.0, 50.0], [0.0])
    settings = sweeps.Settings(config={}, duration=1.0, lockstep=True)
    specs = sweeps.Sweep(Path("/nonexistent"), settings, cells, 3, None).specs()
    parts = sweep_twin.batches(specs, size=4)
    assert [len(part) for part in parts] == [6, 3]
    assert all(len({spec.cell for spec in part}) == len(part) // 3 for part in parts)


def test_compare_flags_a_different_verdict_and_a_different_edge_error():
    spec = sweeps.Sweep(
        Path("/x"),
        sweeps.Settings(config={}, duration=1.0, lockstep=True),
        sweeps.grid([2.0], [0.0], [0.0]),
        1,
        None,
    ).specs()[0]
    base = {"converged": True, "convergence_time": 2.0, "final_max_edge_error": 1e-4}
    same = sweep_twin.compare(
        spec, sweeps.RunOutcome(0, dict(base)), sweeps.RunOutcome(0, dict(base))
    )
    assert same.agree
    other = sweeps.RunOutcome(3, dict(base, converged=False))
    assert not sweep_twin.compare(spec, sweeps.RunOutcome(0, dict(base)), other).agree
    off = sweeps.RunOutcome(0, dict(base, final_max_edge_error=1e-4 + 1e-9))
    assert "DISAGREE" in sweep_twin.compare(spec, sweeps.RunOutcome(0, dict(base)), off).line


@pytest.mark.network
@pytest.mark.slow
def test_the_twin_engine_writes_the_sweeps_files_and_resumes(tmp_path):
    out = tmp_path / "sweep"
    first = twin_sweep(out, "--jobs", "2")
    assert first.returncode == 0, first.stderr
    rows = {
        (row["delay_ms"], row["drop"]): row
        for row in json.loads((out / "results.json").read_text())["cells"]
    }
    assert (
        rows[(0.0, 0.0)]["success_rate"] == 1.0
        and 2.0 < rows[(0.0, 0.0)]["median_convergence_time"] < 3.0
    )
    # as the process engine finds for repeat 0 (tests/test_sweep_real.py)
    delayed = json.loads((out / "runs" / "K20_delay40ms_drop0" / "r0.json").read_text())
    assert delayed["verdict"]["converged"] is False and delayed["exit_code"] == 3
    assert all(row["runs"] == 2 and row["errors"] == 0 for row in rows.values())
    assert (out / "heatmap_K20.png").stat().st_size > 10_000 and (out / "results.csv").exists()
    outcome = json.loads((out / "runs" / "K20_delay0ms_drop0" / "r1.json").read_text())
    assert outcome["verdict"]["engine"] == "twin"
    again = twin_sweep(out)
    assert again.returncode == 0 and "8 done before, 0 to run" in again.stderr
    processes = harness.run_swarm("sweep", TRIANGLE, *GRID, "--out", out, "--no-progress")
    assert processes.returncode == 1 and "--engine twin" in processes.stderr


@pytest.mark.network
@pytest.mark.slow
def test_the_twin_engine_refuses_wall_clock_sweeps(tmp_path):
    result = harness.run_swarm(
        "sweep", TRIANGLE, "--out", tmp_path / "s", "--engine", "twin", "--no-progress"
    )
    assert result.returncode == 1
    assert (
        result.stderr.strip()
        .splitlines()[-1]
        .startswith("error: --engine twin reproduces lockstep runs")
    )


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_check_runs_sampled_cells_through_real_processes_and_they_agree(tmp_path):
    out = tmp_path / "sweep"
    result = twin_sweep(out, "--check", "2", timeout=280)
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stdout.splitlines() if line.startswith("check: ")]
    assert len([line for line in lines if ": agree (" in line]) == 2, result.stdout
    assert "check: all 2 run(s) agree with the twin" in result.stdout
    assert len(list((out / "check").glob("*/r*.mcap"))) == 2
