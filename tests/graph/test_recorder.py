"""The MCAP recorder node over real DDS: a recorder process and a publisher process per test.

Each test runs in its own ROS domain (60..89, localhost only) and takes a few seconds.
Needs the colcon workspace (scripts/setup.sh).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from rosgraph import (
    domain_id,
    executable,
    ros_env,
    signal_group,
    start,
    stop,
    wait_for_line,
)

from ftc_core.graph import cdr, qos, topics
from ftc_core.recording import codec
from ftc_core.recording.reader import BagReader

try:
    RECORDER = executable("ftc_bag", "recorder_node")
except FileNotFoundError as e:  # pragma: no cover
    pytest.skip(str(e), allow_module_level=True)
pytest.importorskip("rclpy")

REPO = Path(__file__).resolve().parents[2]
PARAMS_FILE = REPO / "config" / "practical.yaml"
DT_NS = 1_000_000
NAMES = ["p", "pdot", "tau"]
STATE, FAULT, CLOCK, DIAG = topics.PLANT_STATE, topics.PLANT_FAULT, topics.CLOCK, topics.DIAGNOSTICS

# The publisher: `steps` steps of dt_ns simulated time, one every `period` s of wall time
# (0: as fast as it can). Each step k: /diagnostics every 50 steps, the latched fault flag at k=0
# (False) and k=steps//2 (True), /clock, then the state. It waits until the recorder has
# subscribed to the topics named in argv[4], publishes, prints 'done', and lingers until stopped.
PUBLISHER = r"""
import sys, time
import rclpy
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from ftc_common.qos import to_rclpy
from ftc_core.graph import topics
from ftc_core.graph.qos import CLOCK_QOS, DIAGNOSTICS_QOS, LATCHED_QOS

steps, period, dt_ns = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
wait_for = sys.argv[4].split(",")
rclpy.init()
node = Node("test_pub")
pubs = {"/clock": node.create_publisher(Clock, "/clock", to_rclpy(CLOCK_QOS)),
        topics.PLANT_STATE: node.create_publisher(JointState, topics.PLANT_STATE,
                                                  to_rclpy(topics.LOCKSTEP_LOOP_QOS)),
        topics.PLANT_FAULT: node.create_publisher(Bool, topics.PLANT_FAULT, to_rclpy(LATCHED_QOS)),
        "/diagnostics": node.create_publisher(DiagnosticArray, "/diagnostics",
                                              to_rclpy(DIAGNOSTICS_QOS))}
deadline = time.monotonic() + 15
while any(pubs[t].get_subscription_count() == 0 for t in wait_for):
    if time.monotonic() > deadline:
        sys.exit("publisher: nobody subscribed")
    time.sleep(0.02)
time.sleep(0.3)  # let the reader side match too
print("matched", flush=True)
try:
    t_next = time.monotonic()
    for k in range(steps):
        sec, nsec = divmod(k * dt_ns, 1_000_000_000)
        if k % 50 == 0:
            d = DiagnosticArray()
            d.header.stamp.sec, d.header.stamp.nanosec = sec, nsec
            d.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name="test_pub",
                                         values=[KeyValue(key="k", value=str(k))])]
            pubs["/diagnostics"].publish(d)
        if k in (0, steps // 2):
            pubs[topics.PLANT_FAULT].publish(Bool(data=k > 0))
        c = Clock()
        c.clock.sec, c.clock.nanosec = sec, nsec
        pubs["/clock"].publish(c)
        m = JointState(name=["p", "pdot", "tau"], position=[0.1 * k, -0.5 * k, 1.0 + k])
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        pubs[topics.PLANT_STATE].publish(m)
        if period > 0:
            t_next += period
            time.sleep(max(0.0, t_next - time.monotonic()))
    print("done", steps, flush=True)
    while True:
        time.sleep(0.1)
except KeyboardInterrupt:
    pass
"""


def _publisher(env, log, steps, period, wait_for=(CLOCK, STATE, FAULT, DIAG)):
    return start([sys.executable, "-c", PUBLISHER, str(steps), str(period), str(DT_NS),
                  ",".join(wait_for)], env, log=log)


def _recorder(env, log, output, *params):
    args = [RECORDER, "--ros-args", "-p", f"output:={output}"]
    for p in params:
        args += ["-p", p]
    return start(args, env, log=log)


@pytest.fixture
def graph(tmp_path):
    """(env, list of processes to clean up)."""
    procs: list[subprocess.Popen] = []
    yield ros_env(domain_id(60, 89)), procs
    stop(*procs)


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _check_complete(reader: BagReader, steps: int, *, diagnostics: bool = True) -> None:
    """Every published message exactly once, log_time == header stamp."""
    expected = np.arange(steps, dtype=np.int64) * DT_NS
    t_stamp, names, pos, _, _ = reader.joint_states(STATE, clock="stamp")
    t_log, *_ = reader.joint_states(STATE, clock="log")
    np.testing.assert_array_equal(t_stamp, expected)
    np.testing.assert_array_equal(t_log, expected)
    assert names == NAMES
    np.testing.assert_allclose(pos[:, 2], 1.0 + np.arange(steps))
    clock = [(t, codec.deserialize(topics.topic(CLOCK).type, data).clock)
             for _, t, data in reader.messages(CLOCK)]
    assert [t for t, _ in clock] == expected.tolist()
    assert [c.sec * 10**9 + c.nanosec for _, c in clock] == expected.tolist()
    fault = [codec.deserialize(topics.BOOL, data).data for _, _, data in reader.messages(FAULT)]
    assert fault == [False, True]
    if diagnostics:
        ours = []
        for _, t, data in reader.messages(DIAG):
            msg = codec.deserialize("diagnostic_msgs/msg/DiagnosticArray", data)
            assert t == _stamp_ns(msg)
            if msg.status[0].name == "test_pub":
                ours.append(int(msg.status[0].values[0].value))
        assert ours == list(range(0, steps, 50))


def _check_qos(reader: BagReader) -> None:
    state_type, state_qos = reader.topics[STATE]
    fault_type, fault_qos = reader.topics[FAULT]
    assert (state_type, fault_type) == (topics.JOINT_STATE, topics.BOOL)
    assert len(state_qos) == 1 and len(fault_qos) == 1
    assert state_qos[0] == topics.LOCKSTEP_LOOP_QOS        # depth 1000, transient_local, reliable
    assert fault_qos[0] == qos.LATCHED_QOS                 # transient_local, depth 1
    assert reader.topics[CLOCK][1][0].durability == "volatile"


@pytest.mark.filterwarnings("ignore::DeprecationWarning:mcap_ros2.reader")
def test_end_time_finalizes_and_exits(graph, tmp_path):
    env, procs = graph
    steps = 300
    out = tmp_path / "run1"
    end_time = (steps - 1) * DT_NS / 1e9
    t0 = time.monotonic()
    rec = _recorder(env, tmp_path / "rec.log", out, f"end_time:={end_time}",
                    f"end_topics:=[{CLOCK},{STATE}]", f"metadata_file:={PARAMS_FILE}")
    procs.append(rec)
    procs.append(_publisher(env, tmp_path / "pub.log", steps, 0.001))
    rc = rec.wait(20)
    log = (tmp_path / "rec.log").read_text()
    assert rc == 0, log
    assert f"recorder: wrote {out} (" in log
    print(f"recorder ended by itself after {time.monotonic() - t0:.1f} s")

    reader = BagReader(out)
    assert not reader.truncated
    assert (out / "metadata.yaml").is_file()
    _check_complete(reader, steps)
    _check_qos(reader)
    meta = reader.metadata["ftc_ros"]
    assert meta["parameters"] == PARAMS_FILE.read_text()
    assert meta["parameter_file"] == str(PARAMS_FILE)
    assert meta["mode"] == "lockstep"
    assert meta["version"] and meta["ftc_core_version"]
    assert reader.metadata["ftc_ros_recorder"]["ended_by"] == "end_time"
    assert reader.metadata["ftc_ros_recorder"]["lost_total"] == "0"
    done = reader.completeness         # end_time and the file's dt: 0, dt, ..., end_time
    assert done.complete and (done.expected, done.recorded, done.step_topic) == (steps, steps, STATE)
    assert (done.first_ns, done.last_ns) == (0, (steps - 1) * DT_NS)

    # rosbags, on the bag directory
    from rosbags.highlevel import AnyReader
    with AnyReader([out]) as any_reader:
        conns = {c.topic: c for c in any_reader.connections}
        assert conns[STATE].msgcount == steps and conns[CLOCK].msgcount == steps
        stamps = []
        for conn, t, raw in any_reader.messages(connections=[conns[STATE]]):
            msg = any_reader.deserialize(raw, conn.msgtype)
            assert t == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            stamps.append(t)
        assert stamps == (np.arange(steps) * DT_NS).tolist()

    # mcap_ros2, on the .mcap file
    from mcap_ros2.reader import read_ros2_messages
    counts: dict[str, int] = {}
    for m in read_ros2_messages(str(out / "run1_0.mcap")):
        counts[m.channel.topic] = counts.get(m.channel.topic, 0) + 1
        if m.channel.topic == STATE:
            assert m.log_time_ns == m.publish_time_ns == _stamp_ns(m.ros_msg)
    assert counts[STATE] == steps and counts[CLOCK] == steps and counts[FAULT] == 2


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_finalizes(graph, tmp_path, sig):
    env, procs = graph
    steps = 300
    out = tmp_path / "run.mcap"
    rec = _recorder(env, tmp_path / "rec.log", out, f"topics:=[{CLOCK},{STATE},{FAULT}]")
    procs.append(rec)
    pub = _publisher(env, tmp_path / "pub.log", steps, 0.001, wait_for=(CLOCK, STATE, FAULT))
    procs.append(pub)
    assert wait_for_line(tmp_path / "pub.log", "done", 20, pub), (tmp_path / "pub.log").read_text()
    time.sleep(1.0)  # let the last messages arrive
    assert rec.poll() is None
    signal_group(rec, sig)
    rc = rec.wait(10)
    log = (tmp_path / "rec.log").read_text()
    assert rc == 0, log
    assert f"recorder: wrote {out} ({2 * steps + 2} messages, 3 topics)" in log
    reader = BagReader(out)
    assert not reader.truncated
    assert set(reader.topics) == {CLOCK, STATE, FAULT}    # the `topics` filter
    assert reader.metadata["ftc_ros_recorder"]["ended_by"] == sig.name
    stopped = reader.completeness      # no end criterion: a signal is not the run's normal end
    assert not stopped.complete and stopped.ended == f"interrupted ({sig.name})" and stopped.expected is None
    assert stopped.recorded == steps and f"{steps:,} steps" in stopped.describe(out)
    _check_complete(reader, steps, diagnostics=False)
    _check_qos(reader)


def test_sigkill_leaves_readable_prefix(graph, tmp_path):
    env, procs = graph
    steps = 5000   # 5 s at 1 kHz; the recorder is killed after ~1.5 s
    out = tmp_path / "killed"
    rec = _recorder(env, tmp_path / "rec.log", out)
    procs.append(rec)
    pub = _publisher(env, tmp_path / "pub.log", steps, 0.001)
    procs.append(pub)
    assert wait_for_line(tmp_path / "pub.log", "matched", 20, pub), (tmp_path / "pub.log").read_text()
    time.sleep(1.5)   # at least two 0.5 s flushes
    signal_group(rec, signal.SIGKILL)
    rec.wait(5)
    assert not (out / "metadata.yaml").exists()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reader = BagReader(out)
    assert reader.truncated and any("unfinished" in str(w.message) for w in caught)
    t, *_ = reader.joint_states(STATE)
    m = t.size
    assert 200 < m < steps, m
    np.testing.assert_array_equal(t, np.arange(m) * DT_NS)      # a prefix, without gaps
    clock = [t for _, t, _ in reader.messages(CLOCK)]
    assert clock == (np.arange(len(clock)) * DT_NS).tolist() and len(clock) > 200
    assert reader.metadata["ftc_ros"]["version"]
    assert reader.topics[FAULT][1][0].durability == "transient_local"
    # the recorder's own health report (1 Hz wall), recorded like any /diagnostics message
    ours = [s for _, _, data in reader.messages(DIAG)
            for s in codec.deserialize("diagnostic_msgs/msg/DiagnosticArray", data).status
            if s.name == "recorder"]
    assert ours, "no recorder diagnostics in the bag"
    values = {kv.key: kv.value for kv in ours[-1].values}
    assert ours[-1].level == 0 and int(values[f"messages {STATE}"]) > 0
    assert values[f"out_of_order {STATE}"] == "0"
    print(f"SIGKILL after ~1.5 s: {m} steps recovered")


@pytest.mark.parametrize("params,key", [
    ([], "output"),
    (["output:=OUT", "compression:=brotli"], "compression"),
    (["output:=OUT", "end_time:=3"], "end_topics"),
    (["output:=OUT", "metadata_file:=/nonexistent/params.yaml"], "metadata_file"),
])
def test_bad_parameters_exit_2(graph, tmp_path, params, key):
    env, procs = graph
    args = [RECORDER, "--ros-args"]
    for p in params:
        args += ["-p", p.replace("OUT", str(tmp_path / "bag"))]
    proc = subprocess.run([str(a) for a in args], env=env, capture_output=True, text=True,
                          timeout=20)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("recorder:")]  # not DDS noise
    assert len(lines) == 1 and lines[0].startswith(f"recorder: bad parameter {key}:"), proc.stderr
    assert not (tmp_path / "bag").exists()


def test_progress_is_announced_once_every_end_topic_has_a_publisher(tmp_path, monkeypatch):
    """A realtime plant starts on the recorder's first /ftc/recorder/progress message, so that message
    must mean "connected to every loop topic"; it is repeated while nothing changes."""
    pytest.importorskip("rclpy")
    from probe import Probe
    from std_msgs.msg import UInt64

    from ftc_common.qos import graph_qos
    domain = domain_id(60, 89)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")    # read by rclpy.init of the probe
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    recorder = start([executable("ftc_bag", "recorder_node"), "--ros-args", "-p", f"output:={tmp_path / 'bag'}",
                      "-p", "graph_mode:=realtime", "-p", "end_time:=10.0",
                      "-p", f"end_topics:=[{topics.MEASUREMENT},{topics.COMMAND}]"],
                     ros_env(domain), log=tmp_path / "recorder.log")
    probe = Probe(domain, lockstep=False)
    heard: list[int] = []
    try:
        probe.node.create_subscription(UInt64, topics.RECORDER_PROGRESS, lambda m: heard.append(m.data),
                                       graph_qos("clock", True))
        probe.publisher(topics.MEASUREMENT)                 # one of the two end topics has a publisher
        probe.wait(lambda: probe.node.count_subscribers(topics.MEASUREMENT) > 0, 20, "the recorder")
        time.sleep(1.5)
        assert heard == []
        probe.publisher(topics.COMMAND)                     # now both
        probe.wait(lambda: len(heard) >= 3, 10, "three progress messages")
        assert set(heard) == {0}
    finally:
        probe.close()
        stop(recorder)


def test_graph_mode_a_forged_stamp_before_clock_does_not_move_unstamped_messages(tmp_path, monkeypatch):
    """In graph mode /clock always comes: before it, an unstamped message is logged at 0, whatever
    stamp a (forged) stamped message carried."""
    pytest.importorskip("rclpy")
    from probe import Probe
    from std_msgs.msg import Bool

    from ftc_common.qos import graph_qos
    domain = domain_id(60, 89)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")    # read by rclpy.init of the probe
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    out = tmp_path / "bag"
    recorder = start([executable("ftc_bag", "recorder_node"), "--ros-args", "-p", f"output:={out}",
                      "-p", "graph_mode:=lockstep"], ros_env(domain), log=tmp_path / "recorder.log")
    probe = Probe(domain)
    try:
        flag = probe.node.create_publisher(Bool, topics.FAULT_DETECTED, graph_qos("latched", True))
        probe.wait(lambda: probe.matched(topics.MEASUREMENT) and flag.get_subscription_count() > 0, 20,
                   "the recorder")
        probe.publish(topics.MEASUREMENT, cdr.serialize_joint_state(10 ** 15, ["y"], [0.25]))
        time.sleep(0.3)
        flag.publish(Bool(data=True))
        time.sleep(0.5)
    finally:
        probe.close()
        stop(recorder)
    reader = BagReader(out)
    assert [t for _, t, _ in reader.messages([topics.MEASUREMENT])] == [10 ** 15]    # its own stamp
    assert [t for _, t, _ in reader.messages([topics.FAULT_DETECTED])] == [0]
