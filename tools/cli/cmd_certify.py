"""`swarm certify`: which K is safe for every triangle of a formation (see formation/certify.py).

Exit codes: 0 when the gain is safe for every triangle (the correct point is the only
stable equilibrium of every newly added agent with its parents pinned), 3 when some
triangle is not safe at that gain (each named in a warning), 1 on errors.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import typer

from swarm.runtime.exit_codes import EXIT_UNSAFE
from swarm.tools.errors import fail, load_config_or_fail, positive, user_errors


def _gain(value: float) -> str:
    return "never" if math.isinf(value) else f"{value:.6f}"


def _interval(lo: float, hi: float) -> str:
    return f"[{lo:.6g}, {'inf' if math.isinf(hi) else f'{hi:.6g}'})"


def _name(triangle) -> str:
    return "(" + ", ".join(str(a) for a in triangle) + ")"


def _table(certificate, source: str) -> list[str]:
    rows = [("triangle", "agent", "K_unique", "K_safe", "K", "status")]
    for report in certificate.triangles:
        th = report.thresholds
        rows.append(
            (
                _name(report.triangle.triangle),
                str(report.triangle.triangle[2]),
                _gain(th.K_unique),
                _gain(th.K_safe),
                f"{report.K:g}",
                "ok" if report.safe_at_K else "WARN",
            )
        )
    widths = [max(len(row[c]) for row in rows) for c in range(len(rows[0]))]
    count = len(certificate.triangles)
    lines = [
        f"certify {source}: {count} triangle{'s' if count != 1 else ''}, K = {certificate.K:g}"
    ]
    lines += ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
    for report in certificate.triangles:
        th, name = report.thresholds, _name(report.triangle.triangle)
        crossing = th.single_crossing
        if not crossing["unique"]:
            spans = ", ".join(_interval(*iv) for iv in th.unique_intervals) or "no K"
            lines.append(
                f"note: triangle {name}: the correct point is the only equilibrium for K in {spans}"
            )
        if not crossing["safe"]:
            spans = ", ".join(_interval(*iv) for iv in th.safe_intervals) or "no K"
            lines.append(
                f"note: triangle {name}: the correct point is the only stable equilibrium for K in {spans}"
            )
        if not th.limit_resolved:
            lines.append(
                f"note: triangle {name}: above K = {th.K_range[1]:g} the result is not resolved"
            )
    worst_u, worst_s = certificate.worst("K_unique"), certificate.worst("K_safe")
    lines.append(
        f"formation: K_unique = {_gain(worst_u.thresholds.K_unique)} (triangle {_name(worst_u.triangle.triangle)}), "
        f"K_safe = {_gain(worst_s.thresholds.K_safe)} (triangle {_name(worst_s.triangle.triangle)})"
    )
    unsafe = [_name(r.triangle.triangle) for r in certificate.triangles if not r.safe_at_K]
    if unsafe:
        lines.append(
            f"WARN: K = {certificate.K:g} is not safe for {len(unsafe)} of {count}: {', '.join(unsafe)}"
        )
    else:
        lines.append(f"ok: K = {certificate.K:g} is safe for every triangle")
    lines.append(SCOPE)
    return lines


SCOPE = (
    "scope: this certifies the equilibria of the continuous-time flow p' = u (what "
    "`swarm simulate` integrates), not the sampled loop of `swarm up`, where each command is "
    "held for a control period and may be delayed or lost; `swarm validate` warns when the "
    "start is too fast for that loop"
)


def _equilibria_lines(report) -> list[str]:
    t = report.triangle
    i, j, k = t.triangle
    a = t.half_base
    lines = [
        f"triangle {_name(t.triangle)}, agent {k}, K = {report.K:g}: {len(report.equilibria)} equilibria "
        f"(pinned frame: p_{i} = ({-a:g}, 0), p_{j} = ({a:g}, 0))"
    ]
    for e in report.equilibria:
        x, y = e.position
        low, high = e.eigenvalues
        tag = "  correct" if e.correct else ""
        lines.append(
            f"  ({x:+.6f}, {y:+.6f})  {e.kind:<10s} eigenvalues ({low:+.6g}, {high:+.6g}){tag}"
        )
    check = report.cross_check
    lines.append(
        f"  checked: no equilibrium beyond r = {check['radius']:.4g}; dense Newton from {check['starts']} starts "
        f"found {check['dense_found']}, {check['missed']} missed by the algebraic solve"
    )
    return lines


def _warnings(certificate) -> list[str]:
    lines = []
    for report in certificate.triangles:
        if report.safe_at_K:
            continue
        t, th = report.triangle, report.thresholds
        wrong = ", ".join(
            f"({e.position[0]:+.4f}, {e.position[1]:+.4f})" for e in report.wrong_stable
        )
        if math.isinf(th.K_safe):
            why = "no gain above some K is safe for this shape"
            if th.safe_intervals:
                why += "; safe only for K in " + ", ".join(
                    _interval(*iv) for iv in th.safe_intervals
                )
        else:
            why = f"K_safe = {th.K_safe:.6f}"
        lines.append(
            f"warning: triangle {_name(t.triangle)}: K = {report.K:g} is not safe ({why}); agent {t.triangle[2]} "
            f"can settle at a wrong stable point {wrong} in the pinned frame"
        )
    return lines


def certify(
    config: Path = typer.Argument(..., help="formation YAML file"),
    K: Optional[float] = typer.Option(
        None, "--K", help="gain to check and list equilibria at (default: the config's K)"
    ),
    as_json: bool = typer.Option(False, "--json", help="print the certificate as JSON"),
    plot: Optional[Path] = typer.Option(
        None,
        "--plot",
        help="write K_unique and K_safe over triangle shapes to this figure (PNG, SVG, ...)",
    ),
    rate_hz: Optional[float] = typer.Option(
        None,
        "--rate-hz",
        help="also certify the sampled loop at this control rate (docs/twin.md)",
    ),
    delay_ms: Optional[float] = typer.Option(
        None, "--delay-ms", help="with --rate-hz: is this one-way delay inside?"
    ),
) -> None:
    """Certify the gain K per triangle: K_unique, K_safe, and every equilibrium at K.

    Without --rate-hz it certifies the continuous-time flow's equilibria, not the sampled
    loop that `swarm up` runs (commands held per control period, delay, loss). With
    --rate-hz, also the sampled loop's delay margin per triangle (and whether --delay-ms
    is inside it). Exit 0 when K is safe for every triangle (and the delay is inside), 3
    when not, 1 on errors.
    """
    positive("--K", K)
    positive("--rate-hz", rate_hz)
    if delay_ms is not None and rate_hz is None:
        fail("--delay-ms: give --rate-hz too (the delay margin belongs to a sampled loop)")
    if delay_ms is not None and not (math.isfinite(delay_ms) and delay_ms >= 0):
        fail(f"--delay-ms: {delay_ms:g} must be >= 0")
    if plot is not None:
        from swarm.tools.plots.formats import check_figure_path

        check_figure_path(plot, "--plot")
    base = load_config_or_fail(config)
    if base.law != "hierarchical":
        fail(
            f"certify: certifies the gain K of the hierarchical law only; "
            f"{config} has law {base.law!r}"
        )

    from swarm.formation.certify import SolverError
    from swarm.formation.certify import certify as run_certify
    from swarm.formation.graph import Formation

    with user_errors(SolverError, prefix="certify"):
        certificate = run_certify(Formation(base), K)
    sampled = None
    if rate_hz is not None:
        sampled = _sampled(base, K, rate_hz, delay_ms)
    if as_json:
        document = {"config": str(config), "name": base.name, **certificate.as_dict()}
        if sampled is not None:
            document["sampled"] = sampled.as_dict()
        typer.echo(json.dumps(document, indent=2, allow_nan=False))
    else:
        for line in _table(certificate, str(config)):
            typer.echo(line)
        if K is not None:
            for report in certificate.triangles:
                for line in _equilibria_lines(report):
                    typer.echo(line)
        if sampled is not None:
            for line in sampled_lines(sampled, base.d):
                typer.echo(line)
    for line in _warnings(certificate):
        typer.echo(line, err=True)
    if plot is not None:
        write_plot(plot, certificate)
        if not as_json:
            typer.echo(f"plot: {plot}")
    if not certificate.ok or (sampled is not None and sampled.delay_inside is False):
        raise typer.Exit(EXIT_UNSAFE)


START_STEP_LIMIT = 0.5  # a first step beyond half an edge per tick is far outside the linear regime


def _sampled(base, K, rate_hz, delay_ms):
    from swarm.formation.config import with_overrides
    from swarm.formation.errors import ConfigError
    from swarm.formation.graph import Formation
    from swarm.formation.sampled import certify_sampled

    try:
        config = with_overrides(base, K=K, rate_hz=rate_hz)
        delay_s = None if delay_ms is None else delay_ms / 1e3
        return certify_sampled(Formation(config), rate_hz, delay_s)
    except (ConfigError, ValueError) as error:
        fail(f"--rate-hz: {getattr(error, 'lines', [str(error)])[0]}")


def sampled_lines(sampled, d: float) -> list[str]:
    """The sampled loop's margin, as `swarm certify --rate-hz` prints it."""
    period_ms = 1e3 / sampled.rate_hz
    lines = [
        f"sampled loop at {sampled.rate_hz:g} Hz (hold {period_ms:g} ms, "
        f"plant {sampled.plant_hz:g} Hz), linearised at the target with parents pinned:"
    ]
    for m in sampled.loops:
        eig = ", ".join(
            f"{z.real + 0.0:.4g}" if abs(z.imag) < 1e-12 else f"{z.real:.4g}{z.imag:+.4g}i"
            for z in m.eigenvalues
        )
        if m.max_delay_s is None:
            margin = "unstable even without delay"
        else:
            margin = f"stable up to {m.max_delay_s * 1e3:g} ms one way"
            if m.limited_by_staleness:
                margin += f" (then stale_after = {sampled.stale_after:g} s freezes the agent)"
        estimate = (
            ""
            if m.continuous_estimate_s is None
            else f"; continuous-time estimate a*2D < pi/2: {m.continuous_estimate_s * 1e3:.3g} ms"
        )
        lines.append(f"  agent {m.agent}, {m.loop}: eigenvalues ({eig}); {margin}{estimate}")
    worst = sampled.worst
    margin = "none" if sampled.margin_s is None else f"{sampled.margin_s * 1e3:g} ms"
    lines.append(f"sampled margin: {margin} one-way delay (agent {worst.agent}, {worst.loop})")
    start = sampled.start
    lines.append(
        f"start: from the initial box the largest step |u|*T is {start.step_over_d:.3g} d "
        f"(agent {start.agent}); the linearisation does not cover it"
    )
    if start.step_over_d > START_STEP_LIMIT:
        if start.saturated_step_over_d is None:
            bound = START_STEP_LIMIT * d * sampled.rate_hz
            lines.append(
                f"start: only v_max can make this start safe (no v_max set; v_max = "
                f"{bound:g} would bound the step to {START_STEP_LIMIT:g} d)"
            )
        else:
            lines.append(
                f"start: only v_max can make this start safe; v_max bounds the step to "
                f"{start.saturated_step_over_d:.3g} d"
            )
    lines.append(
        "note: the continuous-time certificate above is not the sampled loop's; "
        "this margin is for the loop at this rate, hold and delay"
    )
    if sampled.delay_s is not None:
        where = "inside" if sampled.delay_inside else "OUTSIDE"
        lines.append(f"delay {sampled.delay_s * 1e3:g} ms: {where} the sampled margin ({margin})")
    return lines


def write_plot(path: Path, certificate=None, nx: int = 81, ny: int = 40) -> None:
    """Heatmaps of K_unique and K_safe over the apex position, base from (-1, 0) to (1, 0)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import LogNorm

    from swarm.formation.certify import threshold_map

    xs = np.linspace(-4.0, 4.0, nx)
    ys = np.linspace(0.05, 4.0, ny)
    maps = threshold_map(xs, ys, K_min=1e-4)
    edge = 2 * math.sqrt(2)
    fig, axes = plt.subplots(2, 1, figsize=(10, 10.5), constrained_layout=True)
    titles = (
        "K_unique: above it the correct point is the only equilibrium",
        "K_safe: above it the correct point is the only stable equilibrium",
    )
    box = dict(boxstyle="round,pad=0.25", fc="white", ec="none", alpha=0.85)
    axes[0].annotate(
        "jump: above this arc a saddle and a maximum\n(harmless) survive to larger K; K_safe has no jump",
        (-2.0, 1.68),
        (-2.7, 3.25),
        fontsize=8,
        bbox=box,
        zorder=5,
        arrowprops=dict(arrowstyle="->", color="black", lw=0.8),
    )
    for ax, values, title in zip(axes, maps, titles):
        shown = np.where(np.isfinite(values), values, np.nan)
        finite = values[np.isfinite(values)]
        norm = LogNorm(vmin=max(finite.min(), 1e-3), vmax=finite.max())
        ax.set_facecolor("0.85")
        ax.add_patch(plt.Rectangle((-4.5, 0), 9, 5, fill=False, hatch="//", edgecolor="0.65", lw=0))
        mesh = ax.pcolormesh(xs, ys, shown, norm=norm, cmap="viridis", shading="nearest")
        levels = [
            v for v in (0.01, 0.1, 0.5, 1.0, 1.5, 2.0, 5.0, 10.0) if finite.min() < v < finite.max()
        ]
        contours = ax.contour(xs, ys, shown, levels=levels, colors="white", linewidths=0.8)
        ax.clabel(contours, fmt="%g", fontsize=8)
        bar = fig.colorbar(mesh, ax=ax, shrink=0.95, pad=0.01)
        bar.set_label("gain K (log scale)")
        for sign in (-1, 1):
            ax.axvline(sign * edge, color="black", ls="--", lw=1)
            ax.text(
                sign * (edge + 4) / 2,
                2.0,
                "never:\nevery large K\nkeeps a wrong\nstable point",
                fontsize=8,
                ha="center",
                va="center",
                bbox=box,
            )
        ax.text(edge, 3.9, " |x| = 2\u221a2", fontsize=8, va="top")
        ax.plot([-1, 1], [0.02, 0.02], color="red", lw=3, solid_capstyle="butt", clip_on=False)
        ax.plot([-1, 1], [0.02, 0.02], "o", color="red", ms=7, clip_on=False)
        ax.text(
            0,
            0.42,
            "pinned parents i (-1, 0) and j (1, 0)",
            color="darkred",
            ha="center",
            fontsize=8,
            bbox=box,
        )
        ax.plot([0], [math.sqrt(3)], marker="*", color="orange", ms=15, mec="black")
        ax.annotate(
            "equilateral (the paper)",
            (0, math.sqrt(3)),
            (0.35, 2.25),
            fontsize=8,
            bbox=box,
            arrowprops=dict(arrowstyle="-", color="black", lw=0.6),
        )
        if certificate is not None:
            for report in certificate.triangles:
                apex = report.triangle.apex / report.triangle.half_base
                if 0 < apex[1] <= 4 and abs(apex[0]) <= 4:
                    ax.plot(apex[0], apex[1], "o", mfc="none", mec="white", ms=10, mew=1.8)
        ax.set_xlim(-4, 4)
        ax.set_ylim(0, 4)
        ax.set_aspect("equal")
        ax.set_xlabel("apex x of the target triangle (units of half the base)")
        ax.set_ylabel("apex y (units of half the base)")
        ax.set_title(title, fontsize=11)
    suffix = "; white circles: this config's triangles" if certificate is not None else ""
    fig.suptitle(
        "Certified gains per triangle shape (agent k, parents pinned)" + suffix, fontsize=12
    )
    fig.savefig(path, dpi=100)
    plt.close(fig)


def register(app: typer.Typer) -> None:
    app.command("certify")(certify)
