"""A partition of one namespace host during a run (docs/network.md): root.

    python benchmarks/netns_partition.py [--transport tcp] [--at 3] [--for 5] [--duration 20]

Starts `swarm up` of the paper formation (v_max 2) on `--hosts-netns 2`, waits for the
plant, then pulls host h2's cable at the switch (`ip link set down` on its hub-side veth:
agents 6-10 hear nothing and say nothing) for `--for` s and plugs it back. Prints one JSON
line: the verdict, and from the recording how long h2's agents' commands stopped and
how long after the cable came back they came back.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from seam_vs_kernel import config  # noqa: E402


def main() -> None:
    from swarm.tools.launch.netns_hosts import namespaces
    from swarm.tools.processes import swarm_command
    from swarm.tools.recording.reader import read_run

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transport", default="tcp")
    parser.add_argument("--at", type=float, default=3.0)
    parser.add_argument("--for", dest="length", type=float, default=5.0)
    parser.add_argument("--duration", type=float, default=20.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        record = Path(folder) / "run.mcap"
        up = subprocess.Popen(
            [*swarm_command(), "up", str(config(Path(folder))), "--hosts-netns", "2",
             "--transport", args.transport, "--duration", str(args.duration), "--json",
             "--record", str(record)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        while "up: plant started" not in up.stderr.readline():
            if up.poll() is not None:
                raise SystemExit("swarm up ended before the plant started")
        started = time.monotonic()
        (hub,) = [n for n in namespaces() if n.startswith(f"swu{up.pid}x") and n.endswith("-hub")]
        time.sleep(args.at)
        cut = time.monotonic() - started
        subprocess.run(["ip", "-n", hub, "link", "set", "p3", "down"], check=True)
        time.sleep(args.length)
        subprocess.run(["ip", "-n", hub, "link", "set", "p3", "up"], check=True)
        back = time.monotonic() - started
        out, _ = up.communicate(timeout=args.duration * 3 + 60)
        verdict = json.loads(out.strip().splitlines()[-1])
        run = read_run(record, agent_messages=True)
    silent, returned = [], []
    for agent in range(6, 11):
        times = sorted(
            c["delivered_at"] for c in run.cmd.get(agent, []) if c.get("delivered_at") is not None
        )
        before = [t for t in times if t < cut + 0.5]
        after = [t for t in times if t > cut + 0.5]
        silent.append((after[0] - before[-1]) if before and after else None)
        returned.append((after[0] - back) if after else None)
    print(
        json.dumps(
            {
                "transport": args.transport,
                "cut_at": round(cut, 2),
                "cut_for": args.length,
                "silent_s": silent,
                "back_after_plug_s": returned,
                "converged": verdict.get("converged"),
                "convergence_time": verdict.get("convergence_time"),
                "agents_alive": verdict.get("agents_alive"),
                "died": [e for e in run.events if e.get("event") in ("died", "joined")][:12],
            }
        )
    )


if __name__ == "__main__":
    main()
