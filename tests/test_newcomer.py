"""What a new user meets first: answers that agree, and warnings before a run goes wrong."""

from __future__ import annotations

import json
import re

import pytest
import yaml
from typer.testing import CliRunner

import harness
from swarm.formation.config import parse_config
from swarm.formation.graph import Formation
from swarm.formation.lattice import lattice_config
from swarm.formation.metrics import edge_errors
from swarm.formation.sampling import STEP_FRACTION, fast_start, suggested_v_max
from swarm.tools.cli.main import app
from swarm.tools.recording.reader import read_run
from swarm.tools.wording import flips_text


def make_config(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(app, ["make-config", "lattice", *args])
    return result.exit_code, result.stdout, result.stderr


def validate(path) -> tuple[int, str, str]:
    result = CliRunner().invoke(app, ["validate", str(path)])
    return result.exit_code, result.stdout, result.stderr


def test_make_config_limits_speed_by_default_so_a_control_period_moves_a_tenth_of_an_edge():
    code, out, _ = make_config("--n", "50", "--d", "2")
    assert code == 0
    document = yaml.safe_load(out)
    assert document["v_max"] == suggested_v_max(2.0, 50.0) == 10.0
    assert yaml.safe_load(make_config("--n", "5", "--v-max", "none")[1])["v_max"] is None
    assert yaml.safe_load(make_config("--n", "5", "--v-max", "3")[1])["v_max"] == 3.0
    code, _, err = make_config("--n", "5", "--v-max", "-1")
    assert (
        code == 1 and err.strip() == "error: --v-max: must be a positive number or 'none', got '-1'"
    )


def test_validate_warns_of_a_fast_start_naming_the_agent_and_a_v_max(tmp_path):
    unlimited = tmp_path / "fast.yaml"
    unlimited.write_text(make_config("--n", "50", "--v-max", "none")[1])
    code, out, err = validate(unlimited)
    assert code == 0 and out.strip().endswith("cliques)")
    found = fast_start(Formation(parse_config(yaml.safe_load(unlimited.read_text()))))
    assert found is not None and found.step > STEP_FRACTION
    (line,) = err.splitlines()
    assert line.startswith(
        f"warning: agent {found.agent} (and {found.others} more) starts at speed "
    )
    assert "edge lengths per control period (1/50 s), over 0.1" in line
    assert "set `v_max: 5`" in line

    limited = tmp_path / "limited.yaml"
    limited.write_text(make_config("--n", "50")[1])
    code, out, err = validate(limited)
    assert code == 0 and err == ""


def test_the_speed_check_reads_the_initial_speeds_after_v_max():
    document = lattice_config(12, "hex")
    fast = Formation(parse_config(document))
    assert fast_start(fast) is not None
    document["v_max"] = suggested_v_max(1.0, 50.0)
    assert fast_start(Formation(parse_config(document))) is None
    document["v_max"] = 1.01 * suggested_v_max(1.0, 50.0)
    assert fast_start(Formation(parse_config(document))) is not None


@pytest.mark.network
@pytest.mark.slow
def test_a_made_lattice_converges_under_swarm_up_as_written(tmp_path):
    path = tmp_path / "lattice.yaml"
    path.write_text(make_config("--n", "7")[1])
    result = harness.run_swarm(
        "up", str(path), "--lockstep", "--until-converged", "--duration", "40", timeout=180
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "warning:" not in result.stderr


@pytest.mark.network
@pytest.mark.slow
def test_swarm_up_warns_before_it_runs_and_its_first_progress_line_is_the_recorded_start(tmp_path):
    record = tmp_path / "run.mcap"
    result = harness.run_swarm(
        "up",
        "configs/triangle.yaml",
        "--lockstep",
        "--duration",
        "1",
        "--record",
        str(record),
        "--json",
        timeout=120,
    )
    assert result.returncode in (0, 3), result.stderr
    lines = result.stderr.splitlines()
    # the per-agent counts say what they are; `dropped` stays as their sum (a contract)
    verdict = json.loads(result.stdout)
    for row in verdict["per_agent"].values():
        assert row["dropped"] == row["lost"] + row["superseded"] and row["lost"] == 0
    assert any(line.split()[-3:] == ["superseded", "lost", "malformed"] for line in lines)
    assert re.search(r"; (transient )?flips \d+; ", result.stderr)
    assert lines[0].startswith("warning: agent 3 (and 1 more) starts at speed 73.2: "), lines[:3]
    first = next(line for line in lines if line.startswith("t = "))
    shown = re.match(r"t =\s+([\d.]+) s\s+max edge error\s+([\d.]+) %", first)
    assert shown and float(shown.group(1)) == 0.0, first
    run = read_run(record)
    assert run.times[0] == 0.0
    recorded = 100 * float(edge_errors(run.formation, run.positions[0]).max())
    assert float(shown.group(2)) == pytest.approx(recorded, abs=0.006)


def test_flip_counts_read_as_transient_only_on_a_converged_run():
    assert (
        flips_text({"flips": 11, "flipped_cliques": [], "converged": True}) == "transient flips 11"
    )
    assert flips_text({"flips": 3, "flipped_cliques": [[1, 2, 3]], "converged": False}) == "flips 3"
    assert flips_text({"flips": 5, "flipped_cliques": [], "converged": False}) == "flips 5"


def test_certify_says_it_certifies_the_continuous_time_flow_not_the_sampled_loop():
    result = CliRunner().invoke(app, ["certify", "configs/triangle.yaml"])
    assert result.exit_code == 0
    assert result.stdout.splitlines()[-1].startswith(
        "scope: this certifies the equilibria of the continuous-time flow p' = u"
    )
    assert "not the sampled loop of `swarm up`" in result.stdout
    help_text = CliRunner().invoke(app, ["certify", "--help"]).stdout
    assert "not the sampled loop" in " ".join(help_text.split())


@pytest.mark.slow
def test_the_plot_title_gives_the_final_error_in_percent_like_the_cli(tmp_path, monkeypatch):
    import matplotlib.figure

    from recording_helpers import record_synthetic_run
    from swarm.tools.plots.run import plot_run

    record_synthetic_run(tmp_path / "run.mcap", seconds=2.0)
    run = read_run(tmp_path / "run.mcap")
    titles = []
    monkeypatch.setattr(
        matplotlib.figure.Figure,
        "savefig",
        lambda fig, *a, **k: titles.append(fig._suptitle.get_text()),
    )
    plot_run(run, tmp_path / "plot.png")
    expected = f"final max edge error {100 * run.verdict['final_max_edge_error']:.3f} %"
    assert expected in titles[0], titles


def test_compose_creates_the_folder_it_writes_into(tmp_path):
    output = tmp_path / "deploy" / "nested" / "docker-compose.yml"
    result = CliRunner().invoke(app, ["compose", "configs/triangle.yaml", "-o", str(output)])
    assert result.exit_code == 0, result.output
    assert yaml.safe_load(output.read_text())["services"]


@pytest.mark.slow
def test_every_figure_verb_writes_what_matplotlib_writes(tmp_path):
    from recording_helpers import record_synthetic_run

    record_synthetic_run(tmp_path / "run.mcap", seconds=1.0)
    runner = CliRunner()
    jpeg, svg, pdf = b"\xff\xd8\xff", b"<?xml", b"%PDF"
    commands = [
        (["plot", str(tmp_path / "run.mcap"), "-o"], ".jpg", jpeg),
        (["plot", str(tmp_path / "run.mcap"), "-o"], ".svg", svg),
        (["simulate", "configs/triangle.yaml", "--t-end", "2", "--plot"], ".jpg", jpeg),
        (["plot-basin", "configs/triangle.yaml", "--grid", "2", "--t-end", "2", "-o"], ".pdf", pdf),
    ]
    # (certify --plot shares the check, tests/test_certify_cli.py; its map takes a minute)
    for index, (args, suffix, magic) in enumerate(commands):
        figure = tmp_path / f"figure{index}{suffix}"
        result = runner.invoke(app, [*args, str(figure)])
        assert result.exit_code in (0, 3), (args, result.output)
        assert figure.read_bytes().startswith(magic), args


def test_an_unknown_figure_format_is_one_error_line(tmp_path):
    result = CliRunner().invoke(
        app, ["plot-basin", "configs/triangle.yaml", "-o", str(tmp_path / "x.doc")]
    )
    assert result.exit_code == 1
    assert result.stderr.startswith(
        f"error: -o: {tmp_path / 'x.doc'}: unknown figure format 'doc' "
    )


@pytest.mark.network
@pytest.mark.slow
def test_help_reads_as_written_and_loads_no_heavy_module():
    import subprocess
    import sys

    def swarm(*args: str) -> str:
        return subprocess.run(
            [*harness.SWARM, *args], capture_output=True, text=True, timeout=60, cwd=harness.ROOT
        ).stdout

    simulate = swarm("simulate", "--help")
    assert simulate.startswith("Usage: swarm simulate [OPTIONS] CONFIG")
    assert "each a list of [x, y] per agent" in " ".join(simulate.split())
    up = swarm("up", "--help")
    assert up.startswith("Usage: swarm up [OPTIONS] CONFIG")
    assert "<bool>" not in up and "\n  {config}" not in up
    assert "offline, mcap, zenoh_rtt" in " ".join(swarm("bench", "--help").split())
    probe = (
        "import sys; from swarm.tools.cli.main import main\n"
        "try: main()\nexcept SystemExit: pass\n"
        "heavy = ('numba', 'matplotlib', 'rich', 'zenoh')\n"
        "print([m for m in heavy if m in sys.modules], file=sys.stderr)"
    )
    for args in (["--help"], ["up", "--help"], ["validate", "configs/paper-fig1.yaml"]):
        loaded = subprocess.run(
            [sys.executable, "-c", probe, *args],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=harness.ROOT,
        ).stderr.splitlines()[-1]
        assert loaded == "[]", (args, loaded)


def test_a_sweep_where_no_cell_converged_says_so_instead_of_an_empty_colour_scale(
    tmp_path, monkeypatch
):
    import matplotlib.figure
    from test_sweep import FakeRuns, settings

    from swarm.tools.sweep import grid as sweeps

    never = sweeps.grid([20], [100, 200], [0.5])  # FakeRuns: none of these converges
    rows = sweeps.Sweep(tmp_path, settings(), never, repeats=1, run_fn=FakeRuns()).run()
    assert not any(row["median_convergence_time"] for row in rows)
    figures = []
    monkeypatch.setattr(
        matplotlib.figure.Figure, "savefig", lambda fig, *a, **k: figures.append(fig)
    )
    sweeps.heatmaps(tmp_path, rows)
    (figure,) = figures
    panels = [ax for ax in figure.axes if ax.get_title()]
    convergence = next(ax for ax in panels if ax.get_title() == "median convergence time (s)")
    assert "no cell converged" in [text.get_text() for text in convergence.texts]
    assert len(figure.axes) == len(panels) + 2  # colour bars for success and error only


@pytest.mark.slow
def test_a_sweep_talks_on_stderr_and_lists_what_it_wrote_on_stdout(tmp_path, monkeypatch):
    from test_sweep import FakeRuns

    from swarm.tools.sweep import grid as sweeps

    class Runner(FakeRuns):
        def __init__(self, timeout_s):
            super().__init__()

        def kill_all(self):
            pass

    monkeypatch.setattr(sweeps, "SwarmUpRunner", Runner)
    out = tmp_path / "sweep"
    result = CliRunner().invoke(
        app,
        ["sweep", "configs/triangle.yaml", "--delay-ms", "0,100", "--drop", "0", "--out", str(out)],
    )
    assert result.exit_code == 0, result.output
    assert result.stdout.splitlines() == [
        str(out / "results.json"),
        str(out / "results.csv"),
        str(out / "heatmap_K20.png"),
    ]
    assert "sweep: 2 runs in 2 cells" in result.stderr and "2/2" in result.stderr


@pytest.mark.network
@pytest.mark.slow
def test_agents_started_by_hand_with_the_bridges_suggested_command_say_they_connected():
    import shlex

    bridge = harness.swarm(
        "bridge", "configs/triangle.yaml", "--lockstep", "--duration", "1", timeout=120
    )
    line = bridge.wait_for_line(
        lambda text: "start the agents with:" in text, timeout=60, stream="stderr"
    )
    suggested = shlex.split(line.split("start the agents with: ", 1)[1])
    assert suggested[:2] == ["swarm", "agent"] and "--lockstep" in suggested
    agents = []
    for agent in (1, 2, 3):
        args = [str(agent) if word == "N" else word for word in suggested[2:]]
        agents.append(harness.swarm("agent", *args, timeout=120))
    for agent, proc in enumerate(agents, start=1):
        said = proc.wait_for_line(
            lambda text, agent=agent: text.startswith(f"agent {agent}: connected to "), timeout=60
        )
        assert "lockstep" in said
    assert bridge.wait(90) in (0, 3), bridge.stderr  # it ran: every agent answered its ticks
    for proc in agents:
        proc.terminate()
        assert proc.wait(30) == 0


def test_analyze_of_a_damaged_middle_chunk_says_what_was_skipped_and_what_differs(tmp_path):
    from recording_helpers import chunk_spans, record_synthetic_run, with_bad_chunk_crc

    path = tmp_path / "run.mcap"
    record_synthetic_run(path, seconds=4.0, chunk_size=4096)
    assert len(chunk_spans(path)) >= 4
    damaged = with_bad_chunk_crc(path, tmp_path / "damaged.mcap", chunk=1)
    result = CliRunner().invoke(app, ["analyze", str(damaged)])
    assert result.exit_code in (0, 3)
    warning = result.stderr.strip()
    assert re.search(
        r"skipped a damaged chunk at byte \d+ \(.*, its messages of plant time "
        r"\d+\.\d{3}-\d+\.\d{3} s\)",
        warning,
    ), warning
    lines = result.stdout.splitlines()
    assert "the recorded verdict DIFFERS from this one (the file has parts missing)" in lines
    differs = [line.strip() for line in lines if line.startswith("  ")]
    assert any(line.startswith("samples: recorded ") for line in differs), lines

    report = json.loads(CliRunner().invoke(app, ["analyze", "--json", str(damaged)]).stdout)
    assert report["matches_recorded_verdict"] is False
    assert any(line.startswith("samples: ") for line in report["differences_from_recorded"])


def test_the_saturated_paper_config_validates_without_a_speed_warning():
    code, out, err = validate("configs/paper-fig1-saturated.yaml")
    assert code == 0 and err == "" and out.strip().endswith("(10 agents, 18 edges, 9 cliques)")
    _, _, paper_err = validate("configs/paper-fig1.yaml")
    assert paper_err.startswith(
        "warning: agent 4 (and 7 more) starts at speed 175: 3.5 edge lengths"
    )


@pytest.mark.network
@pytest.mark.slow
def test_the_fault_example_converges_on_the_saturated_paper_config():
    result = harness.run_swarm(
        "up",
        "configs/paper-fig1-saturated.yaml",
        "--lockstep",
        "--until-converged",
        "--delay-ms",
        "25",
        "--drop",
        "0.1",
        "--json",
        timeout=240,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(result.stdout)["converged"] is True
    assert "warning:" not in result.stderr
