"""`swarm sweep` through the real path: real `swarm up --lockstep` runs, recordings kept."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import harness

ROOT = Path(__file__).resolve().parents[1]


def sweep(out: Path) -> harness.Result:
    return harness.run_swarm(
        "sweep",
        ROOT / "configs" / "triangle.yaml",
        "--delay-ms",
        "0,40",
        "--drop",
        "0",
        "--K",
        "20",
        "--lockstep",
        "--duration",
        "3",
        "--jobs",
        "2",
        "--out",
        out,
        "--no-progress",
        timeout=240,
    )


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(300)
def test_a_real_sweep_maps_the_triangle_keeps_each_recording_and_resumes_without_rerunning(
    tmp_path,
):
    out = tmp_path / "sweep"
    first = sweep(out)
    assert first.returncode == 0, first.stderr
    rows = {row["delay_ms"]: row for row in json.loads((out / "results.json").read_text())["cells"]}
    # No delay: converges (about 2.3 s); 40 ms each way on a 20 ms control period: it does not.
    assert rows[0.0]["success_rate"] == 1.0 and 2.0 < rows[0.0]["median_convergence_time"] < 3.0
    assert rows[40.0]["success_rate"] == 0.0 and rows[40.0]["median_final_edge_error"] > 0.01
    assert all(row["errors"] == 0 for row in rows.values())
    recordings = sorted(p.name for p in (out / "runs").glob("*/r0.mcap"))
    assert len(recordings) == 2
    assert (out / "heatmap_K20.png").stat().st_size > 10_000 and (out / "results.csv").exists()

    again = sweep(out)
    assert again.returncode == 0, again.stderr
    assert "2 done before, 0 to run" in again.stderr
    assert json.loads((out / "results.json").read_text())["cells"] == list(rows.values())
