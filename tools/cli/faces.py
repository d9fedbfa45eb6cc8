"""Typer commands and options built from the flag table (tools/flags/table.py).

`command(verb, body, doc)` is the typer face of a run verb: a function whose signature
typer reads (each flag of the table as an `Annotated[..., typer.Option(...)]` parameter,
in the table's order) and whose body hands every value to `body` and exits with its
status. `option(flag)` is one flag as an annotation, for verbs that share a flag of the
table without being built from it (`swarm sweep`, `swarm compose`, ...).
"""

from __future__ import annotations

import inspect
from typing import Annotated, Callable, Optional

import typer

from swarm.tools.flags.table import VERBS, Flag

_TYPES = {"str": str, "int": int, "float": float, "flag": bool, "strs": list[str]}


def _annotation(flag: Flag):
    kind = _TYPES[flag.kind]
    if flag.kind != "flag" and (flag.default is None and not flag.required):
        kind = Optional[kind]
    info = typer.Option(flag.name, help=flag.help, hidden=flag.hidden, metavar=flag.metavar)
    return Annotated[kind, info]


def option(flag: Flag):
    """`flag` as the annotation of a typer parameter (its default is the parameter's)."""
    return _annotation(flag)


def argument(help_text: str):
    return Annotated[str, typer.Argument(help=help_text)]


def command(verb: str, body: Callable[..., int], doc: str) -> Callable[..., None]:
    """The typer command of `verb`: every flag of the table, then `raise typer.Exit(body(...))`."""
    spec = VERBS[verb]
    parameters = [
        inspect.Parameter(name, inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=argument(text))
        for name, text in spec.arguments
    ]
    parameters += [
        inspect.Parameter(
            flag.param,
            inspect.Parameter.POSITIONAL_OR_KEYWORD,
            annotation=_annotation(flag),
            default=inspect.Parameter.empty if flag.required else flag.default,
        )
        for flag in spec.flags
    ]
    # typer lists the parameters in signature order; a required option may not follow a
    # defaulted one in a Python signature, so they come first, as the table keeps them
    parameters.sort(key=lambda p: p.default is not inspect.Parameter.empty)

    def run_verb(**values) -> None:
        raise typer.Exit(body(**values))

    run_verb.__signature__ = inspect.Signature(parameters)
    run_verb.__doc__ = doc
    run_verb.__name__ = run_verb.__qualname__ = f"{verb.replace('-', '_')}_command"
    return run_verb
