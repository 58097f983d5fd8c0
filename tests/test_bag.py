"""ftc_core.bag: rosbag2-compatible MCAP writing/reading, QoS metadata, CDR without rclpy."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from ftc_core.graph import cdr, qos
from ftc_core.graph.qos import (
    CLOCK_QOS,
    DIAGNOSTICS_QOS,
    INFINITE,
    LATCHED_QOS,
    LOOP_QOS,
    QosProfile,
)
from ftc_core.recording import codec, offered_qos, writer
from ftc_core.recording.msgdefs import message_definition, msg_file
from ftc_core.recording.reader import BagReader, TopicNotFoundError
from ftc_core.recording.writer import BagWriter

JS, BOOL, CLOCK, DIAG = ("sensor_msgs/msg/JointState", "std_msgs/msg/Bool",
                         "rosgraph_msgs/msg/Clock", "diagnostic_msgs/msg/DiagnosticArray")
SEP = "=" * 80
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
        assert {m.name for m in summary.metadata_indexes} == {"ftc_ros", "rosbag2"}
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


# ------------------------------------------------------------------------------------------------
# crashes


_KILLED_WRITER = textwrap.dedent("""
    import sys, time
    from ftc_core.graph import cdr, qos
    from ftc_core.recording import codec, offered_qos, reader, writer
    path, n = sys.argv[1], int(sys.argv[2])
    w = writer.BagWriter(path, chunk_size=4096, flush_interval=None)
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
    src = Path(writer.__file__).resolve().parents[1]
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


# ------------------------------------------------------------------------------------------------
# message definitions and QoS


def _msg_text(t: str) -> str:
    with open(msg_file(t), encoding="utf-8", newline="") as f:
        return f.read()


def test_message_definition_joint_state() -> None:
    text = message_definition(JS)
    expected = (_msg_text(JS)
                + f"\n{SEP}\nMSG: std_msgs/Header\n" + _msg_text("std_msgs/msg/Header")
                + f"\n{SEP}\nMSG: builtin_interfaces/Time\n" + _msg_text("builtin_interfaces/Time"))
    assert text == expected
    assert message_definition("sensor_msgs/JointState") is text  # cached, both spellings

    diag = message_definition(DIAG)
    heads = [line for line in diag.splitlines() if line.startswith("MSG: ")]
    assert heads == ["MSG: diagnostic_msgs/DiagnosticStatus", "MSG: diagnostic_msgs/KeyValue",
                     "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    imu = message_definition("sensor_msgs/msg/Imu")
    assert imu.count("MSG: geometry_msgs/Vector3\n") == 1  # used twice, stored once
    assert message_definition(BOOL) == _msg_text(BOOL)  # no dependencies


def test_message_definition_syntax(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    msg_dir = tmp_path / "share" / "ftc_probe_msgs" / "msg"
    msg_dir.mkdir(parents=True)
    (msg_dir / "Sample.msg").write_text(
        "# comment: Fake x\n"
        "std_msgs/Header header   # a comment: Fake y\n"
        "uint8 MODE_A=1\n"
        "string NAME=\"a b\"\n"
        "Part[<=3] parts\n"
        "Part[2] pair\n"
        "int32[5] fixed\n"
        "string<=10 label\n"
        "builtin_interfaces/Duration timeout\n")
    (msg_dir / "Part.msg").write_text("float64 x 0.5\nbuiltin_interfaces/Time t\n")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    text = message_definition("ftc_probe_msgs/msg/Sample")
    heads = [line for line in text.splitlines() if line.startswith("MSG: ")]
    assert heads == ["MSG: builtin_interfaces/Duration", "MSG: ftc_probe_msgs/Part",
                     "MSG: builtin_interfaces/Time", "MSG: std_msgs/Header"]
    assert text.startswith((msg_dir / "Sample.msg").read_text() + f"\n{SEP}\n")
    # decodable by the dynamic serializer
    data = codec.serialize("ftc_probe_msgs/Sample", {"parts": [{"x": 1.5}], "label": "hi"})
    back = codec.deserialize("ftc_probe_msgs/Sample", data)
    assert back.parts[0].x == 1.5 and back.pair[1].x == 0.5 and back.label == "hi"
    # a bare (ROS 1 style) Header means std_msgs/Header when the package has no Header.msg
    (msg_dir / "Legacy.msg").write_text("Header header\nPart p\nwstring w\n")
    heads = [line for line in message_definition("ftc_probe_msgs/Legacy").splitlines()
             if line.startswith("MSG: ")]
    assert heads == ["MSG: ftc_probe_msgs/Part", "MSG: builtin_interfaces/Time",
                     "MSG: std_msgs/Header"]
    with pytest.raises(LookupError, match="Missing"):
        message_definition("ftc_probe_msgs/msg/Missing")


def test_offered_qos_yaml_text_and_parse() -> None:
    assert offered_qos.offered_qos_yaml([LATCHED_QOS]) == (
        "- history: keep_last\n  depth: 1\n  reliability: reliable\n  durability: transient_local\n"
        "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"
        "  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n"
        "  liveliness: automatic\n"
        "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
        "  avoid_ros_namespace_conventions: false")
    assert offered_qos.offered_qos_yaml([]) == "[]" and offered_qos.parse_offered_qos("[]") == []
    assert offered_qos.parse_offered_qos("") == []
    profiles = [LOOP_QOS, LATCHED_QOS, CLOCK_QOS, DIAGNOSTICS_QOS, qos.CLOCK_SUBSCRIPTION_QOS,
                QosProfile(history="keep_all", depth=0, deadline=0, lifespan=1_500_000_000,
                           liveliness="manual_by_topic", avoid_ros_namespace_conventions=True)]
    text = offered_qos.offered_qos_yaml(profiles)
    assert offered_qos.parse_offered_qos(text) == profiles
    assert "lifespan:\n    sec: 1\n    nsec: 500000000" in text
    # metadata <= v8 (integers; Foxy's Fast DDS "infinity")
    v8 = ("- history: 3\n  depth: 0\n  reliability: 2\n  durability: 1\n"
          "  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n"
          "  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: 1\n"
          "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
          "  avoid_ros_namespace_conventions: false")
    assert offered_qos.parse_offered_qos(v8) == [QosProfile(
        history="unknown", depth=0, reliability="best_effort", durability="transient_local",
        deadline=INFINITE, lifespan=0)]
    with pytest.raises(ValueError, match="durability"):
        QosProfile(durability="latched")


# ------------------------------------------------------------------------------------------------
# CDR against rclpy


def _rclpy_cases():
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, Header

    js = JointState(header=Header(stamp=Time(sec=3, nanosec=250), frame_id="base"),
                    name=["p", "pdot", "tau"], position=[1.0, -2.5, 3.25], velocity=[0.5],
                    effort=[])
    js_dict = {"header": {"stamp": {"sec": 3, "nanosec": 250}, "frame_id": "base"},
               "name": ["p", "pdot", "tau"], "position": np.array([1.0, -2.5, 3.25]),
               "velocity": [0.5], "effort": []}
    status = DiagnosticStatus(level=DiagnosticStatus.ERROR, name="ftc/observer", message="e0 > th",
                              hardware_id="", values=[KeyValue(key="e0", value="1.5"),
                                                      KeyValue(key="n", value="")])
    diag = DiagnosticArray(header=Header(stamp=Time(sec=1, nanosec=7), frame_id="x"),
                           status=[status, DiagnosticStatus(name="ok")])
    diag_dict = {"header": {"stamp": {"sec": 1, "nanosec": 7}, "frame_id": "x"},
                 "status": [{"level": 2, "name": "ftc/observer", "message": "e0 > th",
                             "hardware_id": "", "values": [{"key": "e0", "value": "1.5"},
                                                           {"key": "n", "value": ""}]},
                            {"name": "ok"}]}
    return [(BOOL, Bool(data=True), {"data": True}),
            (BOOL, Bool(data=False), {}),
            (CLOCK, Clock(clock=Time(sec=12, nanosec=345)), {"clock": {"sec": 12, "nanosec": 345}}),
            (CLOCK, Clock(clock=Time(sec=-2, nanosec=3)), {"clock": {"sec": -2, "nanosec": 3}}),
            (JS, js, js_dict),
            (DIAG, diag, diag_dict)]


def _joint_state_shapes():
    """(stamp_ns, names, position, velocity, effort, frame_id) covering alignment cases."""
    return [(0, [], [], [], [], ""),
            (1, ["a"], [1.0], [], [], ""),
            (1_000_000_123, ["ab", "c", "def"], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0],
             "odd"),
            (5 * 10**9, ["x0", "xhat_1", "dhat_1", "e0"], np.arange(4.0), [], np.ones(4), "w"),
            (-1_500_000_000, ["q"], [np.pi], [np.e], [-0.0], "abcd"),
            (42, ["u", "law"], [0.25, 1.0], [], [], "")]


def _to_rclpy_joint_state(stamp_ns, names, pos, vel, eff, frame_id):
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header

    sec, nsec = divmod(stamp_ns, 10**9)
    return JointState(header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame_id),
                      name=list(names), position=[float(v) for v in pos],
                      velocity=[float(v) for v in vel], effort=[float(v) for v in eff])


def _assert_same_cdr(ours: bytes, theirs: bytes) -> None:
    """rclpy.serialization.serialize_message (rmw_fastrtps) returns a buffer of the *estimated*
    size and leaves alignment padding uninitialized; everything else must be identical."""
    assert len(theirs) >= len(ours)
    assert theirs[:4] == ours[:4] == b"\x00\x01\x00\x00"
    diff = [i for i in range(len(ours)) if ours[i] != theirs[i]]
    assert all(ours[i] == 0 for i in diff), (ours.hex(), theirs.hex())


def test_cdr_matches_rclpy() -> None:
    serialization = pytest.importorskip("rclpy.serialization")
    for type_name, msg, as_dict in _rclpy_cases():
        ours = codec.serialize(type_name, as_dict)
        if type_name == CLOCK:
            c = as_dict["clock"]
            assert cdr.serialize_clock(c["sec"] * 10**9 + c["nanosec"]) == ours
        _assert_same_cdr(ours, serialization.serialize_message(msg))
        assert serialization.deserialize_message(ours, type(msg)) == msg
        ours_back = codec.deserialize(type_name, serialization.serialize_message(msg))
        assert codec.serialize(type_name, ours_back) == ours


def test_fast_joint_state_serializer() -> None:
    serialization = pytest.importorskip("rclpy.serialization")
    from sensor_msgs.msg import JointState

    for stamp, names, pos, vel, eff, frame in _joint_state_shapes():
        fast = cdr.serialize_joint_state(stamp, names, pos, vel, eff, frame_id=frame)
        sec, nsec = divmod(stamp, 10**9)
        generic = codec.serialize(JS, {"header": {"stamp": {"sec": sec, "nanosec": nsec},
                                                "frame_id": frame},
                                     "name": names, "position": pos, "velocity": vel,
                                     "effort": eff})
        assert fast == generic
        msg = _to_rclpy_joint_state(stamp, names, pos, vel, eff, frame)
        _assert_same_cdr(fast, serialization.serialize_message(msg))
        assert serialization.deserialize_message(fast, JointState) == msg
        got = cdr.deserialize_joint_state(serialization.serialize_message(msg))
        assert got[:3] == (stamp, frame, list(names))
        for a, b in zip(got[3:], (pos, vel, eff)):
            np.testing.assert_array_equal(a, np.asarray(b, dtype=float))


def test_cdr_equals_fast_dds_wire_bytes() -> None:
    """What a real publisher sends (and ros2 bag record stores) is byte-identical to ours."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile

    cases = [(t, m, codec.serialize(t, d)) for t, m, d in _rclpy_cases()]
    cases += [(JS, _to_rclpy_joint_state(*s), cdr.serialize_joint_state(*s[:5], frame_id=s[5]))
              for s in _joint_state_shapes()]
    old = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=random.Random(os.getpid()).randrange(100, 200))
    try:
        node = rclpy.create_node("ftc_bag_wire_check", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        qos = QoSProfile(depth=len(cases), durability=DurabilityPolicy.TRANSIENT_LOCAL)
        received: dict[int, bytes] = {}
        keep = []
        for i, (_, msg, _) in enumerate(cases):
            topic = f"/ftc_bag_wire/m{i}"
            keep.append(node.create_subscription(
                type(msg), topic, lambda raw, i=i: received.setdefault(i, raw), qos, raw=True))
            node.create_publisher(type(msg), topic, qos).publish(msg)
        deadline = time.monotonic() + 20
        while len(received) < len(cases) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        if old is None:
            os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
        else:
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = old
    if not received:
        pytest.skip("no DDS delivery on this machine")
    assert len(received) == len(cases)
    for i, (type_name, _, ours) in enumerate(cases):
        assert received[i] == ours, (type_name, received[i].hex(), ours.hex())


def test_bag_module_does_not_import_rclpy() -> None:
    code = ("import sys, ftc_core.recording.codec as b\n"
            "b.deserialize('std_msgs/Bool', b.serialize('std_msgs/Bool', {'data': True}))\n"
            "assert 'rclpy' not in sys.modules, 'rclpy imported'\n")
    src = Path(writer.__file__).resolve().parents[1]
    env = {**os.environ,
           "PYTHONPATH": os.pathsep.join([str(src), os.environ.get("PYTHONPATH", "")])}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=60)
