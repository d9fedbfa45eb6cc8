"""The measurement error a run's sensor model actually applied, from its recording.

With a `sensing:` section every `/agent/<id>/sense` record carries `true_rel` beside
`rel`; the error of a measured vector is `rel - true_rel` in the agent's frame. Each
measurement counts once (a duplicated delivery is the same measurement).
"""

from __future__ import annotations

import math

import numpy as np


def measurement_errors(sense: dict[int, list[dict]]) -> tuple[np.ndarray, np.ndarray, int]:
    """(errors (N, 2), true distances (N,), neighbours out of range) over every measurement."""
    errors, distances, unseen, seen = [], [], 0, set()
    for agent, records in sense.items():
        for record in records:
            true_rel, rel = record.get("true_rel"), record.get("rel")
            if not isinstance(true_rel, dict) or not isinstance(rel, dict):
                continue
            key = (agent, record.get("seq"))
            if key in seen:
                continue
            seen.add(key)
            unseen += len(record.get("unseen") or ())
            for nb, measured in rel.items():
                truth = true_rel.get(nb)
                if truth is None or None in measured or None in truth:
                    continue
                errors.append((measured[0] - truth[0], measured[1] - truth[1]))
                distances.append(math.hypot(truth[0], truth[1]))
    return np.array(errors, dtype=float).reshape(-1, 2), np.array(distances, dtype=float), unseen


def measurement_report(sense: dict[int, list[dict]], sensing) -> dict:
    """Statistics of the applied error. Outliers (when configured) are the errors farther
    than half the outlier size from the median; mean and std are of the other errors."""
    errors, distances, unseen = measurement_errors(sense)
    report = {"measurements": int(len(errors)), "out_of_range": int(unseen)}
    if len(errors) == 0:
        return report
    outlier = np.zeros(len(errors), dtype=bool)
    if sensing is not None and sensing.outliers.p > 0.0:
        centre = np.median(errors, axis=0)
        outlier = np.hypot(*(errors - centre).T) > 0.5 * sensing.outliers.size
    inliers = errors[~outlier] if (~outlier).any() else errors
    report.update(
        {
            "mean": inliers.mean(axis=0).tolist(),
            "std": inliers.std(axis=0, ddof=1).tolist() if len(inliers) > 1 else [0.0, 0.0],
            "rms": float(np.sqrt((inliers**2).sum(axis=1).mean())),
            "max_norm": float(np.hypot(*errors.T).max()),
            "outlier_rate": float(outlier.mean())
            if sensing is not None and sensing.outliers.p > 0
            else None,
            "mean_range": float(distances.mean()),
        }
    )
    return report
