"""More axes for `swarm sweep`: `--set FIELD=v1,v2` over any config field, `--noise`, `--plant-tau`.

A field is a dotted path into the config (`sensing.noise.sigma`, `v_max`,
`plant.k_v`; a number is an index into a list: `scenario.0.at`, `scenario.1.duration`);
each value is read as YAML (`0.1`, `null`, `true`, `unicycle`).
Several axes make their product. `--noise S` is `--set sensing.noise.sigma=S`
(`--noise-rel`, `--range` likewise); `--plant-tau T` is `--set plant.tau=T` and makes
the plant `first_order` unless the config names another model. With exactly one such
axis the sweep draws a map of delay x that axis per K and drop
(`heatmap_K<K>_drop<p>_<field>.png`).
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

from swarm.tools.errors import UserError


def parse_set(spec: str) -> tuple[str, list]:
    """`sensing.noise.sigma=0,0.01` -> ("sensing.noise.sigma", [0, 0.01]), or UserError."""
    import yaml

    field, sep, values = spec.partition("=")
    field = field.strip()
    if not sep or not field or not values.strip():
        raise UserError(
            f"--set: {spec!r} must be FIELD=v1,v2,... (e.g. sensing.noise.sigma=0,0.01)"
        )
    parts = field.split(".")
    if not parts[0].isidentifier() or not all(
        part.isidentifier() or _index(part) is not None for part in parts
    ):
        raise UserError(
            f"--set: {field!r} is not a dotted config field (e.g. plant.tau, scenario.0.at)"
        )
    parsed = []
    for text in values.split(","):
        try:
            value = yaml.safe_load(text.strip())
        except yaml.YAMLError:
            raise UserError(f"--set: {field}: cannot read value {text.strip()!r}") from None
        if isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        parsed.append(value)
    if len({json.dumps(v) for v in parsed}) != len(parsed):
        raise UserError(f"--set: {field}: {values} repeats a value")
    return field, parsed


def products(axes: list[tuple[str, list]]) -> list[tuple]:
    """Every combination of the axes' values, as ((field, value), ...) tuples."""
    if not axes:
        return [()]
    fields = [field for field, _ in axes]
    if len(set(fields)) != len(fields):
        raise UserError(f"--set: a field is given twice ({', '.join(fields)})")
    return [
        tuple(zip(fields, combo)) for combo in itertools.product(*(values for _, values in axes))
    ]


def _index(part: str):
    """A path part that is a list index (`0`, `12`), as an int; else None."""
    return int(part) if part.isdigit() and part.isascii() else None


def set_fields(data: dict, extra: tuple) -> dict:
    """A copy of the config dict with each (dotted field, value) of `extra` set. A part that
    is a number indexes a list the config has (`scenario.0.at`: the first event's time)."""
    data = json.loads(json.dumps(data))
    for field, value in extra:
        parts = field.split(".")
        node = data
        for depth, part in enumerate(parts):
            last = depth == len(parts) - 1
            index = _index(part)
            if index is not None:
                if not isinstance(node, list) or index >= len(node):
                    where = ".".join(parts[:depth]) or "the config"
                    have = len(node) if isinstance(node, list) else "no"
                    raise UserError(f"--set: {field}: {where} has {have} entries (no [{index}])")
                if last:
                    node[index] = value
                else:
                    node = node[index]
                continue
            if not isinstance(node, dict):
                raise UserError(f"--set: {field}: {'.'.join(parts[:depth])} is not a mapping")
            if last:
                node[part] = value
                break
            child = node.get(part)
            if not isinstance(child, (dict, list)):
                child = node[part] = {}
            node = child
        if field == "plant.tau" and node.get("model") in (None, "single_integrator"):
            node["model"] = "first_order"
    return data


def check_combinations(base: dict, extras: list[tuple]) -> None:
    """Every combination must give a valid config; the first problem is the error."""
    from swarm.formation.errors import ConfigError
    from swarm.runtime.run_config import parse_config

    for extra in extras:
        try:
            parse_config(set_fields(base, extra))
        except ConfigError as error:
            where = ", ".join(f"{field}={value}" for field, value in extra)
            raise UserError(f"--set: with {where}: {error.lines[0]}") from None


def axis_heatmaps(out: Path, rows: list[dict], field: str, label: str = "") -> list[Path]:
    """Per K and drop: success rate, median steady error and convergence time over delay x field."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patheffects as effects
    import matplotlib.pyplot as plt
    import numpy as np

    outline = [effects.withStroke(linewidth=2.5, foreground="white")]
    paths = []
    for K, drop in sorted({(row["K"], row["drop"]) for row in rows}):
        mine = [row for row in rows if row["K"] == K and row["drop"] == drop]
        delays = sorted({row["delay_ms"] for row in mine})
        values = []
        for row in mine:
            if row[field] not in values:
                values.append(row[field])
        values.sort(key=lambda v: (not isinstance(v, float), v if isinstance(v, float) else str(v)))

        def grid_of(key, mine=mine, delays=delays, values=values):
            data = np.full((len(delays), len(values)), np.nan)
            for row in mine:
                if row[key] is not None:
                    data[delays.index(row["delay_ms"]), values.index(row[field])] = row[key]
            return data

        panels = (
            (
                "success_rate",
                "success rate",
                "RdYlGn",
                dict(vmin=0.0, vmax=1.0),
                lambda v: f"{v:.0%}",
            ),
            (
                "median_steady_error",
                "median steady error (relative)",
                "magma_r",
                {},
                lambda v: f"{v:.2g}",
            ),
            (
                "median_convergence_time",
                "median convergence time (s)",
                "viridis_r",
                {},
                lambda v: f"{v:.3g}",
            ),
        )
        fig, axes = plt.subplots(1, 3, figsize=(15, 4.4), constrained_layout=True)
        runs = max(
            (row["runs"] + row["errors"] + row.get("fell_behind", 0) for row in mine), default=0
        )
        fig.suptitle(
            f"{label + ': ' if label else ''}K = {K:g}, drop = {drop:g}, {runs} run(s) per cell"
        )
        for ax, (key, title, cmap, scale, fmt) in zip(axes, panels):
            data = grid_of(key)
            image = ax.imshow(
                np.ma.masked_invalid(data), cmap=cmap, origin="lower", aspect="auto", **scale
            )
            ax.set_xticks(
                range(len(values)), [f"{v:g}" if isinstance(v, float) else str(v) for v in values]
            )
            ax.set_yticks(range(len(delays)), [f"{d:g}" for d in delays])
            ax.set_xlabel(field)
            ax.set_ylabel("one-way delay per message (ms)")
            ax.set_title(title)
            for i in range(len(delays)):
                for j in range(len(values)):
                    text = fmt(data[i, j]) if np.isfinite(data[i, j]) else "-"
                    ax.text(j, i, text, ha="center", va="center", fontsize=9, path_effects=outline)
            fig.colorbar(image, ax=ax)
        path = out / f"heatmap_K{K:g}_drop{drop:g}_{field}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
