"""`swarm analyze` / `swarm plot` and tools.recording on complete, cut, damaged and foreign files."""

import json
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import harness
from recording_helpers import (
    PAPER,
    TRIANGLE,
    chunk_spans,
    cut,
    flip_byte,
    record_synthetic_run,
    with_bad_chunk_crc,
)
from swarm.tools.cli.main import app
from swarm.tools.recording.reader import RecordingError, read_run
from tiers import examples

runner = CliRunner()
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def complete(tmp_path_factory):
    """A closed 4 s recording of the triangle (converges), small chunks so there are many."""
    path = tmp_path_factory.mktemp("rec") / "triangle.mcap"
    times, positions, verdict = record_synthetic_run(path, TRIANGLE, 4.0, chunk_size=8 * 1024)
    assert verdict["converged"]
    return path, times, positions, verdict


def analyze(*args):
    return runner.invoke(app, ["analyze", *map(str, args)])


def one_line_error(result) -> str:
    assert result.exit_code == 1, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    return lines[0]


def test_analyze_recomputes_exactly_the_verdict_of_the_recorded_samples(complete):
    path, times, positions, verdict = complete
    result = analyze(path, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert {k: report[k] for k in verdict} == verdict
    assert report["truncated"] is False and report["truncation"] is None
    assert report["matches_recorded_verdict"] is True

    run = read_run(path)
    assert np.array_equal(run.times, times) and np.array_equal(run.positions, positions)
    assert [e["kind"] for e in run.events] == ["start", "stop"]
    assert run.verdict == verdict


def test_analyze_says_converged_in_words_and_exits_3_when_the_run_did_not_converge(
    tmp_path, complete
):
    result = analyze(complete[0])
    assert result.exit_code == 0
    assert "converged at t = " in result.stdout and "recorded verdict matches" in result.stdout

    early = tmp_path / "early.mcap"
    _, _, verdict = record_synthetic_run(early, PAPER, 0.5)
    assert not verdict["converged"]
    result = analyze(early)
    assert result.exit_code == 3, result.output
    assert "did NOT converge" in result.stdout


def test_a_recording_cut_mid_chunk_is_read_up_to_its_last_whole_chunk_and_analyze_says_so(
    tmp_path, complete
):
    path, times, positions, _ = complete
    spans = chunk_spans(path)
    offset, length = spans[len(spans) // 2]
    damaged = cut(path, tmp_path / "cut.mcap", offset + length // 2)

    run = read_run(damaged)
    assert run.truncated and "cut off inside the record" in run.reason
    assert 0 < len(run.times) < len(times)
    assert np.array_equal(run.positions, positions[: len(run.times)])  # a clean prefix
    assert run.verdict is None

    result = analyze(damaged, "--json")
    assert result.exit_code in (0, 3)
    report = json.loads(result.stdout)
    assert report["truncated"] is True and report["samples"] == len(run.times)
    assert "incomplete recording, read up to t = " in result.stderr
    assert "Traceback" not in result.output


def test_a_recording_whose_writer_died_between_chunks_reports_a_missing_footer(tmp_path, complete):
    path, times, _, _ = complete
    offset, length = chunk_spans(path)[2]
    # the message indexes follow each chunk; stop right before the next chunk starts
    next_offset, _ = chunk_spans(path)[3]
    run = read_run(cut(path, tmp_path / "between.mcap", next_offset))
    assert run.truncated and "no footer" in run.reason and "read 3 complete chunks" in run.reason


def test_a_chunk_with_a_wrong_crc_is_skipped_and_the_rest_is_still_read(tmp_path, complete):
    path, times, positions, _ = complete
    run = read_run(with_bad_chunk_crc(path, tmp_path / "crc.mcap", chunk=1))
    assert run.truncated and "skipped a damaged chunk" in run.reason
    assert len(run.times) < len(times)
    assert run.times[-1] == times[-1]  # chunks after the damaged one are kept
    result = analyze(tmp_path / "crc.mcap")
    assert result.exit_code in (0, 3) and "damaged chunk" in result.stderr


def test_a_byte_flipped_inside_compressed_chunk_data_is_caught(tmp_path, complete):
    path, _, _, _ = complete
    offset, length = chunk_spans(path)[0]
    run = read_run(flip_byte(path, tmp_path / "flip.mcap", offset + length - 20))
    assert run.truncated and "damaged chunk" in run.reason


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, content, expected",
    [
        ("empty.mcap", b"", "empty file"),
        ("garbage.mcap", b"\x00\x01 this is not a recording at all " * 40, "not an MCAP file"),
        ("text.mcap", b"name: paper-fig1\nd: 1.0\n", "not an MCAP file"),
        ("magic.mcap", b"\x89MCA", "inside the MCAP magic"),
    ],
)
def test_empty_garbage_and_foreign_files_give_one_line_errors(tmp_path, name, content, expected):
    path = tmp_path / name
    path.write_bytes(content)
    assert expected in one_line_error(analyze(path))
    assert expected in one_line_error(
        runner.invoke(app, ["plot", str(path), "-o", str(tmp_path / "x.png")])
    )
    with pytest.raises(RecordingError):
        read_run(path)


def test_a_missing_file_a_directory_and_an_mcap_of_someone_else_give_one_line_errors(tmp_path):
    from mcap.writer import Writer

    assert "cannot read" in one_line_error(analyze(tmp_path / "nope.mcap"))
    assert "directory" in one_line_error(analyze(tmp_path))
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as handle:
        writer = Writer(handle)
        writer.start()
        channel = writer.register_channel(
            "/chatter", "json", writer.register_schema("s", "jsonschema", b"{}")
        )
        writer.add_message(channel, 1, b'{"hello": 1}', 1)
        writer.finish()
    assert "not a swarm recording" in one_line_error(analyze(foreign))


def test_a_recording_cut_before_its_first_state_gives_a_one_line_error(tmp_path, complete):
    path = complete[0]
    first_chunk, _ = chunk_spans(path)[0]
    assert "no /state samples" in one_line_error(
        analyze(cut(path, tmp_path / "head.mcap", first_chunk + 30))
    )
    assert "before the file breaks off" in one_line_error(
        analyze(cut(path, tmp_path / "h2.mcap", 40))
    )


@settings(
    max_examples=examples(40),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(fraction=st.floats(min_value=0.0, max_value=1.0))
def test_a_recording_cut_anywhere_reads_as_a_clean_prefix_or_fails_with_a_recording_error(
    tmp_path, complete, fraction
):
    path, times, positions, _ = complete
    size = path.stat().st_size
    damaged = cut(path, tmp_path / "any.mcap", int(fraction * size))
    try:
        run = read_run(damaged)
    except RecordingError as error:
        assert len(error.lines) == 1
        return
    assert run.truncated == (damaged.stat().st_size < size)
    assert np.array_equal(run.positions, positions[: len(run.times)])


@pytest.mark.slow
def test_plot_draws_a_png_of_a_complete_and_of_a_cut_recording(tmp_path, complete):
    path = complete[0]
    out = tmp_path / "run.png"
    result = runner.invoke(app, ["plot", str(path), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == PNG_MAGIC and out.stat().st_size > 20_000

    offset, length = chunk_spans(path)[3]
    cut_png = tmp_path / "cut.png"
    result = runner.invoke(
        app, ["plot", str(cut(path, tmp_path / "c.mcap", offset + 5)), "-o", str(cut_png)]
    )
    assert result.exit_code == 0, result.output
    assert "incomplete recording" in result.stderr
    assert cut_png.read_bytes()[:8] == PNG_MAGIC


def test_plot_refuses_a_format_matplotlib_cannot_write_or_a_missing_folder(tmp_path, complete):
    path = complete[0]
    assert "unknown figure format 'docx'" in one_line_error(
        runner.invoke(app, ["plot", str(path), "-o", str(tmp_path / "a.docx")])
    )
    blocked = tmp_path / "missing-dir" / "a.png"
    refused = runner.invoke(app, ["plot", str(path), "-o", str(blocked)])
    assert "does not exist" in one_line_error(refused)


@pytest.mark.network
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_the_real_swarm_command_exits_1_with_one_line_and_no_traceback_on_damaged_files(
    tmp_path, complete
):
    path = complete[0]
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(os.urandom(4096))
    offset, _ = chunk_spans(path)[1]
    cases = [
        (["analyze", str(garbage)], 1),
        (["plot", str(garbage), "-o", str(tmp_path / "g.png")], 1),
        (["analyze", str(cut(path, tmp_path / "h.mcap", 100))], 1),
        (
            ["analyze", "--json", str(cut(path, tmp_path / "c.mcap", offset + 7))],
            3,
        ),  # 0.06 s: not yet
    ]
    for args, code in cases:
        done = harness.run_swarm(*args, timeout=60)
        assert done.returncode == code, (args, done.stderr)
        assert "Traceback" not in done.stderr
        if code == 1:
            assert len(done.stderr.strip().splitlines()) == 1 and done.stderr.startswith("error: ")
        else:
            assert json.loads(done.stdout)["truncated"] is True
            assert done.stderr.startswith("warning: ")


@settings(
    max_examples=examples(60),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(where=st.floats(min_value=0.0, max_value=1.0), value=st.integers(min_value=1, max_value=255))
def test_a_recording_with_any_one_byte_damaged_reads_or_fails_with_a_recording_error(
    tmp_path, complete, where, value
):
    path = complete[0]
    data = bytearray(path.read_bytes())
    data[int(where * (len(data) - 1))] ^= value
    damaged = tmp_path / "byte.mcap"
    damaged.write_bytes(bytes(data))
    try:
        run = read_run(damaged)
    except RecordingError as error:
        assert len(error.lines) == 1
        return
    assert run.positions.shape[1:] == (3, 2)
