"""The robustness map: a grid of delay x drop x K, each cell run `repeats` times.

Layout of a sweep directory:

    DIR/sweep.json                 the settings; a resumed sweep must match them
    DIR/configs/K<K>_r<rep>.yaml   the config of each (K, repeat): K, seed and initial.seed set
    DIR/runs/<cell>/r<rep>.mcap    each run's recording
    DIR/runs/<cell>/r<rep>.json    each run's outcome; its presence marks the run done
    DIR/results.json, results.csv  per cell: success rate, median convergence time, ...
    DIR/heatmap_K<K>.png           one map per K

A run is one `swarm up` process; the function that performs a run is passed in,
so the grid, resume and aggregation logic is tested without processes.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import statistics
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Optional

from swarm.runtime.exit_codes import EXIT_NOT_CONVERGED, EXIT_OK
from swarm.tools.errors import UserError
from swarm.tools.flags.table import argv

CSV_COLUMNS = [
    "K",
    "delay_ms",
    "drop",
    "runs",
    "errors",
    "fell_behind",
    "success_rate",
    "median_convergence_time",
    "median_final_edge_error",
    "mean_flips",
    "median_steady_error",
]


@dataclass(frozen=True)
class Cell:
    K: float
    delay_ms: float
    drop: float
    extra: tuple = ()  # ((config field, value), ...) from `--set` (tools/sweep/axes.py)

    @property
    def key(self) -> str:
        return f"K{self.K:g}_delay{self.delay_ms:g}ms_drop{self.drop:g}" + _extra_key(self.extra)


def _extra_key(extra: tuple) -> str:
    return "".join(
        f"_{field}{value:g}" if isinstance(value, float) else f"_{field}{value}"
        for field, value in extra
    )


@dataclass(frozen=True)
class Settings:
    """What every run of a sweep shares; resuming with other settings is an error."""

    config: dict  # the base config, model_dump(mode="json")
    duration: float
    lockstep: bool
    jitter_ms: float = 0.0
    until_converged: bool = False
    tolerance: Optional[float] = None  # relative edge error counted as converged; None: 0.01


@dataclass(frozen=True)
class RunSpec:
    cell: Cell
    repeat: int
    config_path: Path
    record_path: Path
    result_path: Path
    settings: Settings = field(repr=False)


@dataclass
class RunOutcome:
    """What one run produced: the verdict of `swarm up --json`, or why there is none."""

    exit_code: int
    verdict: Optional[dict] = None
    error: Optional[str] = None
    wall_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.verdict is not None and self.exit_code in (EXIT_OK, EXIT_NOT_CONVERGED)


RunFn = Callable[[RunSpec], RunOutcome]


def grid(
    Ks: Iterable[float],
    delays_ms: Iterable[float],
    drops: Iterable[float],
    extras: Iterable[tuple] = ((),),
) -> list[Cell]:
    extras = list(extras)
    return [
        Cell(float(K), float(d), float(p), e)
        for K in Ks
        for d in delays_ms
        for p in drops
        for e in extras
    ]


class Sweep:
    def __init__(
        self, out: Path, settings: Settings, cells: list[Cell], repeats: int, run_fn: RunFn
    ):
        self.out = Path(out)
        self.settings = settings
        self.cells = cells
        self.repeats = repeats
        self.run_fn = run_fn

    # -- planning -------------------------------------------------------

    def specs(self) -> list[RunSpec]:
        return [
            RunSpec(
                cell=cell,
                repeat=rep,
                config_path=self.out
                / "configs"
                / f"K{cell.K:g}{_extra_key(cell.extra)}_r{rep}.yaml",
                record_path=self.out / "runs" / cell.key / f"r{rep}.mcap",
                result_path=self.out / "runs" / cell.key / f"r{rep}.json",
                settings=self.settings,
            )
            for cell in self.cells
            for rep in range(self.repeats)
        ]

    def pending(self) -> list[RunSpec]:
        """Runs without a usable outcome: never run, interrupted, or failed with an error."""
        return [
            spec
            for spec in self.specs()
            if not (load_outcome(spec.result_path) or RunOutcome(1)).ok
        ]

    def prepare(self) -> None:
        """Create DIR, or check that an existing sweep there has the same settings."""
        self.out.mkdir(parents=True, exist_ok=True)
        marker = self.out / "sweep.json"
        mine = asdict(self.settings)
        if marker.exists():
            try:
                theirs = json.loads(marker.read_text())
            except (OSError, ValueError):
                raise UserError(f"{marker}: unreadable; use another --out") from None
            differing = sorted(key for key in mine if theirs.get(key) != mine[key])
            if differing:
                raise UserError(
                    f"{self.out}: holds a sweep with other settings ({', '.join(differing)}); "
                    "use another --out to start a new one"
                )
        else:
            marker.write_text(json.dumps(mine, indent=2) + "\n")
        for spec in self.specs():
            if not spec.config_path.exists():
                write_run_config(spec)

    # -- running --------------------------------------------------------

    def run(
        self,
        jobs: int = 1,
        progress: Optional[Callable[[RunSpec, RunOutcome], None]] = None,
        on_interrupt: Optional[Callable[[], None]] = None,
    ) -> list[dict]:
        """Run every pending run on `jobs` workers, then aggregate everything on disk.

        On an interrupt, `on_interrupt` stops the runs in flight (their outcomes are
        saved as errors, so a resumed sweep runs them again).
        """
        self.prepare()
        todo = self.pending()
        with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
            futures = {pool.submit(self._one, spec): spec for spec in todo}
            try:
                for future in as_completed(futures):
                    spec = futures[future]
                    outcome = future.result()
                    if progress is not None:
                        progress(spec, outcome)
            except BaseException:
                for future in futures:
                    future.cancel()
                if on_interrupt is not None:
                    on_interrupt()
                raise
        return self.summarize()

    def _one(self, spec: RunSpec) -> RunOutcome:
        start = time.monotonic()
        try:
            outcome = self.run_fn(spec)
        except Exception as error:  # a broken run is recorded, not fatal to the sweep
            outcome = RunOutcome(exit_code=1, error=f"{type(error).__name__}: {error}")
        outcome.wall_s = outcome.wall_s or time.monotonic() - start
        save_outcome(spec.result_path, outcome)
        return outcome

    # -- results --------------------------------------------------------

    def summarize(self) -> list[dict]:
        by_cell: dict[Cell, list[RunOutcome]] = {cell: [] for cell in self.cells}
        for spec in self.specs():  # once: rebuilding the specs per cell made this quadratic
            outcome = load_outcome(spec.result_path)
            if outcome is not None:
                by_cell[spec.cell].append(outcome)
        rows = [aggregate(cell, outcomes) for cell, outcomes in by_cell.items()]
        write_results(self.out, self.settings, self.repeats, rows)
        return rows


def aggregate(cell: Cell, outcomes: list[RunOutcome]) -> dict:
    """One cell's row. Runs that errored count in `errors` and nowhere else; wall-clock runs
    that fell behind real time (sim_bridge/realtime.py) count in `fell_behind` and nowhere
    else: their outcome reflects the machine, not the law."""
    from swarm.sim_bridge.realtime import fell_behind

    judged = [o.verdict for o in outcomes if o.ok]
    good = [v for v in judged if not fell_behind(v)]
    converged = [v for v in good if v.get("converged")]
    times = [v["convergence_time"] for v in converged if v.get("convergence_time") is not None]
    errors = [v["final_max_edge_error"] for v in good if _finite(v.get("final_max_edge_error"))]
    flips = [v.get("flips", 0) for v in good]
    steady = [
        v["steady_error"]["median"]
        for v in good
        if _finite((v.get("steady_error") or {}).get("median"))
    ]
    return {
        "K": cell.K,
        "delay_ms": cell.delay_ms,
        "drop": cell.drop,
        "runs": len(good),
        "errors": len(outcomes) - len(judged),
        "fell_behind": len(judged) - len(good),
        "success_rate": len(converged) / len(good) if good else None,
        "median_convergence_time": statistics.median(times) if times else None,
        "median_final_edge_error": statistics.median(errors) if errors else None,
        "mean_flips": statistics.fmean(flips) if flips else None,
        "median_steady_error": statistics.median(steady) if steady else None,
        **{field: value for field, value in cell.extra},
    }


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def write_results(out: Path, settings: Settings, repeats: int, rows: list[dict]) -> None:
    summary = {"settings": asdict(settings), "repeats": repeats, "cells": rows}
    _atomic_write(out / "results.json", json.dumps(summary, indent=2) + "\n")
    tmp = out / "results.csv.tmp"
    with tmp.open("w", newline="") as handle:
        columns = [key for key in rows[0] if key not in CSV_COLUMNS] if rows else []
        writer = csv.DictWriter(handle, fieldnames=columns + CSV_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow(
                {key: "" if row[key] is None else row[key] for key in columns + CSV_COLUMNS}
            )
    tmp.replace(out / "results.csv")


def save_outcome(path: Path, outcome: RunOutcome) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(path, json.dumps(asdict(outcome), indent=2) + "\n")


def load_outcome(path: Path) -> Optional[RunOutcome]:
    try:
        data = json.loads(path.read_text())
        return RunOutcome(**data)
    except (OSError, ValueError, TypeError):
        return None


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def write_run_config(spec: RunSpec) -> None:
    """The base config with this run's K and seeds; repeats differ in start and faults."""
    import yaml

    data = json.loads(json.dumps(spec.settings.config))
    data["K"] = spec.cell.K
    data["seed"] = int(data.get("seed", 0)) + spec.repeat
    initial = dict(data.get("initial") or {})
    initial["seed"] = int(initial.get("seed", 0)) + spec.repeat
    data["initial"] = initial
    if spec.cell.extra:
        from swarm.tools.sweep.axes import set_fields

        data = set_fields(data, spec.cell.extra)
    spec.config_path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(spec.config_path, yaml.safe_dump(data, sort_keys=False))


# -- the real run: one `swarm up` process -----------------------------------


class SwarmUpRunner:
    """Runs `swarm up ... --json --record` in its own process group, with a timeout."""

    def __init__(self, timeout_s: float):
        self.timeout_s = timeout_s
        self._running: set[int] = set()
        self._lock = threading.Lock()

    def command(self, spec: RunSpec) -> list[str]:
        s = spec.settings

        def g(value: float) -> float:
            """6 significant digits (%g), as a sweep's lines have always carried, and as a
            pool's requests read them (warm_pool.request_for), so both runs are alike."""
            return float(f"{value:g}")

        flags = argv(
            "up",
            str(spec.config_path),
            duration=g(s.duration),
            json_out=True,
            record=str(spec.record_path),
            delay_ms=g(spec.cell.delay_ms),
            drop=g(spec.cell.drop),
            jitter_ms=g(s.jitter_ms) if s.jitter_ms else None,
            lockstep=s.lockstep,
            until_converged=s.until_converged,
            tolerance=s.tolerance,
        )
        return [sys.executable, "-c", "from swarm.tools.cli.main import main; main()", *flags]

    def start(self, args: list[str]) -> subprocess.Popen:
        """The `swarm up` process, in its own process group (a cluster's worker also ties
        it to its own life: tools/sweep/cluster.py)."""
        return subprocess.Popen(
            args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
        )

    def __call__(self, spec: RunSpec) -> RunOutcome:
        spec.record_path.parent.mkdir(parents=True, exist_ok=True)
        start = time.monotonic()
        process = self.start(self.command(spec))
        with self._lock:
            self._running.add(process.pid)
        try:
            out, err = process.communicate(timeout=self.timeout_s)
        except subprocess.TimeoutExpired:
            _kill_group(process.pid)
            process.communicate()
            return RunOutcome(exit_code=1, error=f"timed out after {self.timeout_s:g} s")
        finally:
            with self._lock:
                self._running.discard(process.pid)
        wall = time.monotonic() - start
        if process.returncode not in (EXIT_OK, EXIT_NOT_CONVERGED):
            last = (err.strip().splitlines() or ["(no message)"])[-1]
            return RunOutcome(exit_code=process.returncode, error=last, wall_s=wall)
        try:
            verdict = json.loads(out)
        except ValueError:
            return RunOutcome(
                exit_code=1, error="swarm up --json printed no JSON verdict", wall_s=wall
            )
        return RunOutcome(exit_code=process.returncode, verdict=verdict, wall_s=wall)

    def kill_all(self) -> None:
        with self._lock:
            pids = list(self._running)
        for pid in pids:
            _kill_group(pid, signal.SIGTERM)


def _kill_group(pid: int, sig: int = signal.SIGKILL) -> None:
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


# -- heatmaps ---------------------------------------------------------------


def preload_plotting() -> threading.Thread:
    """Import what `heatmaps` draws with, on a thread of its own: a sweep of processes
    waits on its runs, so matplotlib's import is done by the time the heatmaps are due.
    Threads only: never call this before a process forks (tools/launch/agent_fork.py)."""

    def load() -> None:
        try:
            load_plotting()
        except Exception:  # `heatmaps` imports it again and reports what is wrong
            pass

    thread = threading.Thread(target=load, name="preload-plotting", daemon=True)
    thread.start()
    return thread


def load_plotting():
    """matplotlib (off-screen) and its Figure: no pyplot, whose figure manager a file
    written once does not need."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.colors  # noqa: F401  (the error panel's log scale)
    import matplotlib.patheffects  # noqa: F401  (heatmaps' outlines)
    import matplotlib.ticker  # noqa: F401  (its colour bar's labels)
    from matplotlib.figure import Figure

    return matplotlib, Figure


# Where the heatmap's three panels and their colour bars sit, in inches of its 15 x 4.4:
# fixed, not matplotlib's constrained layout, which measured every label of the figure
# twice over and took half of the drawing's time (about 0.5 s of a short sweep's end).
# The margins hold the widest labels a map has: delays of 5 digits on the left, a log
# colour bar's 1.025x10^-4 on the right.
_WIDTH, _HEIGHT = 15.0, 4.4
_PANEL, _LEFT, _AXES, _GAP, _BAR = 4.95, 0.78, 2.9, 0.12, 0.18
_BOTTOM, _TOP = 0.55, 0.66


def _heatmap_figure(Figure):
    """(figure, its three panels' axes, each panel's colour-bar axes) at fixed places."""
    fig = Figure(figsize=(_WIDTH, _HEIGHT))
    height = (_HEIGHT - _BOTTOM - _TOP) / _HEIGHT
    axes, bars = [], {}
    for index in range(3):
        left = index * _PANEL + _LEFT
        ax = fig.add_axes((left / _WIDTH, _BOTTOM / _HEIGHT, _AXES / _WIDTH, height))
        bars[ax] = fig.add_axes(
            ((left + _AXES + _GAP) / _WIDTH, _BOTTOM / _HEIGHT, _BAR / _WIDTH, height)
        )
        axes.append(ax)
    return fig, axes, bars


_SUPERSCRIPT = str.maketrans(
    "-0123456789", "\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079"
)
_SCIENTIFIC = re.compile(r"\$\\mathdefault\{(?:([0-9.]+)\\times)?10\^\{(-?[0-9]+)\}\}\$")


def _plain_log_labels(matplotlib, bar) -> None:
    """A log colour bar's labels as plain text (`9.25×10⁻⁵`), not as matplotlib's mathtext
    (`$\\mathdefault{9.25\\times10^{-5}}$`): the same ticks, labelled as matplotlib
    chooses, read the same, without mathtext's parser, which took about a third of a
    heatmap's drawing."""
    ticker = matplotlib.ticker

    class PlainSciNotation(ticker.LogFormatterSciNotation):
        def __call__(self, x, pos=None):
            return _plain(super().__call__(x, pos))

    axis = bar.ax.yaxis
    for formatter, use in (
        (axis.get_major_formatter(), axis.set_major_formatter),
        (axis.get_minor_formatter(), axis.set_minor_formatter),
    ):
        if type(formatter) is ticker.LogFormatterSciNotation:
            use(
                PlainSciNotation(
                    base=formatter._base,
                    labelOnlyBase=formatter.labelOnlyBase,
                    minor_thresholds=formatter.minor_thresholds,
                    linthresh=formatter._linthresh,
                )
            )


def _plain(label: str) -> str:
    """`$\\mathdefault{A\\times10^{B}}$` -> `A×10ᴮ` in Unicode superscripts; any other label
    as it is."""
    match = _SCIENTIFIC.fullmatch(label)
    if match is None:
        return label
    coefficient, exponent = match.groups()
    power = "10" + exponent.translate(_SUPERSCRIPT)
    return f"{coefficient}\u00d7{power}" if coefficient else power


def heatmap_figure():
    """An empty heatmap figure (its panels and colour bars), for `heatmaps(figures=...)`:
    a painter builds one while the runs go on (tools/sweep/painter.py)."""
    _, Figure = load_plotting()
    return _heatmap_figure(Figure)


def heatmaps(out: Path, rows: list[dict], label: str = "", figures=None) -> list[Path]:
    """One PNG per K: success rate and median convergence time over delay x drop.

    `label` (e.g. the config's name and saturation) goes into each title. `figures`: an
    iterator of empty figures from `heatmap_figure()`, used first (the same PNGs).
    """
    matplotlib, Figure = load_plotting()
    figures = iter(figures or ())
    import matplotlib.patheffects as effects
    import numpy as np

    outline = [effects.withStroke(linewidth=2.5, foreground="white")]  # readable on any colour

    EMPTY_PANEL = {"median convergence time (s)": "no cell converged"}
    paths = []
    for K in sorted({row["K"] for row in rows}):
        mine = [row for row in rows if row["K"] == K]
        delays = sorted({row["delay_ms"] for row in mine})
        drops = sorted({row["drop"] for row in mine})

        def grid_of(key, mine=mine, delays=delays, drops=drops):
            data = np.full((len(delays), len(drops)), np.nan)
            for row in mine:
                if row[key] is not None:
                    data[delays.index(row["delay_ms"]), drops.index(row["drop"])] = row[key]
            return data

        success, conv = grid_of("success_rate"), grid_of("median_convergence_time")
        error = grid_of("median_final_edge_error")
        error[error <= 0] = np.nan

        fig, axes, bars = next(figures, None) or _heatmap_figure(Figure)
        runs = max(
            (row["runs"] + row["errors"] + row.get("fell_behind", 0) for row in mine), default=0
        )
        fig.suptitle(f"{label + ': ' if label else ''}K = {K:g}, {runs} run(s) per cell")
        log = (
            matplotlib.colors.LogNorm(
                vmin=max(np.nanmin(error), 1e-12), vmax=max(np.nanmax(error), 1e-11)
            )
            if np.isfinite(error).any()
            else None
        )
        panels = (
            (
                axes[0],
                success,
                "success rate",
                "RdYlGn",
                dict(vmin=0.0, vmax=1.0),
                lambda v: f"{v:.0%}",
            ),
            (axes[1], conv, "median convergence time (s)", "viridis_r", {}, lambda v: f"{v:.3g}"),
            (
                axes[2],
                error,
                "median final max edge error (relative)",
                "magma_r",
                dict(norm=log),
                lambda v: f"{v:.0e}",
            ),
        )
        for ax, data, title, cmap, scale, fmt in panels:
            image = ax.imshow(
                np.ma.masked_invalid(data), cmap=cmap, origin="lower", aspect="auto", **scale
            )
            ax.set_xticks(range(len(drops)), [f"{p:g}" for p in drops])
            ax.set_yticks(range(len(delays)), [f"{d:g}" for d in delays])
            ax.set_xlabel("loss probability per message")
            ax.set_ylabel("one-way delay per message (ms)")
            ax.set_title(title)
            for i in range(len(delays)):
                for j in range(len(drops)):
                    text = fmt(data[i, j]) if np.isfinite(data[i, j]) else "-"
                    ax.text(j, i, text, ha="center", va="center", fontsize=9, path_effects=outline)
            if np.isfinite(data).any():
                bar = fig.colorbar(image, cax=bars[ax])
                if scale.get("norm") is not None:
                    _plain_log_labels(matplotlib, bar)
            else:  # a colour bar of nothing would read as a scale
                bars[ax].remove()
                ax.text(
                    0.5,
                    0.5,
                    EMPTY_PANEL.get(title, "no data"),
                    transform=ax.transAxes,
                    ha="center",
                    va="center",
                    fontsize=12,
                    color="tab:red",
                    path_effects=outline,
                )
        path = out / f"heatmap_K{K:g}.png"
        # zlib level 1, not 6: a fifth of the drawing's time for a file about a third larger
        fig.savefig(path, dpi=110, pil_kwargs={"compress_level": 1})
        paths.append(path)
    return paths
