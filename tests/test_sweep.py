"""The sweep runner's grid, resume and aggregation logic, with a fake run function.

The real path (`swarm sweep` launching `swarm up`) is tested in test_sweep_real.py.
"""

from __future__ import annotations

import csv
import json
import threading
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from swarm.tools.cli.main import app
from swarm.tools.sweep import grid as sweeps

TRIANGLE_YAML = str(Path(__file__).resolve().parents[1] / "configs" / "triangle.yaml")
BASE = {
    "name": "t",
    "d": 1.0,
    "K": 20.0,
    "triangles": [[1, 2, 3]],
    "seed": 5,
    "initial": {"seed": 2},
}


def settings(**changes) -> sweeps.Settings:
    return sweeps.Settings(**{"config": BASE, "duration": 4.0, "lockstep": True, **changes})


class FakeRuns:
    """A run converges when K * delay is small and loss is moderate; seeds vary the time."""

    def __init__(self, fail_on=()):
        self.calls: list[tuple[str, int]] = []
        self.lock = threading.Lock()
        self.fail_on = set(fail_on)

    def __call__(self, spec: sweeps.RunSpec) -> sweeps.RunOutcome:
        with self.lock:
            self.calls.append((spec.cell.key, spec.repeat))
        if (spec.cell.key, spec.repeat) in self.fail_on:
            return sweeps.RunOutcome(exit_code=1, error="error: boom")
        config = yaml.safe_load(spec.config_path.read_text())
        c = spec.cell
        converged = c.K * c.delay_ms < 1000 and c.drop < 0.4
        verdict = {
            "converged": converged,
            "convergence_time": 1.0 + config["initial"]["seed"] / 10 if converged else None,
            "final_max_edge_error": 1e-4 if converged else 0.5,
            "flips": 0 if converged else spec.repeat + 1,
            "flipped_cliques": [],
            "duration": spec.settings.duration,
        }
        return sweeps.RunOutcome(exit_code=0 if converged else 3, verdict=verdict)


CELLS = sweeps.grid([2, 20], [0, 100], [0, 0.5])


def test_a_grid_has_one_cell_per_combination_with_readable_unique_keys():
    assert len(CELLS) == 8
    assert len({c.key for c in CELLS}) == 8
    assert sweeps.Cell(20, 100, 0.5).key == "K20_delay100ms_drop0.5"


def test_a_sweep_runs_every_cell_and_aggregates_success_time_error_and_flips(tmp_path):
    runs = FakeRuns()
    rows = sweeps.Sweep(tmp_path, settings(), CELLS, repeats=3, run_fn=runs).run(jobs=2)
    assert sorted(runs.calls) == sorted((c.key, r) for c in CELLS for r in range(3))
    by_key = {(r["K"], r["delay_ms"], r["drop"]): r for r in rows}
    good = by_key[(2.0, 100.0, 0.0)]
    assert good["success_rate"] == 1.0 and good["runs"] == 3 and good["errors"] == 0
    assert good["median_convergence_time"] == pytest.approx(1.0 + 3 / 10)  # initial seeds 2, 3, 4
    assert good["median_final_edge_error"] == 1e-4 and good["mean_flips"] == 0
    bad = by_key[(20.0, 100.0, 0.0)]
    assert bad["success_rate"] == 0.0 and bad["median_convergence_time"] is None
    assert bad["mean_flips"] == pytest.approx(2.0)

    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["cells"] == rows and saved["repeats"] == 3
    with (tmp_path / "results.csv").open() as handle:
        table = list(csv.DictReader(handle))
    assert len(table) == 8 and table[0].keys() == set(sweeps.CSV_COLUMNS)
    assert {row["median_convergence_time"] for row in table if row["success_rate"] == "0.0"} == {""}


def test_each_repeat_gets_its_own_config_with_the_cells_K_and_shifted_seeds(tmp_path):
    job = sweeps.Sweep(tmp_path, settings(), CELLS, repeats=2, run_fn=FakeRuns())
    job.prepare()
    config = yaml.safe_load((tmp_path / "configs" / "K2_r1.yaml").read_text())
    assert config["K"] == 2.0 and config["seed"] == 6 and config["initial"]["seed"] == 3
    from swarm.formation.config import parse_config

    parse_config(config)  # still a valid config


def test_an_interrupted_sweep_resumes_and_runs_each_remaining_run_exactly_once(tmp_path):
    class Interrupting(FakeRuns):
        def __call__(self, spec):
            if len(self.calls) == 5:
                raise KeyboardInterrupt
            return super().__call__(spec)

    first = Interrupting()
    with pytest.raises(KeyboardInterrupt):
        sweeps.Sweep(tmp_path, settings(), CELLS, repeats=2, run_fn=first).run(jobs=1)
    assert len(first.calls) == 5

    second = FakeRuns()
    job = sweeps.Sweep(tmp_path, settings(), CELLS, repeats=2, run_fn=second)
    assert len(job.pending()) == 16 - 5
    job.run(jobs=2)
    assert len(second.calls) == 11 and not set(second.calls) & set(first.calls)

    third = FakeRuns()
    sweeps.Sweep(tmp_path, settings(), CELLS, repeats=2, run_fn=third).run()
    assert third.calls == []  # everything done: nothing runs again


def test_failed_runs_count_as_errors_and_run_again_on_resume(tmp_path):
    broken = (CELLS[0].key, 1)
    rows = sweeps.Sweep(
        tmp_path, settings(), CELLS, repeats=2, run_fn=FakeRuns(fail_on=[broken])
    ).run()
    assert rows[0]["errors"] == 1 and rows[0]["runs"] == 1
    retry = FakeRuns()
    rows = sweeps.Sweep(tmp_path, settings(), CELLS, repeats=2, run_fn=retry).run()
    assert retry.calls == [broken] and rows[0]["errors"] == 0 and rows[0]["runs"] == 2


def test_a_run_function_that_raises_is_recorded_as_an_error_not_a_crash(tmp_path):
    def explode(spec):
        raise RuntimeError("no bridge")

    rows = sweeps.Sweep(tmp_path, settings(), CELLS[:1], repeats=1, run_fn=explode).run()
    assert rows[0]["errors"] == 1 and rows[0]["success_rate"] is None
    outcome = sweeps.load_outcome(tmp_path / "runs" / CELLS[0].key / "r0.json")
    assert outcome.error == "RuntimeError: no bridge"


def test_resuming_with_other_settings_is_refused(tmp_path):
    sweeps.Sweep(tmp_path, settings(), CELLS, repeats=1, run_fn=FakeRuns()).prepare()
    with pytest.raises(sweeps.UserError, match=r"other settings \(duration\)"):
        sweeps.Sweep(
            tmp_path, settings(duration=9.0), CELLS, repeats=1, run_fn=FakeRuns()
        ).prepare()
    # More cells or repeats with the same settings extend the sweep.
    more = sweeps.grid([2, 20], [0, 100, 200], [0, 0.5])
    job = sweeps.Sweep(tmp_path, settings(), more, repeats=1, run_fn=FakeRuns())
    job.prepare()
    assert len(job.pending()) == 12


@pytest.mark.slow
def test_heatmaps_are_one_png_per_K(tmp_path):
    rows = sweeps.Sweep(tmp_path, settings(), CELLS, repeats=1, run_fn=FakeRuns()).run()
    paths = sweeps.heatmaps(tmp_path, rows)
    assert [p.name for p in paths] == ["heatmap_K2.png", "heatmap_K20.png"]
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def test_the_swarm_up_command_carries_the_cells_faults_and_the_sweeps_settings(tmp_path):
    job = sweeps.Sweep(tmp_path, settings(jitter_ms=5.0), [sweeps.Cell(20, 50, 0.1)], 1, FakeRuns())
    (spec,) = job.specs()
    args = sweeps.SwarmUpRunner(timeout_s=10).command(spec)
    joined = " ".join(args)
    assert "up " + str(spec.config_path) in joined
    for expected in (
        "--delay-ms 50",
        "--drop 0.1",
        "--jitter-ms 5",
        "--duration 4",
        "--lockstep",
        "--json",
    ):
        assert expected in joined
    assert args[args.index("--record") + 1] == str(spec.record_path)


# -- the CLI's argument checks -----------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    "extra, message",
    [
        (["--delay-ms", "0,fast"], "error: --delay-ms: 'fast' is not a number"),
        (["--delay-ms", "-5"], "error: --delay-ms: -5 must be >= 0"),
        (["--drop", "0,1.5"], "error: --drop: 1.5 must be in [0, 1]"),
        (["--K", "0"], "error: --K: 0 must be > 0"),
        (["--K", "2,2"], "error: --K: 2,2 repeats a value"),
        (["--repeats", "0"], "error: --repeats: 0 must be >= 1"),
        (["--jobs", "0"], "error: --jobs: 0 must be >= 1"),
        (["--duration", "0"], "error: --duration: must be a positive number of seconds, got 0"),
        (["--v-max", "-1"], "error: --v-max: must be a positive number, got -1"),
    ],
)
def test_bad_sweep_arguments_give_one_line_and_exit_1(tmp_path, extra, message):
    result = CliRunner().invoke(app, ["sweep", TRIANGLE_YAML, "--out", str(tmp_path / "s"), *extra])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message)
    assert not (tmp_path / "s").exists()


def test_a_sweep_refuses_a_directory_holding_another_sweep(tmp_path):
    out = tmp_path / "s"
    sweeps.Sweep(out, settings(), CELLS, repeats=1, run_fn=FakeRuns()).prepare()
    result = CliRunner().invoke(app, ["sweep", TRIANGLE_YAML, "--out", str(out), "--no-progress"])
    assert result.exit_code == 1
    assert "holds a sweep with other settings" in result.output and "Traceback" not in result.output


PAINT = """
import json, os, signal, sys
from pathlib import Path
from swarm.tools.sweep.painter import Painter
out, rows = Path(sys.argv[1]), json.loads(sys.argv[2])
painter = Painter.start()
print(json.dumps([str(p) for p in painter.draw("heatmaps", out, rows, "t")]))
dead = Painter.start()
os.kill(dead.pid, signal.SIGKILL)
print(json.dumps(dead.draw("heatmaps", out, rows, "t")))
import swarm.tools.sweep.painter as painter_module, time
painter_module.ANSWER_TIMEOUT_S = 0.5
hung = Painter.start()
os.kill(hung.pid, signal.SIGSTOP)  # alive, and never answers
began = time.monotonic()
print(json.dumps([hung.draw("heatmaps", out, rows, "t"), time.monotonic() - began]))
"""


@pytest.mark.network
@pytest.mark.slow
def test_the_painter_draws_the_heatmaps_and_a_dead_or_hung_one_gives_no_answer(tmp_path):
    """tools/sweep/painter.py, in a process of its own (it forks); the sweep draws in-process
    on a None (cmd_sweep._draw). A hung child is killed once its answer is late."""
    import subprocess
    import sys

    rows = sweeps.Sweep(tmp_path, settings(), CELLS, repeats=1, run_fn=FakeRuns()).run()
    result = subprocess.run(
        [sys.executable, "-c", PAINT, str(tmp_path), json.dumps(rows)],
        capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    drawn, dead, (hung, waited) = (json.loads(line) for line in result.stdout.splitlines())
    assert [Path(p).name for p in drawn] == ["heatmap_K2.png", "heatmap_K20.png"]
    for path in map(Path, drawn):
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    assert dead is None
    assert hung is None and 0.5 <= waited < 30  # killed at its deadline, then reaped
