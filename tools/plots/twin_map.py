"""The figure of docs/twin.md: a sweep's success rate over delay x loss, one panel per K,
with the sampled loop's certified delay margin and the continuous-time estimate.

    python -m swarm.tools.plots.twin_map SWEEP_DIR CONFIG OUT.png [--rate-hz 50]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def figure(sweep: Path, config_path: Path, out: Path, rate_hz: float = 50.0) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from swarm.formation.config import with_overrides
    from swarm.formation.graph import Formation
    from swarm.formation.sampled import certify_sampled
    from swarm.runtime.run_config import load_config

    results = json.loads((sweep / "results.json").read_text())
    rows, v_max = results["cells"], results["settings"]["config"].get("v_max")
    base = load_config(config_path)
    gains = sorted({r["K"] for r in rows})
    delays = sorted({r["delay_ms"] for r in rows})
    drops = sorted({r["drop"] for r in rows})
    fig, axes = plt.subplots(
        1, len(gains), figsize=(3.2 * len(gains), 4.2), sharey=True, constrained_layout=True
    )
    for ax, K in zip(np.atleast_1d(axes), gains):
        grid = np.full((len(delays), len(drops)), np.nan)
        for r in rows:
            if r["K"] == K and r["success_rate"] is not None:
                grid[delays.index(r["delay_ms"]), drops.index(r["drop"])] = r["success_rate"]
        step = delays[1] - delays[0]
        ax.imshow(
            grid,
            origin="lower",
            aspect="auto",
            cmap="RdYlGn",
            vmin=0,
            vmax=1,
            extent=(-0.5, len(drops) - 0.5, delays[0] - step / 2, delays[-1] + step / 2),
        )
        sampled = certify_sampled(Formation(with_overrides(base, K=K)), rate_hz)
        margin = sampled.margin_s * 1e3
        estimate = (
            min(m.continuous_estimate_s for m in sampled.loops if m.continuous_estimate_s) * 1e3
        )
        ax.axhline(margin, color="black", lw=2, label=f"sampled margin {margin:g} ms")
        ax.axhline(estimate, color="blue", ls="--", lw=1.5, label=f"a 2D < pi/2: {estimate:.0f} ms")
        every = -(-len(drops) // 7)  # at most 7 labels, so they do not overlap
        ax.set_xticks(range(0, len(drops), every), [f"{p:g}" for p in drops[::every]])
        ax.set_xlabel("loss probability per message")
        ax.set_title(f"K = {K:g}")
        ax.legend(loc="upper right", fontsize=7)
    np.atleast_1d(axes)[0].set_ylabel("one-way delay (ms)")
    limit = "no speed limit" if v_max is None else f"v_max = {v_max:g}"
    seconds = results["settings"]["duration"]
    fig.suptitle(
        f"{base.name} ({limit}): share of runs converged in {seconds:g} s (green: all), "
        "twin, lockstep",
        fontsize=10,
    )
    fig.savefig(out, dpi=80)
    plt.close(fig)


if __name__ == "__main__":
    args = sys.argv[1:]
    rate = float(args[args.index("--rate-hz") + 1]) if "--rate-hz" in args else 50.0
    figure(Path(args[0]), Path(args[1]), Path(args[2]), rate)
