"""Reading a config file and wording pydantic's errors: the mechanics behind `load_config`.

The schema (`formation/config.py`) says what a config is; this module turns a file into a
document and a `ValidationError` into one `place: problem` line per problem, the style of
the graph checks. It knows no model, so any schema built on `FormationConfig` (such as
the run's, `runtime/run_config.py`) shares it.
"""

from __future__ import annotations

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
        return yaml.load(
            text, Loader=_no_duplicates(getattr(yaml, "CSafeLoader", yaml.SafeLoader), path)
        )
    except yaml.YAMLError:
        try:
            return yaml.load(text, Loader=_no_duplicates(yaml.SafeLoader, path))
        except yaml.YAMLError as error:
            mark = getattr(error, "problem_mark", None)
            where = f"{path}:{mark.line + 1}" if mark else str(path)
            problem = getattr(error, "problem", None) or "invalid YAML"
            raise ConfigError([f"{where}: {problem}"]) from None
        except RecursionError:
            raise ConfigError([f"{path}: nested too deeply"]) from None
    except RecursionError:
        raise ConfigError([f"{path}: nested too deeply"]) from None


def validation_lines(error: ValidationError) -> list[str]:
    """Every problem of a config's ValidationError as one `place: problem` line."""
    lines = []
    for item in error.errors():
        if item["loc"][:1] and item["loc"][0] in SECTIONED:
            lines.append(_one_line(_section_line(item)))
            continue
        msg = item["msg"].removeprefix("Value error, ")
        if item["type"] == "extra_forbidden":
            msg = "unknown key"
        lines.append(_one_line(f"{_place(item['loc'])}: {msg}"))
    return lines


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
