"""docs/protocol.md's field tables are generated from the wire models and must match them."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from swarm.tools.cli.main import app
from swarm.tools.conformance.protocol_doc import MODELS, marked, render

PROTOCOL = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def test_the_committed_protocol_tables_are_what_the_message_models_generate():
    text = PROTOCOL.read_text(encoding="utf-8")
    assert marked(text) == ["Sense", "Cmd", "Tick", "Status"]
    assert text == render(text), (
        "docs/protocol.md's tables are out of date: run `swarm docs protocol -o docs/protocol.md`"
    )


def test_every_field_of_every_message_has_a_row_with_a_meaning():
    text = render(PROTOCOL.read_text(encoding="utf-8"))
    for name, model in MODELS.items():
        for field in model.model_fields:
            row = next(line for line in text.splitlines() if line.startswith(f"| `{field}` |"))
            assert row.count("|") == 4 and not row.endswith("|  |"), (name, field)


def test_a_changed_table_is_rewritten_and_the_verb_updates_the_file(tmp_path):
    text = PROTOCOL.read_text(encoding="utf-8")
    stale = text.replace("| `seq` | count (integer in [0, 2^53]) |", "| `seq` | integer |", 1)
    assert stale != text and render(stale) == text
    out = tmp_path / "protocol.md"
    out.write_text(stale, encoding="utf-8")
    result = CliRunner().invoke(app, ["docs", "protocol", "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_text(encoding="utf-8") == text
    printed = CliRunner().invoke(app, ["docs", "protocol"])
    assert printed.exit_code == 0 and "| `sense_seq` |" in printed.stdout
    missing = CliRunner().invoke(app, ["docs", "protocol", "-o", str(tmp_path / "none.md")])
    assert missing.exit_code == 1 and missing.output.startswith("error: ")
