"""Peer-mode figures of docs/exchange.md, from the peer twin (lockstep-exact).

python benchmarks/exchange_figures.py heading|heading2|position|range
python benchmarks/exchange_figures.py contention 10,30,100,300,1000
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from swarm.formation.exchange import peer_links
from swarm.formation.exchange_twin import _PeerRun
from swarm.formation.graph import Formation
from swarm.formation.twin import run_twin
from swarm.formation.verdict import verdict_from_states
from swarm.runtime.run_config import parse_config

SATURATED = Path(__file__).resolve().parents[1] / "configs" / "paper-fig1-saturated.yaml"
SEEDS = 5


def median(values) -> str:
    return f"{np.median(values):.3g}" if values else "-"


def summary(verdicts) -> tuple[int, str, str, str]:
    converged = sum(bool(v["converged"]) for v in verdicts)
    times = [v["convergence_time"] for v in verdicts if v.get("convergence_time") is not None]
    steady = [
        v["steady_error"]["median"]
        for v in verdicts
        if isinstance(v.get("steady_error"), dict) and v["steady_error"].get("median") is not None
    ]
    final = [
        v["final_max_edge_error"] for v in verdicts if v.get("final_max_edge_error") is not None
    ]
    return converged, median(times), median(steady), median(final)


def localisation_table(cases) -> None:
    print(
        "| localisation | converged | convergence time (s) | steady error | final max edge error |"
    )
    print("|---|---|---|---|---|")
    for label, localisation in cases:
        data = yaml.safe_load(SATURATED.read_text())
        configs = [
            parse_config(dict(data, exchange="peer", seed=s, localisation=localisation))
            for s in range(SEEDS)
        ]
        batch = run_twin(configs, 30.0)
        converged, t, steady, final = summary([batch.verdict(i) for i in range(SEEDS)])
        print(f"| {label} | {converged}/{SEEDS} | {t} | {steady} | {final} |", flush=True)


def range_table(radio_range: float = 3.0) -> None:
    print("| scale d | d / range | converged (of 3) | convergence time (s) | delivery at the end |")
    print("|---|---|---|---|---|")
    for d in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5):
        configs = []
        for s in range(3):
            data = yaml.safe_load(SATURATED.read_text())
            data.update(exchange="peer", seed=s, d=d, v_max=5.0 * d)
            data["channel"] = {"range": radio_range, "exponent": 3.0, "shadowing_db": 4.0}
            data["initial"] = {"seed": 1, "box": [-d, -d, 3 * d, 3 * d]}
            configs.append(parse_config(data))
        batch = run_twin(configs, 30.0)
        converged, t, _, _ = summary([batch.verdict(i) for i in range(3)])
        p = batch.positions(0)[-1]
        links = peer_links(Formation(configs[0]))
        ratio = np.mean(
            [configs[0].channel.delivery(float(np.hypot(*(p[r - 1] - p[s - 1])))) for s, r in links]
        )
        print(f"| {d:g} | {d / radio_range:.2f} | {converged}/3 | {t} | {ratio:.2f} |", flush=True)


def contention_table(sizes) -> None:
    print("| N | radio | converged | convergence time (s) | delivery ratio | twin wall s |")
    print("|---|---|---|---|---|---|")
    radios = (
        ("32 slots, all hear all", {"slots": 32, "budget_hz": 50.0}),
        ("32 slots, range 4 d", {"slots": 32, "budget_hz": 50.0, "range": 4.0}),
    )
    for n in sizes:
        made = subprocess.run(
            ["swarm", "make-config", "lattice", "--n", str(n)],
            capture_output=True,
            text=True,
            check=True,
        )
        base = yaml.safe_load(made.stdout)
        for label, channel in radios:
            config = parse_config(dict(base, exchange="peer", channel=channel))
            began = time.perf_counter()
            run = _PeerRun(config, config.seed, 20.0)
            times, states = run.run()
            wall = time.perf_counter() - began
            verdict = verdict_from_states(run.formation, times, states)
            links = run.channel.summary().values()
            ratio = sum(x["delivered"] for x in links) / sum(x["sent"] for x in links)
            print(
                f"| {n} | {label} | {verdict['converged']} | {verdict.get('convergence_time')} "
                f"| {ratio:.3f} | {wall:.0f} |",
                flush=True,
            )


def main(what: str, *rest: str) -> None:
    if what == "heading":
        localisation_table(
            [(f"heading bias {b} deg", {"heading_bias_deg": b}) for b in (0, 5, 15, 30)]
        )
    elif what == "heading2":
        localisation_table(
            [(f"heading bias {b} deg", {"heading_bias_deg": b}) for b in (80, 95, 120)]
            + [(f"heading noise {b} deg", {"heading_noise_deg": b}) for b in (5, 15)]
        )
    elif what == "position":
        localisation_table(
            [
                ("white noise 0.01", {"noise": 0.01}),
                ("own bias 0.05 (tau 60 s)", {"bias_sigma": 0.05}),
                ("own bias 0.05 (tau 2 s)", {"bias_sigma": 0.05, "bias_tau": 2.0}),
                ("common bias 1.0", {"common_bias_sigma": 1.0}),
            ]
        )
    elif what == "range":
        range_table()
    elif what == "contention":
        contention_table([int(x) for x in rest[0].split(",")])
    else:
        raise SystemExit(f"error: unknown table {what!r}")


if __name__ == "__main__":
    main(*sys.argv[1:])
