"""Plots of offline simulations: formation snapshots (the paper's Figs. 4-5) and
agent k's trajectories from a grid of starts (Figs. 2-3). matplotlib with the Agg
backend, imported here only, so the CLI stays light until a plot is asked for."""

from __future__ import annotations

from pathlib import Path

import numpy as np

RIGHT, FLIPPED = "#2a9d8f", "#e63946"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_formation(ax, formation, p: np.ndarray, title: str = "", labels: bool = True) -> None:
    """One formation: cliques shaded by orientation, control edges solid, extra
    edges dashed, agents numbered. Collections, so 10,000 agents draw quickly."""
    from matplotlib.collections import LineCollection, PolyCollection

    from swarm.formation.metrics import clique_areas

    areas = clique_areas(formation, p)
    colours = np.where(areas > 0, RIGHT, FLIPPED)
    ax.add_collection(
        PolyCollection(p[formation.clique_index], facecolors=colours, alpha=0.25, linewidths=0)
    )
    control = np.array(formation.control_edges) - 1
    ax.add_collection(
        LineCollection(p[control], colors="0.25", linewidths=1.0 if labels else 0.4, zorder=2)
    )
    if formation.extra_edges:
        extra = np.array(formation.extra_edges) - 1
        ax.add_collection(LineCollection(p[extra], colors="0.45", linewidths=1.0 if labels else 0.4,
                                         linestyles="--", zorder=2))  # fmt: skip
    ax.scatter(*p.T, s=120 if labels else 4, color="white" if labels else "black", edgecolor="black",
               zorder=3, lw=1.0 if labels else 0)  # fmt: skip
    if labels:
        for agent, (x, y) in zip(formation.ids, p):
            ax.annotate(str(agent), (x, y), ha="center", va="center", fontsize=7, zorder=4)
    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title, fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)


def snapshots(formation, times: np.ndarray, states: np.ndarray, path: Path, suptitle: str) -> None:
    """A row-major grid of formation snapshots; states (T, n, 2) at `times`."""
    plt = _pyplot()
    count = len(times)
    cols = min(3, count)
    rows = int(np.ceil(count / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    labels = formation.n <= 60
    for ax, t, p in zip(axes.flat, times, states):
        draw_formation(ax, formation, p, f"t = {t:g} s", labels=labels)
    for ax in list(axes.flat)[count:]:
        ax.axis("off")
    fig.suptitle(suptitle, fontsize=11)
    fig.legend(handles=_snapshot_legend(formation), loc="lower center", ncol=4, fontsize=8,
               frameon=False)  # fmt: skip
    fig.tight_layout(rect=(0, 0.05, 1, 1))  # room for the legend below the grid
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _snapshot_legend(formation) -> list:
    """What the snapshots' colours and line styles mean (as drawn by `draw_formation`)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [
        Patch(color=RIGHT, alpha=0.25, label="clique counter-clockwise (as desired)"),
        Patch(color=FLIPPED, alpha=0.25, label="clique flipped"),
        Line2D([], [], color="0.25", label="controlled edge"),
    ]
    if formation.extra_edges:
        handles.append(
            Line2D([], [], color="0.45", ls="--", label="extra edge (measured, not controlled)")
        )
    return handles


def basin(
    trajectories: np.ndarray,
    correct: np.ndarray,
    pinned: np.ndarray,
    target: np.ndarray,
    wrong: np.ndarray | None,
    path: Path,
    title: str,
) -> None:
    """Agent k's paths (S, T, 2) from a grid of starts, coloured by where they end."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    for path_k, ok in zip(trajectories, correct):
        colour = RIGHT if ok else FLIPPED
        ax.plot(*path_k.T, color=colour, lw=0.8, alpha=0.8)
        ax.plot(*path_k[0], "o", ms=3.5, mfc="white", mec=colour, mew=0.9)
    ax.plot(*pinned.T, "s", color="black", ms=8, zorder=5)
    for name, point in zip("ij", pinned):
        ax.annotate(f"p_{name}", point, textcoords="offset points", xytext=(6, -12))
    ax.plot(*target, "*", color=RIGHT, mec="black", ms=16, zorder=6)
    ax.annotate("correct", target, textcoords="offset points", xytext=(9, 4))
    if wrong is not None:
        ax.plot(*wrong, "X", color=FLIPPED, mec="black", ms=12, zorder=6)
        ax.annotate("wrong (stable)", wrong, textcoords="offset points", xytext=(9, -4))
    from matplotlib.lines import Line2D

    ax.legend(
        handles=[
            Line2D([], [], color=RIGHT, label=f"ends correct ({int(np.sum(correct))})"),
            Line2D([], [], color=FLIPPED, label=f"ends wrong ({int(np.sum(~correct))})"),
            Line2D([], [], ls="", marker="o", mfc="white", mec="0.3", label="start"),
        ],
        loc="lower right",
        fontsize=8,
    )
    starts = trajectories[:, 0]
    span = np.abs(starts).max() * 1.08
    ax.set_xlim(-span, span)
    ax.set_ylim(-span, span)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def law_rows(formation, times: np.ndarray, rows: list, path: Path, suptitle: str) -> None:
    """Snapshots of one start under several laws: `rows` is [(label, states (T, n, 2))],
    one row per law, one column per time of `times` (the paper's Figs. 4-5, side by side)."""
    from swarm.formation.metrics import flipped

    plt = _pyplot()
    cols = len(times)
    fig, axes = plt.subplots(len(rows), cols, figsize=(3.2 * cols, 3.4 * len(rows)), squeeze=False)
    labels = formation.n <= 60
    for axes_row, (label, states) in zip(axes, rows):
        for ax, t, p in zip(axes_row, times, states):
            draw_formation(ax, formation, p, f"t = {t:g} s", labels=labels)
        flips = int(np.sum(flipped(formation, states[-1])))
        end = f"{flips} flipped" if flips else "all triangles right"
        axes_row[0].set_ylabel(f"{label}\n(end: {end})", fontsize=10)
    fig.suptitle(suptitle, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
