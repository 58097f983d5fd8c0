"""The node graph as separate processes over real DDS (localhost only, a domain per test): a short
scenario that detects, switches and records; equality with ftc-sim; bit-identical repeat runs; the
recording read back by independent readers; the latched flag for a late subscriber; realtime mode."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIG, console_script
from rosgraph import domain_id, executable, ros_env, start, stop, wait_for_line

from ftc_core.graph import topics
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.recording.reader import BagReader
from ftc_core.analysis.runs import RunData, compare, load_run
from ftc_core.scheme.simulation import simulate

# A short scenario: fault at 2 s, armed at 1.9 s (after the start-up transient), a threshold that
# detects it within a second. Only for these tests; the presets keep their own values.
SHORT = """
/**:
  ros__parameters:
    duration: {duration}
plant_sim:
  ros__parameters:
    fault_time: 2.0
diagnoser:
  ros__parameters:
    arm_time: 1.9
    threshold: 0.005
    raw_threshold: 0.5
"""


def short_params(tmp_path, duration=3.5):
    """config/practical.yaml with the short-scenario changes merged, as one file (the launcher's input)."""
    from ftc_core.analysis.runs import parameters_text
    base = load_parameter_file(CONFIG / "practical.yaml")
    params = base.with_overrides(duration=duration).with_overrides(node="plant_sim", fault_time=2.0)
    params = params.with_overrides(node="diagnoser", arm_time=1.9, threshold=0.005, raw_threshold=0.5)
    path = tmp_path / "short.yaml"
    path.write_text(parameters_text(params))
    return path, params


def launch(tmp_path, params_path, *extra, name="run", timeout=240):
    out = tmp_path / name
    summary = tmp_path / f"{name}.json"
    proc = subprocess.run([console_script("ftc-launch"), "--params", str(params_path), "--out", str(out),
                           "--summary-json", str(summary), "--domain-id", str(domain_id(10, 39)), "--quiet",
                           "--no-figures", *extra], capture_output=True, text=True, timeout=timeout)
    return proc, out, (json.loads(summary.read_text()) if summary.exists() else None)


def test_short_scenario_detects_switches_and_records(snapshot_run):
    out, doc, params = snapshot_run
    assert doc["fault_time"] == 2.0
    assert doc["detection_time"] is not None and 2.0 < doc["detection_time"] < 3.5
    assert not doc["false_alarm"]
    run = load_run(out / "ftc")
    assert run.steps == 3500
    # each switching node logged one line with the stamp, and published its active law
    observer_log = (out / "logs" / "ftc" / "observer.log").read_text()
    controller_log = (out / "logs" / "ftc" / "controller.log").read_text()
    stamp = f"t = {doc['detection_time']:.6f} s"
    assert observer_log.count("switching observer (10) -> (44)") == 1 and stamp in observer_log
    assert controller_log.count("switching control law (30) -> (51)") == 1 and stamp in controller_log
    reader = BagReader(out / "ftc")
    from ftc_core.recording.codec import deserialize
    laws = [deserialize(topics.STRING, d).data for _, _, d in reader.messages([topics.CONTROLLER_LAW])]
    modes = [deserialize(topics.STRING, d).data for _, _, d in reader.messages([topics.OBSERVER_MODE])]
    assert laws == ["(30)", "(51)"] and modes == ["(10)", "(44)"]


def test_lockstep_graph_equals_offline_simulator(snapshot_run):
    out, doc, params = snapshot_run
    graph = load_run(out / "ftc")
    offline = RunData.from_sim(simulate(params), params=params)
    diff = compare(graph, offline)
    assert diff["same_steps"] and diff["detection_agrees"], diff
    assert diff["max"] <= 1e-9, diff


def test_recording_read_by_independent_readers(snapshot_run):
    out, _, _ = snapshot_run
    bag = out / "ftc"
    from rosbags.highlevel import AnyReader
    counts, types = {}, {}
    with AnyReader([bag]) as reader:
        for connection in reader.connections:
            types[connection.topic] = connection.msgtype
        for connection, timestamp, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
            if connection.msgtype == "sensor_msgs/msg/JointState":
                assert timestamp == msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    for name in topics.LOOP_TOPICS:
        assert types[name] == "sensor_msgs/msg/JointState" and counts[name] == 3500
    assert counts[topics.CLOCK] == 3500
    assert types[topics.FAULT_DETECTED] == "std_msgs/msg/Bool" and counts[topics.FAULT_DETECTED] == 2
    assert topics.DIAGNOSTICS in types
    mcap_file = next(bag.glob("*.mcap"))
    from mcap_ros2.reader import read_ros2_messages
    seen = {}
    for m in read_ros2_messages(str(mcap_file), topics=[topics.COMMAND, topics.FAULT_DETECTED]):
        seen.setdefault(m.channel.topic, []).append(m)
    assert len(seen[topics.COMMAND]) == 3500
    assert [m.ros_msg.data for m in seen[topics.FAULT_DETECTED]] == [False, True]
    command_stamps = [m.ros_msg.header.stamp.sec * 10 ** 9 + m.ros_msg.header.stamp.nanosec for m in seen[topics.COMMAND]]
    assert command_stamps == [k * 1_000_000 for k in range(3500)]
    # rosbags parses the QoS metadata itself: the latched flag replays latched
    latched = qos[topics.FAULT_DETECTED]
    assert latched and all(q.durability.name == "TRANSIENT_LOCAL" and q.depth == 1 for q in latched)
    ours = BagReader(bag)
    loop = ours.topics[topics.COMMAND][1]
    assert loop and all(q.reliability == "reliable" and q.durability == "transient_local" for q in loop)
    assert not ours.truncated


def test_latched_topics_reach_a_late_topic_echo(tmp_path):
    path, _ = short_params(tmp_path, duration=3.0)
    env = ros_env(domain_id(10, 39))
    # the nodes stay up after the plant has ended (end_with_plant false), for the late subscriber
    nodes = [start([executable(pkg, exe), "--ros-args", "--params-file", path, "-p", "end_with_plant:=false"], env,
                   log=tmp_path / f"{exe}.log")
             for pkg, exe in (("ftc_observer", "observer_node"), ("ftc_diagnoser", "diagnoser_node"),
                              ("ftc_controller", "controller_node"))]
    plant = start([executable("ftc_plant_sim", "plant_sim_node"), "--ros-args", "--params-file", path], env,
                  log=tmp_path / "plant.log")
    try:
        assert plant.wait(timeout=120) == 0
        assert wait_for_line(tmp_path / "diagnoser_node.log", "fault detected", 5)
        # what `ros2 topic echo TOPIC --once` prints, by a stand-in that picks its QoS the same way
        echo = Path(__file__).parent / "topic_echo.py"
        printed = {topics.FAULT_DETECTED: "data: true\n---", topics.CONTROLLER_LAW: "data: (51)\n---",
                   topics.OBSERVER_MODE: "data: (44)\n---"}
        # the three late subscribers at once: each is mostly its interpreter's and rclpy's start-up
        echoes = {topic: subprocess.Popen([sys.executable, str(echo), topic], env=env, stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True) for topic in printed}
        try:
            for topic, late in echoes.items():
                stdout, stderr = late.communicate(timeout=30)
                assert late.returncode == 0 and stdout.strip() == printed[topic], (topic, stdout + stderr)
        finally:
            for late in echoes.values():
                if late.poll() is None:
                    late.kill()
                    late.wait()
    finally:
        stop(plant, *nodes)


@pytest.mark.realtime
def test_realtime_mode_runs_without_stale_steps(tmp_path):
    # at dt = 5 ms: five Python processes on two cores cannot all serve a 1 kHz loop (bench/ measures that)
    from ftc_core.analysis.runs import parameters_text
    _, params = short_params(tmp_path, duration=3.0)
    path = tmp_path / "rt.yaml"
    # a command older than 0.2 s (40 steps) is stale, as in the hardening tests: with 0.1 s, two of the
    # nodes were once seen to pause together for 0.15 s here while the plant ticked on (5 stale steps)
    params = params.with_overrides(dt=0.005).with_overrides(node="plant_sim", command_timeout=0.2)
    path.write_text(parameters_text(params))
    proc, out, doc = launch(tmp_path, path, "--mode", "realtime", name="rt")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    from ftc_core.recording.codec import deserialize
    last = None
    for _, _, data in BagReader(out / "ftc").messages([topics.DIAGNOSTICS]):
        for status in deserialize("diagnostic_msgs/msg/DiagnosticArray", data).status:
            if status.name == "plant_sim":
                last = {kv.key: kv.value for kv in status.values}
    assert last is not None and last["mode"] == "realtime"
    assert int(last["stale_steps"]) == 0, last
    assert float(last["real_time_factor"]) > 0.8, last     # stalls skip periods: simulated time lags the wall
    run = load_run(out / "ftc")
    assert run.steps > 0.9 * 600                          # the loop kept up with the plant's clock
    assert np.isfinite(run.u).all() and np.isfinite(run.xhat).all()
