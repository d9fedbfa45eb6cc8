"""The fault seam against the kernel on the paper formation (docs/network.md): root.

    python benchmarks/seam_vs_kernel.py --points 10:0,0:50 [--modes seam,tcp,udp] [--duration 15]

Each point is LOSS_PERCENT:DELAY_MS, each way. For each point and mode, one wall-clock
`swarm up` of the paper formation (v_max 2, as tests/test_netns.py deploys it) on three
namespace hosts (the bridge's and two of five agents each):

- seam: the same delay and loss through the fault seam (`--delay-ms`, `--drop`), over TCP;
- tcp, udp: through the kernel (`--impair 'delay=.. loss=..'`) with that zenoh transport.

Prints one JSON line per run: delivered ratios each way and the round trip from the
recording (tools/recording/link_report.py), the verdict's convergence and realtime call.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def config(folder: Path) -> Path:
    import yaml

    from swarm.formation.config import with_overrides
    from swarm.runtime.run_config import load_config

    path = folder / "paper-vmax2.yaml"
    document = with_overrides(load_config(ROOT / "configs" / "paper-fig1.yaml"), v_max=2.0)
    path.write_text(yaml.safe_dump(document.model_dump(mode="json"), sort_keys=False))
    return path


def one_run(folder: Path, mode: str, loss: float, delay: float, duration: float, seed: int):
    from swarm.tools.processes import swarm_command
    from swarm.tools.recording.link_report import link_report
    from swarm.tools.recording.reader import read_run

    record = folder / f"{mode}-{loss:g}-{delay:g}.mcap"
    args = [*swarm_command(), "up", str(config(folder)), "--hosts-netns", "2", "--json",
            "--until-converged", "--duration", str(duration), "--record", str(record),
            "--seed", str(seed)]  # fmt: skip
    if mode == "seam":
        args += ["--transport", "tcp"]
        args += ["--delay-ms", str(delay)] if delay else []
        args += ["--drop", str(loss / 100)] if loss else []
    else:
        args += ["--transport", mode]
        terms = ([f"delay={delay:g}ms"] if delay else []) + ([f"loss={loss:g}%"] if loss else [])
        if terms:
            args += ["--impair", " ".join(terms)]
    result = subprocess.run(args, capture_output=True, text=True, timeout=duration * 4 + 60)
    row = {"mode": mode, "loss_pct": loss, "delay_ms": delay, "exit": result.returncode}
    try:
        verdict = json.loads(result.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        row["error"] = result.stderr.strip().splitlines()[-1:]
        return row
    report = link_report(read_run(record, agent_messages=True))
    rtt = report["rtt"]
    row.update(
        sense_delivered=report["sense_delivered"],
        cmd_delivered=report["cmd_delivered"],
        rtt_ms={k: 1e3 * rtt[k] for k in ("p50", "p99", "max") if k in rtt},
        converged=verdict.get("converged"),
        convergence_time=verdict.get("convergence_time"),
        flips=verdict.get("flips", verdict.get("flip_count")),
        realtime=(verdict.get("realtime") or {}).get("assessment"),
        duration=verdict.get("duration"),
    )
    record.unlink(missing_ok=True)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", default="0:0,10:0,30:0,0:50,10:50")
    parser.add_argument("--modes", default="seam,tcp,udp")
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        for point in args.points.split(","):
            loss, delay = (float(x) for x in point.split(":"))
            for mode in args.modes.split(","):
                row = one_run(Path(folder), mode, loss, delay, args.duration, args.seed)
                print(json.dumps(row), flush=True)


if __name__ == "__main__":
    sys.exit(main())
