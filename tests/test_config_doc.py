"""docs/config.md is generated from the config models and must match them."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel
from typer.testing import CliRunner

from swarm.runtime.run_config import RunConfig
from swarm.tools.cli.config_doc import render
from swarm.tools.cli.main import app

CONFIG_DOC = Path(__file__).resolve().parents[1] / "docs" / "config.md"


def models(model: type[BaseModel] = RunConfig, path: str = ""):
    from swarm.tools.cli.config_doc import models_in

    yield path, model
    for name, field in model.model_fields.items():
        for sub, suffix in models_in(field.annotation):
            yield from models(sub, f"{path}.{name}{suffix}" if path else name + suffix)


def test_the_committed_config_reference_is_what_the_models_generate():
    assert CONFIG_DOC.read_text(encoding="utf-8") == render(), (
        "docs/config.md is out of date: run `swarm docs config -o docs/config.md`"
    )


def test_every_config_field_has_a_description_and_a_row_in_the_reference():
    text = render()
    for path, model in models():
        for name, field in model.model_fields.items():
            key = f"{path}.{name}" if path else name
            assert field.description, f"{key}: give it Field(description=...)"
            assert f"| `{key}` |" in text, key


def test_swarm_docs_config_writes_the_reference_and_prints_it_without_out(tmp_path):
    out = tmp_path / "config.md"
    written = CliRunner().invoke(app, ["docs", "config", "-o", str(out)])
    assert written.exit_code == 0, written.output
    assert out.read_text(encoding="utf-8") == render()
    printed = CliRunner().invoke(app, ["docs", "config"])
    assert printed.exit_code == 0 and printed.stdout == render()
