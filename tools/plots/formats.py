"""Where a figure may be written: any format matplotlib writes, named by the file's suffix."""

from __future__ import annotations

from pathlib import Path

from swarm.tools.errors import fail


def figure_formats() -> list[str]:
    from matplotlib.backend_bases import FigureCanvasBase

    return sorted(FigureCanvasBase.get_supported_filetypes())


def check_figure_path(path: Path, option: str) -> None:
    """One `error:` line unless matplotlib writes `path`'s suffix, into an existing folder."""
    suffix = Path(path).suffix.lower().lstrip(".")
    formats = figure_formats()
    if suffix not in formats:
        fail(
            f"{option}: {path}: unknown figure format {suffix or '(no suffix)'!r} "
            f"(matplotlib writes: {', '.join(formats)})"
        )
    if not Path(path).parent.resolve().is_dir():
        fail(f"{option}: directory {Path(path).parent} does not exist")
