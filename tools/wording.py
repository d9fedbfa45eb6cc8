"""How verdict counts read to a person (one wording for every verb; docs/newcomer.md).

`flips` in a verdict counts every change of any clique between its right side and
flipped over the run, the way back included. A formation that starts in a tangle
passes through many such changes on its way to converging; they are transient
when it converged with no clique flipped at the end, and the human line says so.
"""

from __future__ import annotations


def flips_text(verdict: dict) -> str:
    flips = verdict.get("flips")
    if verdict.get("flipped_cliques") or not verdict.get("converged"):
        return f"flips {flips}"
    return f"transient flips {flips}"
