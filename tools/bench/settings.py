"""What the runtime benchmarks share: the configs they run and the transport they use.

The floor (`zenoh_rtt_us`) and the runtime figures must use the same zenoh
settings, so both take them from here: the transport section of the paper's
config, which is what `swarm up configs/paper-fig1.yaml` uses.
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "paper-fig1.yaml"


def paper_config():
    from swarm.runtime.run_config import load_config

    return load_config(PAPER)


def bench_transport():
    return paper_config().transport


# `bridge_rss_growth_mb_per_hour` (tools/bench/bridge_rss.py): wall s of warm-up after the
# plant starts, then of the window whose resident memory is sampled and fitted;
# `python -m swarm.tools.bench.bridge_rss --warmup S --window S` overrides them.
RSS_WARMUP_S = 30.0
RSS_WINDOW_S = 120.0
