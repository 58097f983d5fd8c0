"""ftc_core.recording: rosbag2-compatible MCAP writing and reading, also of unfinished files."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from ftc_core.graph import cdr
from ftc_core.graph.qos import (
    CLOCK_QOS,
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    LOOP_QOS,
)
from ftc_core.recording import bag_writer, codec, offered_qos
from ftc_core.recording.msgdefs import message_definition
from ftc_core.recording.reader import BagReader, TopicNotFoundError
from ftc_core.recording.bag_writer import BagWriter

JS, BOOL, CLOCK, DIAG = ("sensor_msgs/msg/JointState", "std_msgs/msg/Bool",
                         "rosgraph_msgs/msg/Clock", "diagnostic_msgs/msg/DiagnosticArray")
NAMES = ["p", "pdot", "tau"]
N_STEPS = 50
DT_NS = 1_000_000
PARAMS_TEXT = "/**:\n  ros__parameters:\n    dt: 0.001\n"


def _diag(t_ns: int) -> dict:
    return {"header": {"stamp": {"sec": t_ns // 10**9, "nanosec": t_ns % 10**9}},
            "status": [{"level": 1, "name": "observer", "message": "residual high",
                        "hardware_id": "sim",
                        "values": [{"key": "e0", "value": "0.25"}, {"key": "k", "value": "7"}]}]}


def _state(k: int) -> np.ndarray:
    return np.array([0.1 * k, -0.5 * k, 1.0 + k])


@pytest.fixture
def sample_bag(tmp_path: Path) -> Path:
    """A bag directory with the four kinds of ftc_ros topics."""
    path = tmp_path / "run1"
    with BagWriter(path, metadata={"ftc_ros": {"params_file": PARAMS_TEXT}}) as w:
        w.add_topic("/clock", CLOCK, [CLOCK_QOS])
        w.add_topic("/ftc/plant/state", JS, [LOOP_QOS])
        w.add_topic("/ftc/fault_detected", BOOL, [LATCHED_QOS])
        w.add_topic("/diagnostics", DIAG, [DIAGNOSTICS_QOS])
        w.write("/ftc/fault_detected", codec.serialize(BOOL, {"data": False}), 0)
        for k in range(N_STEPS):
            t = k * DT_NS
            w.write("/clock", cdr.serialize_clock(t), t)
            x = _state(k)
            w.write("/ftc/plant/state",
                    cdr.serialize_joint_state(t, NAMES, x, velocity=2 * x, effort=[k]),
                    t, publish_time_ns=t + 7)
            if k == 30:
                w.write("/ftc/fault_detected", codec.serialize(BOOL, {"data": True}), t)
            if k % 10 == 0:
                w.write("/diagnostics", codec.serialize(DIAG, _diag(t)), t)
    return path


# ------------------------------------------------------------------------------------------------
# writing and reading back


def test_bagreader_roundtrip(sample_bag: Path) -> None:
    r = BagReader(sample_bag)
    assert not r.truncated
    assert r.path == sample_bag / "run1_0.mcap"
    assert {t: ty for t, (ty, _) in r.topics.items()} == {
        "/clock": CLOCK, "/ftc/plant/state": JS, "/ftc/fault_detected": BOOL, "/diagnostics": DIAG}
    assert r.topics["/ftc/fault_detected"][1] == [LATCHED_QOS]
    assert r.topics["/ftc/fault_detected"][1][0].durability == "transient_local"
    assert r.topics["/ftc/plant/state"][1] == [LOOP_QOS]
    assert r.counts == {"/clock": N_STEPS, "/ftc/plant/state": N_STEPS, "/ftc/fault_detected": 2,
                        "/diagnostics": 5}

    t, names, pos, vel, eff = r.joint_states("/ftc/plant/state")
    assert t.dtype == np.int64 and list(t) == [k * DT_NS for k in range(N_STEPS)]
    assert names == NAMES
    np.testing.assert_array_equal(pos, np.array([_state(k) for k in range(N_STEPS)]))
    np.testing.assert_array_equal(vel, 2 * pos)
    np.testing.assert_array_equal(eff, np.arange(N_STEPS, dtype=float)[:, None])

    msgs = list(r.messages())
    assert len(msgs) == sum(r.counts.values())
    assert [m[1] for m in msgs] == sorted(m[1] for m in msgs)  # log-time order
    flags = [(lt, codec.deserialize(BOOL, d).data) for _, lt, d in r.messages("/ftc/fault_detected")]
    assert flags == [(0, False), (30 * DT_NS, True)]
    diag = [codec.deserialize(DIAG, d) for _, _, d in r.messages(["/diagnostics"])]
    assert diag[1].status[0].values[0].key == "e0" and diag[1].status[0].level == 1
    assert diag[2].header.stamp.nanosec == 20 * DT_NS

    assert r.metadata["ftc_ros"]["params_file"] == PARAMS_TEXT
    assert r.metadata["ftc_ros"]["version"]
    meta = yaml.safe_load(r.metadata["rosbag2"]["serialized_metadata"])
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == sum(r.counts.values())
    on_disk = yaml.safe_load((sample_bag / "metadata.yaml").read_text())
    assert on_disk["rosbag2_bagfile_information"] == meta
    assert meta["relative_file_paths"] == ["run1_0.mcap"]


def test_mcap_records_follow_rosbag2(sample_bag: Path) -> None:
    from mcap.reader import make_reader

    with open(sample_bag / "run1_0.mcap", "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2" and header.library.startswith("ftc_ros/")
        assert summary.statistics.message_count == 2 + 2 * N_STEPS + 5
        assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
        assert {m.name for m in summary.metadata_indexes} == {"ftc_ros", "ftc_ros_completion", "rosbag2"}
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {CLOCK, JS, BOOL, DIAG}
        for name, s in schemas.items():
            assert s.encoding == "ros2msg" and s.data.decode() == message_definition(name)
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert by_topic["/ftc/fault_detected"].metadata["offered_qos_profiles"] == \
            offered_qos.offered_qos_yaml([LATCHED_QOS])
        msgs = [(c.topic, m) for _, c, m in reader.iter_messages(topics=["/ftc/plant/state"])]
        assert [m.sequence for _, m in msgs] == list(range(1, N_STEPS + 1))
        assert all(m.publish_time == m.log_time + 7 for _, m in msgs)


def test_rosbags_anyreader(sample_bag: Path) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosDurability, QosReliability

    # no default typestore: the types come from the bag's own ros2msg schemas
    with AnyReader([sample_bag]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in conns.items()} == {
            "/clock": CLOCK, "/ftc/plant/state": JS, "/ftc/fault_detected": BOOL,
            "/diagnostics": DIAG}
        assert conns["/ftc/plant/state"].msgcount == N_STEPS
        latched = conns["/ftc/fault_detected"].ext.offered_qos_profiles
        assert len(latched) == 1 and latched[0].durability == QosDurability.TRANSIENT_LOCAL
        assert latched[0].depth == 1 and latched[0].reliability == QosReliability.RELIABLE
        assert latched[0].deadline.sec == 9223372036 and latched[0].deadline.nsec == 854775807
        states = [(t, reader.deserialize(raw, c.msgtype))
                  for c, t, raw in reader.messages(connections=[conns["/ftc/plant/state"]])]
        assert len(states) == N_STEPS
        for k, (t, m) in enumerate(states):
            assert t == k * DT_NS
            assert m.header.stamp.sec == 0 and m.header.stamp.nanosec == k * DT_NS
            assert list(m.name) == NAMES
            np.testing.assert_array_equal(m.position, _state(k))
            np.testing.assert_array_equal(m.velocity, 2 * _state(k))
            np.testing.assert_array_equal(m.effort, [k])
        diag = [reader.deserialize(raw, c.msgtype)
                for c, _, raw in reader.messages(connections=[conns["/diagnostics"]])]
        assert diag[0].status[0].values[1].value == "7"


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # mcap_ros2.reader's own notice
def test_mcap_ros2_reader(sample_bag: Path) -> None:
    from mcap_ros2.reader import read_ros2_messages

    msgs = list(read_ros2_messages(str(sample_bag / "run1_0.mcap")))
    assert len(msgs) == 2 + 2 * N_STEPS + 5
    states = [m for m in msgs if m.channel.topic == "/ftc/plant/state"]
    assert [m.log_time_ns for m in states] == [k * DT_NS for k in range(N_STEPS)]
    assert states[3].ros_msg.name == NAMES and states[3].ros_msg.position == list(_state(3))
    assert states[3].schema.name == JS
    clocks = [m.ros_msg.clock.nanosec for m in msgs if m.channel.topic == "/clock"]
    assert clocks == [k * DT_NS for k in range(N_STEPS)]
    flags = [m.ros_msg.data for m in msgs if m.channel.topic == "/ftc/fault_detected"]
    assert flags == [False, True]


def test_single_file_and_errors(tmp_path: Path) -> None:
    path = tmp_path / "one.mcap"
    w = BagWriter(path, compression="lz4")
    w.add_topic("/a", "std_msgs/Bool", LATCHED_QOS)
    w.add_topic("/a", BOOL, LATCHED_QOS)  # same again: no-op
    with pytest.raises(ValueError, match="already added"):
        w.add_topic("/a", JS)
    with pytest.raises(ValueError, match="'/nope'"):
        w.write("/nope", b"", 0)
    for t in (5, 3, 4, 2, 9):  # two steps back in time: accepted, counted
        w.write("/a", codec.serialize(BOOL, {"data": True}), t)
    assert w.stats.out_of_order == {"/a": 2} and w.stats.messages == 5
    w.close()
    w.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        w.write("/a", b"", 0)
    assert sorted(os.listdir(tmp_path)) == ["one.mcap"]

    r = BagReader(path)
    assert [lt for _, lt, _ in r.messages()] == [2, 3, 4, 5, 9]
    with pytest.raises(TopicNotFoundError) as exc:
        list(r.messages("/missing"))
    assert "'/missing'" in str(exc.value) and "one.mcap" in str(exc.value)
    assert "\n" not in str(exc.value)
    with pytest.raises(KeyError):
        r.joint_states("/missing")
    with pytest.raises(ValueError, match="not JointState"):
        r.joint_states("/a")

    # flush_interval=0: every write finishes its chunk at once
    with BagWriter(tmp_path / "eager.mcap", flush_interval=0.0) as w:
        w.add_topic("/c", CLOCK, CLOCK_QOS)
        for k in range(3):
            w.write("/c", cdr.serialize_clock(k), k)
            assert w.stats.bytes_written > 0
    from mcap.reader import make_reader
    with open(tmp_path / "eager.mcap", "rb") as f:
        assert len(make_reader(f).get_summary().chunk_indexes) == 3

    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / "full")
    with pytest.raises(ValueError):
        BagWriter(tmp_path / "z.mcap", compression="gzip")
    with pytest.raises(ValueError, match="reserved"):
        BagWriter(tmp_path / "y.mcap", metadata={"rosbag2": {}})


def _grouped(reader: BagReader, topics: list[str]) -> dict[str, tuple[list[int], list[bytes]]]:
    out: dict[str, tuple[list[int], list[bytes]]] = {topic: ([], []) for topic in topics}
    for topic, log_time, data in reader.messages(topics):
        out[topic][0].append(log_time)
        out[topic][1].append(data)
    return out


def _assert_topic_messages_as_messages(reader: BagReader, topics: list[str]) -> None:
    expected = _grouped(reader, topics)
    got = reader.topic_messages(topics)
    assert set(got) == set(topics)
    for topic in topics:
        assert got[topic][0].dtype == np.int64
        assert got[topic][0].tolist() == expected[topic][0]
        assert got[topic][1] == expected[topic][1]


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_topic_messages_are_the_messages_by_topic(tmp_path: Path, compression: str) -> None:
    from mcap.reader import make_reader

    from ftc_core.recording.chunks import chunked_messages

    path = tmp_path / "swapped.mcap"
    with BagWriter(path, chunk_size=2048, compression=compression) as w:
        w.add_topic("/js", JS, LOOP_QOS)
        w.add_topic("/clock", CLOCK, CLOCK_QOS)
        w.add_topic("/flag", BOOL, LATCHED_QOS)
        for k in range(300):
            t = (k ^ 1) * DT_NS                       # steps swapped in pairs: log times out of file order
            w.write("/js", cdr.serialize_joint_state(t, NAMES, _state(k)), t)
            w.write("/clock", cdr.serialize_clock(t), t)
            if k % 50 == 0:                           # equal log times in several chunks: file order
                w.write("/flag", codec.serialize(BOOL, {"data": k % 100 == 0}), 7 * DT_NS)
    reader = BagReader(path)
    with open(reader.path, "rb") as f:                # the chunk path itself, not its fallback
        summary = make_reader(f).get_summary()
        assert len(summary.chunk_indexes) > 5
        raw, damaged = chunked_messages(f, summary, ["/js", "/flag"])
    assert damaged == {}
    assert raw["/js"][0].tolist() == [(k ^ 1) * DT_NS for k in range(300)]
    assert [codec.deserialize(BOOL, d).data for d in raw["/flag"][1]] == [True, False] * 3
    _assert_topic_messages_as_messages(reader, ["/js", "/flag"])
    assert reader.topic_messages("/js")["/js"][0].tolist() == [k * DT_NS for k in range(300)]
    with pytest.raises(TopicNotFoundError, match="'/nope'"):
        reader.topic_messages(["/js", "/nope"])

    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    with pytest.warns(UserWarning, match="unfinished"):
        part = BagReader(cut)
    assert 0 < part.counts["/js"] < 300
    _assert_topic_messages_as_messages(part, ["/js", "/flag", "/clock"])


# ------------------------------------------------------------------------------------------------
# crashes


_KILLED_WRITER = textwrap.dedent("""
    import sys, time
    from ftc_core.graph import cdr, qos
    from ftc_core.recording import bag_writer, codec, offered_qos, reader
    path, n = sys.argv[1], int(sys.argv[2])
    w = bag_writer.BagWriter(path, chunk_size=4096, flush_interval=None)
    w.add_topic('/js', 'sensor_msgs/msg/JointState', qos.LOOP_QOS)
    w.add_topic('/clock', 'rosgraph_msgs/msg/Clock', qos.CLOCK_QOS)
    for k in range(n):
        w.write('/js', cdr.serialize_joint_state(k, ['a', 'b'], [k, -k]), k)
    w.flush()
    for k in range(n, n + 10):  # stays in the open chunk: lost with the process
        w.write('/clock', codec.serialize('rosgraph_msgs/msg/Clock', {}), k)
    print('flushed', n, flush=True)
    time.sleep(60)
""")


def test_sigkilled_writer_leaves_readable_chunks(tmp_path: Path) -> None:
    path = tmp_path / "killed"
    n = 2000
    src = Path(bag_writer.__file__).resolve().parents[1]
    env = {**os.environ,
           "PYTHONPATH": os.pathsep.join([str(src), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path), str(n)],
                            stdout=subprocess.PIPE, env=env, text=True)
    try:
        line = proc.stdout.readline()
        assert line.split() == ["flushed", str(n)], line
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    assert not (path / "metadata.yaml").exists()

    with pytest.warns(UserWarning) as caught:
        r = BagReader(path)
    assert len(caught) == 1
    text = str(caught[0].message)
    assert "killed_0.mcap" in text and f"recovered {n} messages" in text
    assert r.truncated
    assert r.counts == {"/js": n, "/clock": 0}
    assert r.topics["/js"] == (JS, [LOOP_QOS])
    assert r.metadata["ftc_ros"]["version"]
    t, names, pos, _, _ = r.joint_states("/js")
    assert list(t) == list(range(n)) and names == ["a", "b"]
    np.testing.assert_array_equal(pos[:, 0], np.arange(n))


def _chunk_ends(mcap_file: Path) -> list[tuple[int, int]]:
    """(end offset of chunk i with its message indexes, number of messages in chunks 0..i)."""
    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    out, total = [], 0
    with open(mcap_file, "rb") as f:
        for ci in make_reader(f).get_summary().chunk_indexes:
            f.seek(ci.chunk_start_offset + 9)  # opcode + length
            chunk = Chunk.read(ReadDataStream(f))
            total += sum(isinstance(r, Message) for r in breakup_chunk(chunk))
            out.append((ci.chunk_start_offset + ci.chunk_length + ci.message_index_length, total))
    return out


def test_truncated_file_with_garbage(tmp_path: Path) -> None:
    whole = tmp_path / "whole.mcap"
    with BagWriter(whole, chunk_size=2048) as w:
        w.add_topic("/js", JS, LOOP_QOS)
        for k in range(500):
            w.write("/js", cdr.serialize_joint_state(k * DT_NS, NAMES, _state(k)), k * DT_NS)
    ends = _chunk_ends(whole)
    assert len(ends) > 5
    data = whole.read_bytes()
    rng = random.Random(1)
    for i, extra in [(2, bytes(rng.randrange(256) for _ in range(300))),  # boundary + garbage
                     (3, data[ends[3][0]:ends[3][0] + 100]),               # + half the next chunk
                     (4, b"\x06" + b"\xff" * 8)]:                          # + absurd record length
        cut = tmp_path / f"cut{i}.mcap"
        cut.write_bytes(data[:ends[i][0]] + extra)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            r = BagReader(cut)
        assert len(caught) == 1 and f"cut{i}.mcap" in str(caught[0].message)
        assert r.truncated and r.counts["/js"] == ends[i][1]
        t, _, pos, _, _ = r.joint_states("/js")
        assert list(t) == [k * DT_NS for k in range(ends[i][1])]
        np.testing.assert_array_equal(pos[-1], _state(ends[i][1] - 1))
    with pytest.raises(ValueError, match="not an MCAP"):
        (tmp_path / "junk.mcap").write_bytes(b"hello world, not mcap")
        BagReader(tmp_path / "junk.mcap")
