"""The block writer of simulated runs' bags (BagWriter.write_steps over McapStream.add_records): the same file,
byte for byte, as mcap's own writer message by message, read the same by BagReader and by mcap's reader
with its CRC checks."""

import gc
import io
import math
import struct
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import ChunkIndex
from mcap.writer import CompressionType, Writer

from ftc_core.graph import topics as T
from ftc_core.graph.cdr import JointStateLayout, clock_rows, serialize_clock, serialize_joint_state
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.recording.codec import serialize
from ftc_core.recording.mcap_stream import McapStream
from ftc_core.recording.reader import BagReader
from ftc_core.analysis.runs import LOOP, RunData, load_run, parameters_text, write_run_bag
from ftc_core.recording.bag_writer import BagWriter
from ftc_core.scheme.simulation import simulate

CONFIG = Path(__file__).resolve().parents[2] / "config"


def random_messages(rng, count, channels):
    """(channel, log time, data, publish time, sequence) of varied sizes, times not always increasing."""
    times = np.cumsum(rng.integers(-3, 1000, count))
    return [(int(rng.integers(1, channels + 1)), int(abs(t)), rng.bytes(int(rng.integers(0, 300))),
             int(abs(t)) + 7, i) for i, t in enumerate(times)]


def drive(writer, messages, rng, blocks=False):
    """Schemas, channels, metadata, then the messages in parts of random length with now and then a flush
    or a metadata record between two parts; ``blocks``: each part through add_records (McapStream only)."""
    writer.start(profile="ros2", library="test")
    sid = writer.register_schema(name="a/msg/B", encoding="ros2msg", data=b"float64 x")
    for c in range(3):
        writer.register_channel(topic=f"/t{c}", message_encoding="cdr", schema_id=sid, metadata={"k": str(c)})
    writer.add_metadata("first", {"a": "1"})
    i = 0
    while i < len(messages):
        part = messages[i:i + int(rng.integers(1, 400))]
        if blocks:
            data = np.frombuffer(b"".join(_head(m) + m[2] for m in part), np.uint8)
            starts = np.cumsum([0] + [31 + len(m[2]) for m in part[:-1]]).astype(np.int64)
            writer.add_records(data, starts, np.array([m[0] for m in part]), np.array([m[1] for m in part]))
        else:
            for c, t, d, p, s in part:
                writer.add_message(channel_id=c, log_time=t, data=d, publish_time=p, sequence=s)
        if rng.random() < 0.1:
            writer.flush()
        if rng.random() < 0.1:
            writer.add_metadata("between", {"i": str(i)})
        i += len(part)
    writer.add_metadata("last", {"b": "2"})
    writer.finish()


def _head(message):
    c, t, d, p, s = message
    return struct.pack("<BQHIQQ", 0x05, 22 + len(d), c, s, t, p)


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
@pytest.mark.parametrize("blocks", [False, True])
def test_mcap_stream_writes_the_bytes_of_mcaps_writer(compression, blocks):
    messages = random_messages(np.random.default_rng(3), 3000, 3)
    expected, ours = io.BytesIO(), io.BytesIO()
    kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}[compression]
    drive(Writer(expected, chunk_size=20_000, compression=kind), messages, np.random.default_rng(5))
    drive(McapStream(ours, chunk_size=20_000, compression=compression), messages, np.random.default_rng(5), blocks)
    assert ours.getvalue() == expected.getvalue()
    got = [(m.channel_id, m.log_time, m.data, m.publish_time, m.sequence)
           for _, _, m in make_reader(io.BytesIO(ours.getvalue()), validate_crcs=True).iter_messages(
               log_time_order=False)]
    assert got == messages


def test_joint_state_and_clock_rows_are_the_messages_one_by_one():
    rng = np.random.default_rng(1)
    stamps = np.array([0, 1, 999_999_999, 1_000_000_000, 12_345_678_901, 40 * 10**9 - 1])
    x = rng.normal(size=(stamps.size, 4))
    names = ("x1", "x2", "x3")
    rows = JointStateLayout(names).rows(stamps, x[:, :3])
    commands = JointStateLayout(T.COMMAND_NAMES, "effort").rows(stamps, x[:, 3])
    for k, ns in enumerate(stamps):
        assert rows[k].tobytes() == serialize_joint_state(int(ns), names, x[k, :3])
        assert commands[k].tobytes() == serialize_joint_state(int(ns), T.COMMAND_NAMES, (), effort=[x[k, 3]])
        assert clock_rows(stamps)[k].tobytes() == serialize_clock(int(ns))
    assert JointStateLayout(names[:1]).rows(stamps, x[:, 0])[2].tobytes() == serialize_joint_state(
        int(stamps[2]), names[:1], [x[2, 0]])


def write_message_by_message(path, run, chunk_size):
    """The run's bag written one message at a time, in the order of the node graph's recorder."""
    meta = {"ftc_ros": {"parameters": parameters_text(run.params)}}
    n, K = run.order, run.steps
    est = np.column_stack([run.x0, run.xhat, run.dhat, run.nn, run.fault_nn, run.e0, run.weight_norms])
    ev = np.column_stack([run.P, run.P_th, run.flag, run.P_raw, run.P_raw_th, run.raw_flag, run.e0,
                          run.window, run.armed]).astype(float)
    stamps = run.stamp_ns
    fault_ns = round(run.fault_time * 1e9) if math.isfinite(run.fault_time) else None
    true_msg, false_msg = serialize(T.BOOL, {"data": True}), serialize(T.BOOL, {"data": False})
    with BagWriter(path, metadata=meta, chunk_size=chunk_size, flush_interval=None, step_topic=T.PLANT_STATE,
                   expected_steps=K, aside=True, zstd_level=1) as w:
        for topic in T.GRAPH:
            if topic.name in (T.CLOCK, *LOOP, T.PLANT_FAULT, T.FAULT_DETECTED):
                w.add_topic(topic.name, topic.type, [T.qos_for(topic.qos, run.params["plant_sim"]["lockstep"])])
        w.write(T.PLANT_FAULT, false_msg, int(stamps[0]))
        w.write(T.FAULT_DETECTED, false_msg, int(stamps[0]))
        fault_written, detected = fault_ns is None, False
        for k in range(K):
            ns = int(stamps[k])
            if not fault_written and fault_ns <= ns:
                w.write(T.PLANT_FAULT, true_msg, fault_ns)
                fault_written = True
            w.write(T.CLOCK, serialize_clock(ns), ns)
            w.write(T.PLANT_STATE, serialize_joint_state(ns, T.state_names(n), run.x[k]), ns)
            w.write(T.MEASUREMENT, serialize_joint_state(ns, T.MEASUREMENT_NAMES, [run.y[k]]), ns)
            w.write(T.ESTIMATE, serialize_joint_state(ns, T.estimate_names(n), est[k]), ns)
            w.write(T.EVALUATION, serialize_joint_state(ns, T.EVALUATION_NAMES, ev[k]), ns)
            if run.flag[k] and not detected:
                w.write(T.FAULT_DETECTED, true_msg, ns)
                detected = True
            w.write(T.COMMAND, serialize_joint_state(ns, T.COMMAND_NAMES, (), effort=[run.u[k]]), ns)
        if not fault_written:
            w.write(T.PLANT_FAULT, true_msg, fault_ns)
    return w.mcap_path


@pytest.fixture(scope="module")
def run():
    params = load_parameter_file(CONFIG / "practical.yaml").with_overrides(duration=2.5)
    return RunData.from_sim(simulate(params, ftc=True), 0, params)


def with_events(run, fault_step, detection_step):
    """The run with its fault at that step (None: none; past the end: after it) and its flag from that step."""
    flag = np.zeros(run.steps, bool)
    if detection_step is not None:
        flag[detection_step:] = True
    fault = math.inf if fault_step is None else max(fault_step * run.dt - 0.0004, 0.0)
    out = run.select(slice(None))
    out.flag, out.fault_time = flag, fault
    return out


@pytest.mark.parametrize("fault_step, detection_step, chunk_size", [
    (1200, 1700, 1 << 19), (1200, 1700, 5000), (0, 0, 1 << 14), (None, None, 1 << 16), (2499, 2499, 7000),
    (2600, None, 1 << 16), (3, 2001, 1 << 15)])
def test_a_run_bag_is_the_file_written_message_by_message(tmp_path, run, fault_step, detection_step, chunk_size):
    r = with_events(run, fault_step, detection_step)
    for d in ("one", "block"):
        (tmp_path / d).mkdir()
    expected = write_message_by_message(tmp_path / "one" / "run.mcap", r, chunk_size).read_bytes()
    path = write_run_bag(tmp_path / "block" / "run.mcap", r, chunk_size=chunk_size)
    data = path.read_bytes()
    assert data == expected
    # read back by mcap with every CRC checked, and by BagReader whole and complete
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    messages = list(reader.iter_messages(log_time_order=False))
    assert len(messages) == 6 * r.steps + 2 + (fault_step is not None) + (detection_step is not None)
    counts = reader.get_summary().statistics.channel_message_counts
    assert sum(counts.values()) == len(messages)
    bag = BagReader(path)
    assert bag.completeness.complete and bag.completeness.recorded == r.steps
    back = load_run(path, allow_incomplete=False)
    np.testing.assert_array_equal(back.x, r.x)
    np.testing.assert_array_equal(back.u, r.u)
    np.testing.assert_array_equal(back.e0, r.e0)
    assert back.fault_time == pytest.approx(r.fault_time, abs=1e-9) if fault_step is not None else back.fault_time == math.inf
    assert (back.detection_time == r.t[detection_step]) if detection_step is not None else math.isnan(back.detection_time)


class _CountingSink:
    """A file that only counts: what the stream keeps in memory is then all the memory the writing holds."""

    def __init__(self):
        self.position = 0

    def write(self, data) -> int:
        self.position += len(data)
        return len(data)

    def tell(self) -> int:
        return self.position


def test_mcap_stream_keeps_only_each_chunk_index_record_until_the_file_is_closed():
    """A recording's writer keeps, per finished chunk, its chunk index for the summary, and nothing else: the
    Python memory it holds grows by the size of that record, not by the ~900 bytes a ChunkIndex object with its
    dict took (the recorder's resident set grew by those, two chunks a second at the recorder's flush period)."""
    channels = 8
    stream = McapStream(_CountingSink(), chunk_size=1 << 19, compression="")
    stream.start(profile="ros2", library="test")
    sid = stream.register_schema(name="a/msg/B", encoding="ros2msg", data=b"float64 x")
    for c in range(channels):
        stream.register_channel(topic=f"/t{c}", message_encoding="cdr", schema_id=sid, metadata={})
    payload, t = bytes(40), 1_800_000_000 * 10**9

    def chunks(count):
        nonlocal t
        for _ in range(count):
            for c in range(1, channels + 1):
                t += 1_000_000
                stream.add_message(channel_id=c, log_time=t, data=payload, publish_time=t, sequence=1)
            stream.flush()

    chunks(50)                          # buffers and caches at their working size
    gc.collect()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        chunks(2000)
        gc.collect()
        per_chunk = (tracemalloc.get_traced_memory()[0] - before) / 2000
    finally:
        tracemalloc.stop()
    # the record the summary holds for such a chunk, as mcap's record class writes it
    record = RecordBuilder()
    ChunkIndex(message_start_time=t, message_end_time=t, chunk_start_offset=10**9, chunk_length=1000,
               message_index_offsets={c: 10**9 for c in range(1, channels + 1)}, message_index_length=500,
               compression="", compressed_size=900, uncompressed_size=900).write(record)
    index_size = len(record.end())
    assert index_size <= per_chunk * 1.05     # the records are kept (else this is no test of what is kept)
    assert per_chunk <= 1.25 * index_size     # and nothing much more: a buffer's spare room at most
    stream.finish()
