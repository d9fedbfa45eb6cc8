"""Reading a config file and wording pydantic's errors: the mechanics behind `load_config`.

The schema (`formation/config.py`) says what a config is; this module turns a file into a
document and a `ValidationError` into one `place: problem` line per problem, the style of
the graph checks. It knows no model, so any schema built on `FormationConfig` (such as
the run's, `runtime/run_config.py`) shares it.
"""

from __future__ import annotations

import typing
from pathlib import Path

from pydantic import ValidationError

from swarm.formation.errors import ConfigError

# Sections of nested models, some with unions (an agent id or "*"): their errors are
# worded by `_section_line`, which drops pydantic's union member names from the place
# and says "expected a mapping" or "expected a list" for a wrong type.
SECTIONED = ("faults", "sensing", "plant", "disturbance")
# The largest config file read: a 10,000-agent lattice is 0.4 MB, and reading YAML costs
# about 3 s per MB, so this bounds the wait for a file that is not a sensible config.
MAX_CONFIG_BYTES = 8 << 20
# No config nests deeper than a few levels; a deeper one is refused before validation,
# whichever YAML parser read it (libyaml builds deep documents without Python recursion).
MAX_CONFIG_DEPTH = 64


def _no_duplicates(base, path: Path):
    """`base` (a PyYAML loader), refusing a mapping that gives a key twice: YAML says keys
    are unique, and PyYAML would silently keep the later value."""

    class Loader(base):
        def construct_mapping(self, node, deep=False):
            seen: dict = {}
            for key_node, _value in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":  # `<<:`, merged by the base
                    continue
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                try:
                    if key in seen:
                        first = seen[key]
                        again = f"(first on line {first})" if first != line else "(twice)"
                        problem = f"{path}:{line}: duplicate key {key!r} {again}"
                        raise ConfigError([_one_line(problem)])
                    seen[key] = line
                except TypeError:  # an unhashable key: the base class says what is wrong
                    continue
            return super().construct_mapping(node, deep)

    return Loader


def read_document(path: str | Path) -> object:
    """The parsed YAML (or JSON, a subset) of `path`; ConfigError with one line if unreadable."""
    import yaml

    path = Path(path)
    try:
        if path.is_file() and path.stat().st_size > MAX_CONFIG_BYTES:
            raise ConfigError(
                [f"{path}: larger than {MAX_CONFIG_BYTES >> 20} MiB; not a config this reads"]
            )
        text = path.read_text()
    except OSError as error:
        raise ConfigError([f"{path}: cannot read ({error.strerror or error})"]) from None
    except UnicodeDecodeError:
        raise ConfigError([f"{path}: not a text file (expected UTF-8 YAML)"]) from None
    try:
        # libyaml first (much faster on large configs); on a syntax error the
        # pure-Python parser, whose messages are clearer, explains it.
        return _shallow(
            yaml.load(
                text, Loader=_no_duplicates(getattr(yaml, "CSafeLoader", yaml.SafeLoader), path)
            ),
            path,
        )
    except yaml.YAMLError:
        try:
            return _shallow(yaml.load(text, Loader=_no_duplicates(yaml.SafeLoader, path)), path)
        except yaml.YAMLError as error:
            mark = getattr(error, "problem_mark", None)
            where = f"{path}:{mark.line + 1}" if mark else str(path)
            problem = getattr(error, "problem", None) or "invalid YAML"
            raise ConfigError([f"{where}: {problem}"]) from None
        except RecursionError:
            raise ConfigError([f"{path}: nested too deeply"]) from None
    except RecursionError:
        raise ConfigError([f"{path}: nested too deeply"]) from None


def _shallow(document: object, path: Path) -> object:
    """`document`, or ConfigError when it nests deeper than MAX_CONFIG_DEPTH (walked
    without recursion, so the check itself cannot overflow the stack)."""
    stack = [(document, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_CONFIG_DEPTH:
            raise ConfigError([f"{path}: nested too deeply"])
        children = (
            node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        )
        stack.extend((child, depth + 1) for child in children)
    return document


def validation_lines(error: ValidationError, model=None) -> list[str]:
    """Every problem of a config's ValidationError as one `place: problem` line. `model`
    (the schema validated against) lets a misspelt key get a "did you mean"."""
    lines = []
    for item in error.errors():
        hint = _did_you_mean(model, item["loc"]) if item["type"] == "extra_forbidden" else ""
        if item["loc"][:1] and item["loc"][0] in SECTIONED:
            lines.append(_one_line(_section_line(item) + hint))
            continue
        msg = item["msg"].removeprefix("Value error, ")
        if item["type"] == "extra_forbidden":
            msg = "unknown key"
        lines.append(_one_line(f"{_place(item['loc'])}: {msg}{hint}"))
    return lines


def _did_you_mean(model, loc: tuple) -> str:
    """`; did you mean 'triangles'?` for an unknown key close to a field of the model that
    holds it (found by walking `loc` through the models' fields), else ""."""
    import difflib

    from pydantic import BaseModel

    def models_in(annotation) -> list:
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            return [annotation]
        return [m for arg in typing.get_args(annotation) for m in models_in(arg)]

    if model is None or not loc or not isinstance(loc[-1], str):
        return ""
    current = [model]
    for part in loc[:-1]:
        fields = [m.model_fields[part] for m in current if part in m.model_fields]
        inner = [m for f in fields for m in models_in(f.annotation)]
        if inner:
            current = inner  # else a list index, a mapping key or a union member's name
    names = sorted({name for m in current for name in m.model_fields})
    close = difflib.get_close_matches(loc[-1], names, n=1, cutoff=0.75)
    return f"; did you mean {close[0]!r}?" if close else ""


def _place(loc: tuple) -> str:
    """('triangles', 3, 0) -> 'triangles[3][0]', the style of the graph checks."""
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or "config"


def _one_line(line: str) -> str:
    """Escape control characters (a key may contain a newline) so each problem stays one line."""
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in line)


def _section_line(item: dict) -> str:
    """One error in a section as `faults.links[0].loss.p: must be in [0, 1]`."""
    place = ""
    for part in item["loc"]:
        if isinstance(part, int):
            place += f"[{part}]"
        elif part.startswith(("function-", "literal[", "int", "lax-or-strict")):
            continue  # pydantic's names for union members add nothing for the user
        else:
            place += f".{part}" if place else part
    return f"{place}: {_section_message(item)}"


def _section_message(item: dict) -> str:
    if item["type"] == "extra_forbidden":
        return "unknown key"
    if item["type"] in ("model_type", "model_attributes_type", "dict_type"):
        return "expected a mapping"
    if item["type"] == "list_type":
        return "expected a list"
    msg = item["msg"]
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix) :]
    return msg
