"""Reading `python -X importtime` (or `PYTHONPROFILEIMPORTTIME=1`) output.

Each import writes one line to stderr, `import time: <self us> | <cumulative us> | <name>`,
indented by two spaces per level of nesting, after the modules it imported itself. What a
process loaded is every name in its lines; what its imports cost is the sum of the
cumulative times of the top-level lines (the interpreter's own start-up, `site` included).
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass
from typing import Iterable

_LINE = re.compile(r"import time:\s+(\d+) \|\s+(\d+) \|( *)(\S+)")

# What no agent, host or bridge process needs: the offline kernel's compiler, plotting, the
# rich console, Foxglove, recording (without --record), schema validation, test tools.
HEAVY = (
    "numba",
    "llvmlite",
    "matplotlib",
    "PIL",
    "rich",
    "pygments",
    "scipy",
    "pandas",
    "foxglove",
    "mcap",
    "jsonschema",
    "hypothesis",
    "websockets",
)


@dataclass(frozen=True)
class Imported:
    name: str
    self_us: int
    cumulative_us: int
    depth: int


def parse(lines: Iterable[str]) -> list[Imported]:
    """The import lines among `lines` (other output is skipped), in the order written."""
    found = []
    for line in lines:
        match = _LINE.search(line)
        if match:
            found.append(Imported(match[4], int(match[1]), int(match[2]), len(match[3]) // 2))
    return found


def packages(imports: Iterable[Imported]) -> set[str]:
    """The top-level package of every module imported."""
    return {item.name.split(".")[0] for item in imports}


def heavy_loaded(imports: Iterable[Imported]) -> list[str]:
    return sorted(packages(imports) & set(HEAVY))


def summary(imports: list[Imported], top: int = 8) -> dict:
    """Total import time (ms) and the packages that took most of it (own time, ms)."""
    own: Counter = Counter()
    for item in imports:
        own[item.name.split(".")[0]] += item.self_us
    total_us = sum(item.cumulative_us for item in imports if item.depth == 0)
    return {
        "import_ms": round(total_us / 1e3, 1),
        "modules": len(imports),
        "top_ms": {name: round(us / 1e3, 1) for name, us in own.most_common(top)},
    }
