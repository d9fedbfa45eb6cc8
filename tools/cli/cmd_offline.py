"""`swarm simulate` and `swarm plot-basin`: the offline simulator at the command line."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import typer

from swarm.runtime.exit_codes import EXIT_NOT_CONVERGED
from swarm.tools.errors import cannot_write, fail, load_config_or_fail, positive

LAW_HELP = "control law by name (default: the config's law:)"
SNAPSHOT_TIMES = (0.0, 0.01, 0.02, 0.1, 1.0)  # the paper's Figs. 4-5 show t = 0, 0.01, 0.02, 1


def simulate(
    config: Path = typer.Argument(..., help="formation YAML file"),
    K: Optional[float] = typer.Option(None, "--K", help="area gain (default: the config's)"),
    init: Optional[Path] = typer.Option(
        None, "--init", help="JSON list of samples, each a list of [x, y] per agent in id order"
    ),
    samples: Optional[int] = typer.Option(
        None, "--samples", help="random starts from the config's initial box"
    ),
    seed: Optional[int] = typer.Option(
        None, "--seed", help="seed of the random starts (default: the config's)"
    ),
    t_end: float = typer.Option(20.0, "--t-end", help="simulated seconds"),
    out: Optional[Path] = typer.Option(None, "--out", help="write the results as JSON here"),
    plot: Optional[Path] = typer.Option(
        None, "--plot", help="draw formation snapshots of sample 0 (PNG, JPEG, SVG, ...: by suffix)"
    ),
    law: Optional[str] = typer.Option(None, "--law", help=LAW_HELP),
    plot_compare: Optional[str] = typer.Option(
        None, "--plot-compare", help="with --plot: also draw sample 0 under this law, side by side"
    ),
) -> None:
    """Integrate the layered flow for a batch of starts; print a verdict.

    Exit 0 if every sample converged (every edge within 1 %, every triangle the
    right way round), 3 if some did not, 1 on bad input.
    """
    formation_config = load_config_or_fail(config)
    if formation_config.scenario:
        fail(
            "scenario: not yet in swarm simulate (the offline flow has no timeline); the twin "
            "models gusts, faults, sensors and waypoints: swarm sweep CONFIG --lockstep --engine twin"
        )
    positive("--t-end", t_end)
    if K is not None:
        positive("--K", K)
    if init is not None and (samples is not None or seed is not None):
        fail("--init: give either --init or --samples/--seed, not both")
    if samples is not None and samples < 1:
        fail(f"--samples: must be at least 1, got {samples}")
    if plot_compare is not None and plot is None:
        fail("--plot-compare: needs --plot")
    if plot is not None:
        from swarm.tools.plots.formats import check_figure_path

        check_figure_path(plot, "--plot")

    import numpy as np

    from swarm.formation.graph import Formation
    from swarm.formation.simulate import DEFAULT_GRID
    from swarm.formation.simulate import simulate as run

    if K is not None or law is not None:
        formation_config = _overridden(formation_config, K=K, law=law)
    formation = Formation(formation_config)
    compared = None
    if plot_compare is not None:
        compared = Formation(_overridden(formation_config, law=plot_compare))
    from swarm.tools.recording.mission_lines import offline_collisions, offline_starts

    if init is not None:
        p0 = read_initial(init, formation.n)
    else:
        p0 = offline_starts(formation, samples or 1, seed)  # bodies: none overlapping
    result = run(formation, p0, t_end, times=np.linspace(0.0, t_end, DEFAULT_GRID))

    report = results_json(formation, result, t_end, seed if init is None else None, init)
    collisions = offline_collisions(run, formation, p0, t_end)
    if collisions is not None:
        report["collisions"] = collisions.report
    typer.echo(verdict_text(formation, result, t_end, collisions))
    if out is not None:
        with cannot_write(out):
            out.write_text(json.dumps(report, indent=1) + "\n")
        typer.echo(f"results: {out}")
    if plot is not None:
        start = f"seed {formation.config.initial.seed if seed is None else seed}"
        if init is not None:
            start = init.name
        _snapshots(plot, run, formation, compared, p0[:1], t_end, result.samples, start)
        typer.echo(f"plot: {plot}")
    if not result.converged.all() or (collisions is not None and collisions.any):
        raise typer.Exit(EXIT_NOT_CONVERGED)


def plot_basin(
    config: Path = typer.Argument(..., help="formation YAML file; its root triangle is used"),
    K: Optional[float] = typer.Option(None, "--K", help="area gain (default: the config's)"),
    output: Path = typer.Option(
        ..., "-o", "--output", help="the figure to write (PNG, JPEG, SVG, ...)"
    ),
    grid: int = typer.Option(11, "--grid", help="starts per side of the square grid"),
    span: float = typer.Option(3.0, "--span", help="the grid covers [-span, span]^2"),
    t_end: float = typer.Option(30.0, "--t-end", help="simulated seconds"),
    law: Optional[str] = typer.Option(None, "--law", help=LAW_HELP),
) -> None:
    """Agent k's trajectories from a grid of starts, with i, j pinned (Figs. 2-3).

    Exit 0 when every start ends correct, 3 when some end wrong (as simulate), 1 on errors.

    As in the paper, agents i and j of the root triangle sit at (-1, 0) and (1, 0)
    (so d = 2 for an equilateral formation; a given target is scaled to match).
    """
    formation_config = load_config_or_fail(config)
    positive("--t-end", t_end)
    positive("--span", span)
    if K is not None:
        positive("--K", K)
    if not 2 <= grid <= 60:
        fail(f"--grid: must be between 2 and 60, got {grid}")
    if law is not None:
        formation_config = _overridden(formation_config, law=law)
    from swarm.tools.plots.formats import check_figure_path

    check_figure_path(output, "-o")

    import numpy as np

    from swarm.formation.graph import Formation
    from swarm.formation.simulate import simulate as run
    from swarm.tools.plots import offline as plots_offline

    K = formation_config.K if K is None else K
    pinned, target = pinned_root(Formation(formation_config))
    triangle = pinned_triangle(formation_config, K, target)
    axis = np.linspace(-span, span, grid)
    starts_k = np.array([(x, y) for y in axis for x in axis])
    far_enough = np.min(np.linalg.norm(starts_k[:, None] - pinned[None], axis=-1), axis=1) > 1e-9
    starts_k = starts_k[far_enough]
    p0 = np.zeros((len(starts_k), 3, 2))
    p0[:, 0], p0[:, 1], p0[:, 2] = pinned[0], pinned[1], starts_k
    times = np.concatenate([[0.0], np.geomspace(1e-4, t_end, 400)])
    result = run(triangle, p0, t_end, times=times, record=True)
    correct = result.converged
    wrong = None
    law = formation_config.law
    if law == "hierarchical" and _is_equilateral(target) and K < 2 * math.sqrt(3) - 2:
        # Theorem 2 (iii): a stable wrong equilibrium
        wrong = np.array([0.0, -(math.sqrt(3 / 4 - K / 2) + math.sqrt(3) / 2)])
    elif law == "distance_only":  # the target's mirror image in the line through i, j
        wrong = np.array([target[0], -target[1]])
    i, j, k = formation_config.triangles[0]
    title = (
        f"{formation_config.name}: agent {k} with agents {i}, {j} pinned, "
        f"{_law_label(triangle, name_default=False)}\n"
        f"{int(correct.sum())} of {len(correct)} starts end correct (t = {t_end:g} s)"
    )
    paths = result.trajectory[:, :, 2].transpose(1, 0, 2)  # (starts, T, 2)
    _plot(output, plots_offline.basin, paths, correct, pinned, target, wrong, output, title)
    typer.echo(f"{int(correct.sum())} of {len(correct)} starts end correct; plot: {output}")
    if not correct.all():  # as simulate: 3 when some start did not converge
        raise typer.Exit(EXIT_NOT_CONVERGED)


# --- helpers -------------------------------------------------------------------------


def _snapshots(plot: Path, run, formation, compared, p0, t_end: float, samples: int, start: str):
    """Snapshots of sample 0 (`p0`, shape (1, n, 2)); with `compared`, one row per law."""
    import numpy as np

    from swarm.tools.plots import offline as plots_offline

    # Samples do not interact (each has its own steps), so re-running sample 0 alone,
    # recording only the snapshot times, gives its exact trajectory without keeping
    # the whole batch's.
    shown = np.array([t for t in SNAPSHOT_TIMES if t < t_end] + [t_end])
    again = run(formation, p0, t_end, times=shown, record=True)
    if compared is None:
        title = f"{formation.config.name}: {_law_label(formation, False)}, sample 0 of {samples}"
        _plot(plot, plots_offline.snapshots, formation, shown, again.trajectory[:, 0], plot, title)
        return
    other = run(compared, p0, t_end, times=shown, record=True)
    rows = [(_law_label(f), r.trajectory[:, 0]) for f, r in ((formation, again), (compared, other))]
    title = f"{formation.config.name}: sample 0 of {start}, the same start for both laws"
    _plot(plot, plots_offline.law_rows, formation, shown, rows, plot, title)


def _overridden(formation_config, **changes):
    """The config with --K / --law applied; its problems (an unknown law) are ConfigErrors."""
    from swarm.formation.config import with_overrides

    return with_overrides(formation_config, **changes)


def _law_label(formation, name_default: bool = True) -> str:
    """`law NAME, K = ...`: the law's name (unless the default and not asked for), and K
    unless the law ignores it."""
    from swarm.formation.laws import DEFAULT_LAW

    config = formation.config
    parts = [f"law {config.law}"] if name_default or config.law != DEFAULT_LAW else []
    if config.law != "distance_only":  # the one law that ignores K
        parts.append(f"K = {config.K:g}")
    return ", ".join(parts)


def pinned_root(formation):
    """The root triangle's i, j at (-1, 0), (1, 0) and where k then belongs."""
    import numpy as np

    i, j, k = formation.triangles[0]
    t_i, t_j, t_k = (formation.target[a - 1] for a in (i, j, k))
    # the similarity taking t_i -> (-1, 0), t_j -> (1, 0), in complex numbers
    z_i, z_j, z_k = (complex(*p) for p in (t_i, t_j, t_k))
    z = (2 * (z_k - z_i) / (z_j - z_i)) - 1
    return np.array([[-1.0, 0.0], [1.0, 0.0]]), np.array([z.real, z.imag])


def pinned_triangle(formation_config, K: float, target_k):
    from swarm.formation.config import parse_config
    from swarm.formation.graph import Formation

    document = {
        "name": f"{formation_config.name}-root",
        "d": 2.0,
        "K": K,
        "kappa": formation_config.kappa,
        "v_max": formation_config.v_max,
        "law": formation_config.law,
        "triangles": [[1, 2, 3]],
    }
    if not _is_equilateral(target_k):
        document["target"] = {
            1: [-1.0, 0.0],
            2: [1.0, 0.0],
            3: [float(target_k[0]), float(target_k[1])],
        }
    return Formation(parse_config(document))


def _is_equilateral(target_k) -> bool:
    return abs(target_k[0]) < 1e-9 and abs(target_k[1] - math.sqrt(3)) < 1e-9


def read_initial(path: Path, n: int):
    """--init FILE.json: a list of samples, each a list of n [x, y] in id order."""
    import numpy as np

    try:
        data = json.loads(path.read_text())
    except OSError as error:
        fail(f"{path}: cannot read ({error.strerror or error})")
    except UnicodeDecodeError:
        fail(f"{path}: not a text file (expected JSON)")
    except json.JSONDecodeError as error:
        fail(f"{path}:{error.lineno}: not valid JSON ({error.msg})")
    shape_help = (
        f"expected a list of samples, each a list of {n} [x, y] (one per agent, in id order)"
    )
    if not isinstance(data, list) or not data:
        fail(f"{path}: {shape_help}")
    for s, sample in enumerate(data):
        if not isinstance(sample, list) or len(sample) != n:
            got = f"{len(sample)} entries" if isinstance(sample, list) else type(sample).__name__
            fail(f"{path}: sample {s} has {got}; {shape_help}")
        for a, point in enumerate(sample, start=1):
            ok = (
                isinstance(point, list)
                and len(point) == 2
                and all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    for v in point
                )
            )
            if not ok:
                fail(
                    f"{path}: sample {s}, agent {a}: expected [x, y] with two finite numbers, got {json.dumps(point)}"
                )
    return np.array(data, dtype=float)


def results_json(formation, result, t_end: float, seed, init) -> dict:
    from swarm.formation.metrics import EDGE_TOL

    def number(value):
        return None if math.isnan(value) else float(value)

    return {
        "config": formation.config.name,
        "ids": formation.ids,
        "law": formation.config.law,
        "K": formation.config.K,
        "kappa": formation.config.kappa,
        "v_max": formation.config.v_max,
        "t_end": t_end,
        "samples": result.samples,
        "seed": seed,
        "init": None if init is None else str(init),
        "edge_tol": EDGE_TOL,
        "integrator": "Dormand-Prince 5(4), error control per sample",
        "all_converged": bool(result.converged.all()),
        "final_positions": result.final_positions.tolist(),
        "converged": [bool(c) for c in result.converged],
        "convergence_time": [number(t) for t in result.convergence_time],
        "flipped_triangles": [[list(c) for c in flips] for flips in result.flipped_triangles],
        "flipped_samples": sum(1 for flips in result.flipped_triangles if flips),
        "max_edge_error": [float(e) for e in result.max_edge_error],
    }


def verdict_text(formation, result, t_end: float, collisions=None) -> str:
    import numpy as np

    count, total = int(result.converged.sum()), result.samples
    name = formation.config.name
    lines = [
        f"{name}: {count} of {total} sample{'s' if total != 1 else ''} converged by t = {t_end:g} s "
        f"({_law_label(formation, name_default=False)}; "
        f"converged = every one of {len(formation.edges)} edges within 1 % and "
        f"all {len(formation.cliques)} triangles counter-clockwise)"
    ]
    if count:
        settled = result.convergence_time[result.converged]
        lines.append(
            f"  convergence time: median {np.median(settled):.3g} s, max {settled.max():.3g} s; "
            f"worst final edge error {result.max_edge_error[result.converged].max():.2g}"
        )
    failed = np.flatnonzero(~result.converged)
    flipped_samples = sum(1 for flips in result.flipped_triangles if flips)
    if flipped_samples:
        lines.append(f"  {flipped_samples} of {total} samples end with flipped triangles")
    for b in failed[:10]:
        flips = result.flipped_triangles[b]
        why = [f"max edge error {100 * result.max_edge_error[b]:.3g} %"]
        if flips:
            shown = ", ".join(str(c) for c in flips[:4]) + (", ..." if len(flips) > 4 else "")
            why.insert(0, f"{len(flips)} triangle{'s' if len(flips) != 1 else ''} flipped {shown}")
        lines.append(f"  sample {b}: not converged: {'; '.join(why)}")
    if len(failed) > 10:
        lines.append(f"  ... and {len(failed) - 10} more")
    if collisions is not None:
        lines.append(collisions.line)
    if collisions is not None and collisions.any:
        lines.append(f"verdict: NOT converged (collided: {collisions.count} of {total})")
    else:
        lines.append(
            "verdict: converged"
            if count == total
            else f"verdict: NOT converged ({total - count} of {total})"
        )
    return "\n".join(lines)


def _plot(path: Path, draw, *args):
    with cannot_write(path, "the plot"):
        draw(*args)


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate)
    app.command("plot-basin")(plot_basin)
