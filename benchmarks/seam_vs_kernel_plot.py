"""Draw benchmarks/seam_vs_kernel.py's JSON lines side by side (docs/network.md).

python benchmarks/seam_vs_kernel_plot.py RESULTS.jsonl -o docs/network-seam-vs-kernel.png
"""

from __future__ import annotations

import argparse
import json


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results")
    parser.add_argument("-o", "--output", required=True)
    args = parser.parse_args()
    rows = [json.loads(line) for line in open(args.results) if line.startswith("{")]
    rows = [row for row in rows if "rtt_ms" in row]
    points = sorted({(row["loss_pct"], row["delay_ms"]) for row in rows})
    labels = [f"{loss:g} %\n{delay:g} ms" for loss, delay in points]
    modes = ["seam", "tcp", "udp"]
    figure, axes = plt.subplots(1, 3, figsize=(13, 4))
    width = 0.27
    for index, mode in enumerate(modes):
        by_point = {(r["loss_pct"], r["delay_ms"]): r for r in rows if r["mode"] == mode}
        xs = [i + (index - 1) * width for i in range(len(points))]
        got = [by_point.get(p) for p in points]
        axes[0].bar(xs, [g["sense_delivered"] if g else 0 for g in got], width, label=mode)
        axes[1].bar(xs, [g["rtt_ms"]["p99"] if g else 0 for g in got], width, label=mode)
        axes[2].bar(
            xs,
            [(g["convergence_time"] or 0) if g else 0 for g in got],
            width,
            label=mode,
            hatch=None,
        )
        for x, g in zip(xs, got):
            if g and not g["converged"]:
                axes[2].text(x, 0.3, "no", ha="center", rotation=90, fontsize=8)
    axes[0].set_title("measurements that reached the law")
    axes[1].set_title("round trip p99 (ms, log)")
    axes[1].set_yscale("log")
    axes[2].set_title("convergence time (s; 'no': not in 15 s)")
    for axis in axes:
        axis.set_xticks(range(len(points)))
        axis.set_xticklabels(labels, fontsize=8)
        axis.set_xlabel("loss, delay (each way)")
    axes[0].legend()
    figure.tight_layout()
    figure.savefig(args.output, dpi=90)


if __name__ == "__main__":
    main()
