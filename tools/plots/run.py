"""The picture of one recorded run: trajectories, edge error over time, final formation."""

from __future__ import annotations

from pathlib import Path

import numpy as np

RIGHT_SIDE = "#3b73e8"
FLIPPED = "#e23b3b"


def plot_run(run, output: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    from swarm.formation.metrics import EDGE_TOL, clique_areas, edge_errors
    from swarm.formation.verdict import verdict_from_states

    formation = run.formation
    times, positions = run.times, run.positions
    verdict = verdict_from_states(formation, times, positions)
    final = positions[-1]
    colours = plt.get_cmap("tab10" if formation.n <= 10 else "tab20")

    fig, (ax_paths, ax_error, ax_final) = plt.subplots(
        1, 3, figsize=(16, 5.4), gridspec_kw={"width_ratios": [1, 1.25, 1]}
    )

    # Trajectories
    for k, agent in enumerate(formation.ids):
        colour = colours(k % colours.N)
        ax_paths.plot(positions[:, k, 0], positions[:, k, 1], color=colour, lw=1.2, alpha=0.9)
        ax_paths.plot(*positions[0, k], "o", color=colour, ms=5, mfc="white", mew=1.5)
        ax_paths.plot(*final[k], "o", color=colour, ms=6)
        ax_paths.annotate(
            str(agent), final[k], xytext=(4, 4), textcoords="offset points", fontsize=8
        )
    ax_paths.set_title("trajectories (open: start, filled: end)")
    _square(ax_paths, positions.reshape(-1, 2))

    # Edge errors over time, log scale
    errors = edge_errors(formation, positions)  # (T, E)
    floor = 1e-12
    for e in range(errors.shape[1]):
        ax_error.plot(times, np.maximum(errors[:, e], floor), color="0.6", lw=0.6, alpha=0.7)
    ax_error.plot(
        times, np.maximum(errors.max(axis=1), floor), color="black", lw=1.8, label="max over edges"
    )
    ax_error.plot([], [], color="0.6", lw=0.6, label="each edge")
    ax_error.axhline(EDGE_TOL, color="tab:green", ls="--", lw=1, label=f"tolerance {EDGE_TOL:g}")
    if verdict["converged"]:
        ax_error.axvline(verdict["convergence_time"], color="tab:green", lw=1, alpha=0.7)
        ax_error.annotate(
            f"converged {verdict['convergence_time']:.2f} s",
            (verdict["convergence_time"], EDGE_TOL),
            xytext=(4, 6),
            textcoords="offset points",
            fontsize=8,
            color="tab:green",
        )
    flipped_any = clique_areas(formation, positions).min(axis=1) <= 0
    if flipped_any.any():
        ax_error.fill_between(
            times,
            0,
            1,
            where=flipped_any,
            color=FLIPPED,
            alpha=0.12,
            transform=ax_error.get_xaxis_transform(),
            label="some clique flipped",
        )
    ax_error.set_yscale("log")
    worst = errors.max(axis=1)
    worst = worst[np.isfinite(worst) & (worst > 0)]
    if len(worst):  # per-edge curves dip to 0 where an edge crosses its length; don't chase them
        ax_error.set_ylim(max(worst.min() / 30, floor), max(worst.max() * 3, EDGE_TOL * 10))
    ax_error.set_xlabel("plant time (s)")
    ax_error.set_ylabel("relative edge error  | |p_i - p_j| - d_ij | / d_ij")
    ax_error.set_title("edge error over time")
    ax_error.grid(True, which="major", alpha=0.3)
    ax_error.legend(loc="upper right", fontsize=8)
    if run.truncated:
        ax_error.axvline(times[-1], color="tab:orange", lw=1.5)
        ax_error.annotate(
            "recording ends",
            (times[-1], 0.5),
            xycoords=("data", "axes fraction"),
            rotation=90,
            ha="right",
            va="center",
            fontsize=8,
            color="tab:orange",
        )

    # Final formation: cliques filled by orientation, edges, agents
    areas = clique_areas(formation, final)
    for clique, area in zip(formation.cliques, areas):
        corners = final[np.array(clique) - 1]
        right = area > 0
        ax_final.add_patch(
            Polygon(
                corners,
                closed=True,
                facecolor=RIGHT_SIDE if right else FLIPPED,
                alpha=0.25 if right else 0.45,
                edgecolor="none",
            )
        )
    final_errors = edge_errors(formation, final)
    for (a, b), error in zip(formation.edges, final_errors):
        pa, pb = final[a - 1], final[b - 1]
        ax_final.plot(
            [pa[0], pb[0]],
            [pa[1], pb[1]],
            color="black" if error <= EDGE_TOL else "tab:orange",
            lw=1.5,
            zorder=2,
        )
    for k, agent in enumerate(formation.ids):
        ax_final.plot(*final[k], "o", color=colours(k % colours.N), ms=14, mec="black", zorder=3)
        ax_final.annotate(
            str(agent), final[k], ha="center", va="center", fontsize=8, weight="bold", zorder=4
        )
    ax_final.set_title(f"final formation, t = {times[-1]:.2f} s")
    _square(ax_final, final)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    ax_final.legend(
        handles=[
            Patch(facecolor=RIGHT_SIDE, alpha=0.4, label="clique oriented as target"),
            Patch(facecolor=FLIPPED, alpha=0.6, label="clique flipped (reflected)"),
            Line2D([], [], color="tab:orange", lw=1.5, label=f"edge off by > {EDGE_TOL:g}"),
        ],
        loc="best",
        fontsize=7,
        framealpha=0.85,
    )

    from swarm.tools.wording import flips_text

    state = (
        f"converged at {verdict['convergence_time']:.2f} s"
        if verdict["converged"]
        else "did not converge"
    )
    error = verdict["final_max_edge_error"]
    error_text = "n/a" if error is None else f"{100 * error:.3f} %"  # as the CLI prints it
    title = (
        f"{run.config.name} — run {run.run_id} ({run.info.get('mode', '?')}), {formation.n} agents: "
        f"{state}; final max edge error {error_text}; {flips_text(verdict)}"
    )
    if run.truncated:
        title += "\nINCOMPLETE RECORDING: " + run.reason
    fig.suptitle(title, fontsize=11, color="tab:red" if run.truncated else "black")
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    plt.close(fig)


def _square(ax, points: np.ndarray) -> None:
    """Equal scales on both axes, framing every finite point."""
    points = points[np.isfinite(points).all(axis=1)]
    ax.grid(True, alpha=0.3)
    if len(points):
        lo, hi = points.min(axis=0), points.max(axis=0)
        centre = (lo + hi) / 2
        half = 0.55 * max(float((hi - lo).max()), 1e-6)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal", adjustable="box")
