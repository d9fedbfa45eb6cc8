"""swarm.sim_bridge.recorder: what a recording holds, read back with mcap's own readers."""

import json
import math

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from recording_helpers import PAPER, TRIANGLE
from swarm.formation.config import load_config
from swarm.formation.graph import Formation
from swarm.sim_bridge.recorder import Recorder
from swarm.tools.recording.reader import read_run

FORMATION = Formation(load_config(TRIANGLE))


def messages(path, topic=None):
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        return [
            (channel.topic, message, json.loads(message.data))
            for _, channel, message in reader.iter_messages(
                topics=None if topic is None else [topic]
            )
        ]


def sense_record(t, seq=1):
    return {
        "v": 1,
        "seq": seq,
        "t": t,
        "rel": {"1": [0.5, -0.25]},
        "sent_at": t,
        "delivered_at": t + 0.001,
        "age": 0.001,
        "fault": None,
    }


@pytest.mark.slow
def test_a_recording_holds_every_topic_with_its_json_schema_the_exact_state_and_its_metadata(
    tmp_path,
):
    path = tmp_path / "run.mcap"
    rng = np.random.default_rng(3)
    states = [(0.005 * k, rng.normal(size=(3, 2))) for k in range(50)]
    verdict = {
        "converged": True,
        "convergence_time": 0.1,
        "flips": 0,
        "per_agent": {"1": {"sent": 3}},
    }
    rec = Recorder(path, {"run": "r1", "mode": "lockstep", "seed": 7}, FORMATION)
    for t, p in states:
        rec.state(t, p)
    rec.sense(2, sense_record(0.02), 0.02)
    rec.sense_raw(
        3,
        b'{"v":1,"seq":9,"t":0.04,"rel":{"1":[1.0,2.0],"2":[3.0,4.0]}}',
        0.04,
        sent_at=0.04,
        delivered_at=None,
        age=None,
        fault="drop",
    )
    rec.cmd(
        2,
        {
            "v": 1,
            "seq": 1,
            "t": 0.02,
            "u": [0.1, 0.2],
            "sense_seq": 1,
            "sent_at": 0.021,
            "delivered_at": 0.0215,
            "age": 0.0005,
            "fault": None,
        },
        0.0215,
    )
    rec.cmd_raw(
        3,
        b'{"v":1,"seq":2,"t":0.04,"u":[0.0,-1.5],"sense_seq":9}',
        0.05,
        sent_at=0.045,
        delivered_at=0.05,
        age=0.005,
        fault="delay",
    )
    rec.status(
        {
            "v": 1,
            "id": 2,
            "t": 1.0,
            "mode": "lockstep",
            "ticks": 50,
            "overruns": 0,
            "late_ticks": 0,
            "max_lateness_us": 120.0,
            "stale_ticks": 0,
            "waiting_ticks": 0,
            "malformed": 0,
            "received": 50,
            "sent": 50,
            "final": False,
        },
        1.0,
    )  # a whole status, as agents send
    rec.event({"t": 0.0, "kind": "start"}, 0.0)
    rec.event({"t": 0.1, "kind": "joined", "agent": 3}, 0.1)
    assert rec.scene(0.0, states[0][1]) is True
    rec.close(verdict)

    with open(path, "rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    topics = {channel.topic for channel in summary.channels.values()}
    assert topics == {
        "/state",
        "/scene",
        "/status",
        "/faults",
        "/events",
        "/agent/1/sense",
        "/agent/2/sense",
        "/agent/3/sense",
        "/agent/1/cmd",
        "/agent/2/cmd",
        "/agent/3/cmd",
    }
    assert {c.message_encoding for c in summary.channels.values()} == {"json"}
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
    scene_channel = next(c for c in summary.channels.values() if c.topic == "/scene")
    assert summary.schemas[scene_channel.schema_id].name == "foxglove.SceneUpdate"
    counts = {
        summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()
    }
    assert counts["/state"] == 50 and counts["/faults"] == 0 and counts["/events"] == 2
    assert summary.statistics.message_count == 50 + 2 + 2 + 1 + 2 + 1

    # every message is valid against the JSON Schema of its channel
    schemas = {
        c.topic: json.loads(summary.schemas[c.schema_id].data) for c in summary.channels.values()
    }
    for topic, _, body in messages(path):
        jsonschema.validate(body, schemas[topic])

    state = messages(path, "/state")
    for (t, p), (_, message, body) in zip(states, state, strict=True):
        assert list(body) == ["t", "positions"]
        assert list(body["positions"]) == ["1", "2", "3"]
        assert body["t"] == t
        assert np.array_equal(np.array(list(body["positions"].values())), p)  # bit for bit
        assert message.log_time == round(t * 1e9)
        assert message.publish_time > 1.6e18  # wall clock, ns since 1970

    ((_, _, raw_sense),) = messages(path, "/agent/3/sense")
    assert raw_sense == {
        "v": 1,
        "seq": 9,
        "t": 0.04,
        "rel": {"1": [1.0, 2.0], "2": [3.0, 4.0]},
        "sent_at": 0.04,
        "delivered_at": None,
        "age": None,
        "fault": "drop",
    }

    run = metadata["run"]
    assert run["run"] == "r1" and run["mode"] == "lockstep" and run["seed"] == "7"
    assert json.loads(run["config"]) == FORMATION.config.model_dump(mode="json")
    assert run["version"] and run["format"] == "swarm-recording/1"
    assert json.loads(metadata["verdict"]["verdict"]) == verdict

    # and the file is sound record by record, CRCs checked
    with open(path, "rb") as handle:
        kinds = [type(r).__name__ for r in StreamReader(handle, validate_crcs=True).records]
    assert kinds[0] == "Header" and kinds[-1] == "Footer" and "DataEnd" in kinds


def test_the_scene_draws_every_agent_edge_and_clique_and_colours_flipped_cliques_red(tmp_path):
    formation = Formation(load_config(PAPER))
    right, wrong = tmp_path / "right.mcap", tmp_path / "wrong.mcap"
    for path, p in ((right, formation.target), (wrong, formation.target * np.array([-1.0, 1.0]))):
        with Recorder(path, {"run": "s"}, formation) as rec:
            rec.scene(1.5, p)
    ((_, _, good),) = messages(right, "/scene")
    ((_, _, bad),) = messages(wrong, "/scene")
    entity = good["entities"][0]
    assert entity["frame_id"] == "world" and entity["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    assert len(entity["spheres"]) == formation.n == len(entity["texts"])
    (edges,) = entity["lines"]  # every edge at its length: one green line list
    assert len(edges["points"]) == 2 * len(formation.edges) and edges["color"]["g"] > 0.7
    (blue,) = entity["triangles"]
    assert len(blue["points"]) == 3 * len(formation.cliques)
    (red,) = bad["entities"][0]["triangles"]
    assert len(red["points"]) == 3 * len(formation.cliques)
    assert red["color"]["r"] > 0.9 and red["color"]["b"] < 0.3
    assert blue["color"]["b"] > 0.9


def test_the_scene_is_recorded_at_most_scene_hz_times_per_plant_second(tmp_path):
    path = tmp_path / "scene.mcap"
    with Recorder(path, {"run": "s"}, FORMATION, scene_hz=10) as rec:
        recorded = [rec.scene(k * 0.005, FORMATION.target) for k in range(200)]  # 1 s at 200 Hz
    assert sum(recorded) == 10
    assert len(messages(path, "/scene")) == 10


def test_non_finite_values_are_recorded_as_null_and_the_file_stays_valid_json(tmp_path):
    path = tmp_path / "nan.mcap"
    with Recorder(path, {"run": "n"}, FORMATION) as rec:
        rec.state(0.0, np.array([[0.0, math.nan], [1.0, 0.0], [math.inf, 0.5]]))
        assert rec.scene(0.0, np.array([[0.0, math.nan], [1.0, 0.0], [math.inf, 0.5]])) is False
        rec.status({"id": 1, "max_lateness_us": math.inf, "ticks": np.int64(4)}, 0.0)
        rec.sense_raw(1, b"{}", 0.0, sent_at=0.0, delivered_at=math.nan, age=None)
        assert rec.sanitised == 2
    ((_, _, state),) = messages(path, "/state")
    assert state["positions"] == {"1": [0.0, None], "2": [1.0, 0.0], "3": [None, 0.5]}
    ((_, _, status),) = messages(path, "/status")
    assert status == {"id": 1, "max_lateness_us": None, "ticks": 4}
    ((_, _, sense),) = messages(path, "/agent/1/sense")
    assert sense["delivered_at"] is None
    run = read_run(path)
    assert np.isnan(run.positions[0, 0, 1]) and run.positions[0, 1, 0] == 1.0


def test_records_after_close_are_ignored_and_counted_not_raised(tmp_path):
    path = tmp_path / "late.mcap"
    rec = Recorder(path, {"run": "late"}, FORMATION)
    rec.state(0.0, FORMATION.target)
    rec.close({"converged": True})
    rec.close(None)  # idempotent
    rec.state(0.1, FORMATION.target)
    rec.cmd(1, {"u": [0, 0]}, 0.1)
    assert rec.ignored_after_close == 2
    assert len(messages(path, "/state")) == 1


def test_the_reader_counts_the_ros2_faces_cdr_copies_and_reads_the_run_whole(tmp_path):
    """A `--ros2` recording carries CDR beside the JSON (docs/ros2.md): `swarm analyze` reads
    the run from the JSON and counts the CDR, not "could not be decoded: incomplete"."""
    from swarm.runtime import cdr
    from swarm.runtime.ros2_types import TWIST

    path = tmp_path / "ros2.mcap"
    rec = Recorder(path, {"run": "r", "mode": "wall", "seed": 0}, FORMATION)
    rec.state(0.0, FORMATION.target)
    channel = rec.ros2_channel("/r/agent_1/cmd_vel", TWIST)
    rec.ros2_message(channel, 0.0, cdr.encode_twist(0.5, -0.25))
    rec.close({"converged": True})
    run = read_run(path)
    assert not run.truncated and run.undecodable == 0, run.reason
    assert run.message_counts["/r/agent_1/cmd_vel"] == 1 and run.verdict == {"converged": True}


def test_positions_of_the_wrong_shape_and_unknown_agents_are_refused(tmp_path):
    with Recorder(tmp_path / "bad.mcap", {"run": "b"}, FORMATION) as rec:
        with pytest.raises(ValueError, match=r"shape \(3, 2\)"):
            rec.state(0.0, np.zeros((4, 2)))
        with pytest.raises(ValueError, match="agent 9"):
            rec.sense(9, sense_record(0.0), 0.0)
        with pytest.raises(ValueError, match="one JSON object"):
            rec.cmd_raw(1, b"[1, 2]", 0.0, sent_at=0.0, delivered_at=0.0, age=0.0)


def test_maybe_flush_writes_the_open_chunk_only_once_per_flush_interval(tmp_path):
    path = tmp_path / "open.mcap"
    rec = Recorder(path, {"run": "o"}, FORMATION, flush_interval=1.0)
    rec.state(0.0, FORMATION.target)
    assert rec.maybe_flush(100.0) is True
    after_first = path.stat().st_size
    rec.state(0.005, FORMATION.target)
    assert rec.maybe_flush(100.9) is False
    assert path.stat().st_size == after_first  # still buffered
    assert rec.maybe_flush(101.0) is True
    assert path.stat().st_size > after_first

    run = read_run(path)  # readable while the recorder is still open
    assert run.truncated and "no footer" in run.reason
    assert run.times.tolist() == [0.0, 0.005]
    rec.close(None)
    assert read_run(path).truncated is False


def test_messages_recorded_out_of_time_order_are_indexed_in_time_order(tmp_path):
    path = tmp_path / "order.mcap"
    with Recorder(path, {"run": "o"}, FORMATION) as rec:
        for t in (0.3, 0.1, 0.2):
            rec.fault({"t": t, "kind": "delay", "agent": 1, "direction": "cmd"}, t)
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        in_time_order = [
            json.loads(m.data)["t"] for _, _, m in reader.iter_messages(log_time_order=True)
        ]
        as_written = [
            json.loads(m.data)["t"] for _, _, m in reader.iter_messages(log_time_order=False)
        ]
    assert in_time_order == [0.1, 0.2, 0.3]
    assert as_written == [0.3, 0.1, 0.2]
    with open(path, "rb") as handle:
        indexes = [r for r in StreamReader(handle).records if type(r).__name__ == "MessageIndex"]
    (index,) = indexes
    assert [log_time for log_time, _ in index.records] == [100_000_000, 200_000_000, 300_000_000]
    assert [f["t"] for f in read_run(path).faults] == [0.3, 0.1, 0.2]  # read_run keeps file order


def test_a_chunk_spans_the_earliest_and_latest_message_of_all_its_channels(tmp_path):
    path = tmp_path / "late.mcap"
    with Recorder(path, {"run": "o"}, FORMATION) as rec:
        rec.event({"kind": "a"}, 0.3)
        rec.fault({"kind": "drop"}, 0.1)  # a fault recorded at its own, earlier time
        rec.event({"kind": "b"}, 0.2)
        rec.fault({"kind": "drop"}, 0.05)
        rec.event({"kind": "c"}, 0.4)
    with open(path, "rb") as handle:
        reader = make_reader(handle, validate_crcs=True)
        summary = reader.get_summary()
        ordered = [message.log_time for _, _, message in reader.iter_messages(log_time_order=True)]
    assert ordered == sorted(ordered) and len(ordered) == 5
    (chunk,) = summary.chunk_indexes
    assert (chunk.message_start_time, chunk.message_end_time) == (50_000_000, 400_000_000)
    assert summary.statistics.message_count == 5


def test_the_recorder_keeps_nothing_per_chunk_and_the_summary_still_indexes_every_chunk(tmp_path):
    """A run writes a chunk at least every flush for as long as it goes; the summary's chunk
    indexes (an offset per channel each) used to stay in memory until the end (some 1.5 kB a
    chunk for the paper's formation, without bound). Now they wait in a temporary file."""
    import gc
    import tracemalloc

    formation = Formation(load_config(PAPER))
    path = tmp_path / "long.mcap"
    rec = Recorder(path, {"run": "long"}, formation, compression="")

    def chunks(first: int, count: int) -> None:
        for index in range(first, first + count):
            t = index * 0.02
            rec.state(t, formation.target)
            for agent in formation.ids:
                rec.sense(agent, sense_record(t, index), t)
            rec.flush()

    chunks(0, 100)
    tracemalloc.start()
    try:
        gc.collect()
        before = tracemalloc.get_traced_memory()[0]
        chunks(100, 1000)
        gc.collect()
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    rec.close({"converged": True})
    assert grown < 4000, f"{grown} bytes kept for 1000 chunks"

    with open(path, "rb") as handle:
        reader = make_reader(handle, validate_crcs=True)
        summary = reader.get_summary()
        assert summary.statistics.chunk_count == len(summary.chunk_indexes) == 1100
        assert summary.statistics.message_count == 1100 * (1 + formation.n)
        # the reader finds every message through the chunk indexes of the summary
        seqs = [
            json.loads(m.data)["seq"] for _, _, m in reader.iter_messages(topics=["/agent/4/sense"])
        ]
    assert seqs == list(range(1100))
    assert [entry.name for entry in tmp_path.iterdir()] == ["long.mcap"]  # nothing left beside it
