"""How verdict counts read to a person (one wording for every verb; docs/newcomer.md).

`flips` in a verdict counts every change of any clique between its right side and
flipped over the run, the way back included. A formation that starts in a tangle
passes through many such changes on its way to converging; they are transient
unless a clique is still flipped at the end, so the human line says which.
"""

from __future__ import annotations


def flips_text(verdict: dict) -> str:
    flips = verdict.get("flips")
    if verdict.get("flipped_cliques"):
        return f"flips {flips}"
    return f"transient flips {flips}"
