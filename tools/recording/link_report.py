"""What the network did to a wall-clock run's messages, read from its recording alone.

    report = link_report(read_run("run.mcap", agent_messages=True))

The fault seam writes each message's fate into its record; a real network's effect is
not written anywhere, so it is measured from what both ends say (docs/network.md):

- sense delivered (bridge -> agent): an agent's final `/status` (sent as it stops, after
  the bridge's last measurement) carries `received`, the measurements its law took,
  against the measurements the bridge sent it. The agent holds only the newest
  measurement (agent/agent_bus.py), so one overwritten by a newer one before the agent took it
  counts as not delivered, as it is for the law: on TCP, the burst that follows a
  retransmission, or a busy machine. An agent whose final status was lost is left out
  (`no_final`); a measurement still in flight at the end counts as lost.
- sense arrived: the same, with the measurements the agent's bus replaced unread
  (`overwritten` in its status) counted as delivered: what the network delivered,
  whatever the agent's speed.
- cmd delivered (agent -> bridge): an agent numbers its commands `seq` 0, 1, 2, ...; the
  share of the numbers between the first and the last received that the plant got (past
  the network and then the seam).
- round trip (`rtt`): for each measurement answered, the plant time from the bridge sending
  it (into the seam) to the first command computed from it (`sense_seq`) reaching the
  plant (out of the seam). It holds both directions' delays, the agent's compute and up
  to one plant step; a delay `D` added each way adds `2 D`. In wall-clock mode plant time
  runs with the wall clock.
- seam_dropped: what the fault seam itself dropped (counted in the ratios too), to tell
  the seam's part from the network's.

So a seam run and a kernel run of the same nominal delay and loss are measured alike.
Percentiles are over every agent's messages together. Ratios count messages, not
packets: zenoh may carry several messages in one packet.
"""

from __future__ import annotations

import json

import numpy as np


def _percentiles(values) -> dict:
    if len(values) == 0:
        return {"n": 0}
    array = np.asarray(values, dtype=float)
    return {
        "n": int(len(array)),
        "p50": float(np.percentile(array, 50)),
        "p99": float(np.percentile(array, 99)),
        "max": float(array.max()),
        "mean": float(array.mean()),
        "std": float(array.std(ddof=1)) if len(array) > 1 else 0.0,
    }


def link_report(run) -> dict:
    """Delivered ratios each way and the round-trip age distribution (seconds)."""
    final_status = {r.get("id"): r for r in run.status if r.get("final")}
    sense_sent = sense_received = sense_overwritten = cmd_expected = cmd_arrived = seam_dropped = 0
    no_final: list[int] = []
    rtts: list[float] = []
    for agent in run.formation.ids:
        sent_at: dict = {}
        for record in run.sense.get(agent, []):
            seam_dropped += record.get("fault") == "drop"
            sent_at.setdefault(record.get("seq"), record.get("sent_at"))
        cmds = run.cmd.get(agent, [])
        seqs = {c["seq"] for c in cmds if isinstance(c.get("seq"), int)}
        if seqs:
            cmd_expected += max(seqs) - min(seqs) + 1
            cmd_arrived += len({c["seq"] for c in cmds if c.get("delivered_at") is not None})
        seam_dropped += sum(c.get("fault") == "drop" for c in cmds)
        answered = set()
        delivered = [c for c in cmds if c.get("delivered_at") is not None]
        for record in sorted(delivered, key=lambda c: c["delivered_at"]):
            seq = record.get("sense_seq")
            if seq is None or seq in answered or sent_at.get(seq) is None:
                continue
            answered.add(seq)
            rtts.append(record["delivered_at"] - sent_at[seq])
        status = final_status.get(agent)
        if status is None:
            no_final.append(agent)
        else:
            sense_sent += len(sent_at)
            sense_received += int(status.get("received", 0))
            sense_overwritten += int(status.get("overwritten", 0))
    return {
        "sense_delivered": sense_received / sense_sent if sense_sent else None,
        "sense_arrived": (sense_received + sense_overwritten) / sense_sent if sense_sent else None,
        "sense_counted": {
            "sent": sense_sent,
            "received": sense_received,
            "overwritten": sense_overwritten,
            "no_final": no_final,
        },
        "cmd_delivered": cmd_arrived / cmd_expected if cmd_expected else None,
        "cmd_counted": {"sent": cmd_expected, "arrived": cmd_arrived},
        "rtt": _percentiles(rtts),
        "seam_dropped": seam_dropped,
        "network": _network(run.info.get("network")),
    }


def _network(text):
    """The `network` metadata (a JSON string, as every metadata value), or None."""
    if not text:
        return None
    try:
        return json.loads(text)
    except ValueError:
        return None
