"""Composed mode: the loop nodes hosted in one or two container processes instead of four. The recordings
must be bit for bit those of separate processes, each hosted node must stay a ROS node of its own on the
graph, and a container stops cleanly (divergence, signal, bad roles) like a single node does."""

from __future__ import annotations

import signal
import subprocess
import time

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rosgraph import domain_id, executable, ros_env, start, stop, wait_for_line
from test_graph import launch, short_params

from ftc_core.graph import topics
from ftc_core.recording.codec import deserialize
from ftc_core.recording.reader import BagReader
from ftc_core.analysis.runs import RunData, compare, load_run
from ftc_core.scheme.simulation import simulate

CONTAINER = ("ftc_common", "container")


def recorded(bag) -> dict:
    """Every recorded message but node health (its values carry wall-clock figures): per topic, the
    (log time, bytes) of the loop topics and /clock, the bytes of the latched ones."""
    per_topic: dict = {}
    for topic, log_time, data in BagReader(bag).messages():
        if topic != topics.DIAGNOSTICS:
            timed = topic in topics.LOOP_TOPICS or topic == topics.CLOCK
            per_topic.setdefault(topic, []).append((log_time, data) if timed else data)
    return per_topic


def health_stamps(bag) -> dict[str, list[int]]:
    """Per node, the header stamps of its /diagnostics (taken from its get_clock(): simulated time)."""
    stamps: dict[str, list[int]] = {}
    for _, _, data in BagReader(bag).messages([topics.DIAGNOSTICS]):
        array = deserialize("diagnostic_msgs/msg/DiagnosticArray", data)
        for status in array.status:
            stamps.setdefault(status.name, []).append(array.header.stamp.sec * 10**9 + array.header.stamp.nanosec)
    return stamps


def test_separate_two_process_and_one_process_runs_record_the_same_bytes(tmp_path):
    """Three lockstep runs, each its own processes and DDS participants: the same bytes on every topic,
    hence also a lockstep run repeats bit for bit."""
    path, params = short_params(tmp_path, duration=1.5)
    recordings = {}
    for layout in ("separate", "plant-apart", "one"):
        proc, out, _ = launch(tmp_path, path, "--processes", layout, name=layout)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        recordings[layout] = recorded(out / "ftc")
        # every loop node's clock follows /clock, however many nodes share the process's one subscription
        stamps = health_stamps(out / "ftc")
        for node in ("plant_sim", "observer", "diagnoser", "controller"):
            assert max(stamps[node]) > 0 and all(0 <= t <= 1.5e9 for t in stamps[node]), (layout, node, stamps[node])
    reference = recordings["separate"]
    assert len(reference[topics.COMMAND]) == 1500
    for layout in ("plant-apart", "one"):
        assert recordings[layout].keys() == reference.keys(), layout
        for topic in reference:
            assert recordings[layout][topic] == reference[topic], (layout, topic)
    diff = compare(load_run(tmp_path / "one" / "ftc"), RunData.from_sim(simulate(params), params=params))
    assert diff["same_steps"] and diff["max"] <= 1e-9, diff


def graph_node_names(expected: int, timeout: float = 20.0) -> set[str]:
    """The node names on the graph (ROS_DOMAIN_ID of the environment) as `ros2 node list` shows them, once
    there are at least `expected` besides this probe, or after `timeout` s."""
    context = Context()
    rclpy.init(context=context)
    try:
        node = Node("composed_test_probe", context=context)
        deadline = time.monotonic() + timeout
        names: set[str] = set()
        while time.monotonic() < deadline:
            names = {f"{ns.rstrip('/')}/{name}" for name, ns in node.get_node_names_and_namespaces()}
            names.discard("/composed_test_probe")
            if len(names) >= expected:
                break
            time.sleep(0.2)
        node.destroy_node()
        return names
    finally:
        rclpy.shutdown(context=context)


def test_composed_nodes_stay_nodes_of_their_own_and_the_container_stops_on_sigint(tmp_path, monkeypatch):
    domain = domain_id(40, 69)
    env = ros_env(domain)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    path, _ = short_params(tmp_path, duration=30.0)
    log = tmp_path / "container.log"
    proc = start([executable(*CONTAINER), "observer", "diagnoser", "controller", "--ros-args",
                  "--params-file", str(path), "-p", "wait_for_recorder:=false"], env, log=log)
    try:
        names = graph_node_names(expected=3)
        assert {"/observer", "/diagnoser", "/controller"} <= names, names
        assert proc.poll() is None, log.read_text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=15) == 0, log.read_text()
    finally:
        stop(proc)
    assert "Traceback" not in log.read_text()


def test_container_refuses_unknown_or_missing_roles_with_one_line(tmp_path):
    env = ros_env(domain_id(40, 69))
    for roles in (["observer", "estimator"], [], ["observer", "observer"]):
        proc = subprocess.run([str(executable(*CONTAINER)), *roles, "--ros-args"], env=env,
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, (roles, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert lines[0].startswith("container: error: ") and lines[1].startswith("usage: container ROLE"), lines
        assert "Traceback" not in proc.stderr


def test_a_diverging_node_ends_its_container_with_code_3(tmp_path):
    from conftest import CONFIG
    env = ros_env(domain_id(40, 69))
    log = tmp_path / "container.log"
    proc = start([executable(*CONTAINER), "observer", "diagnoser", "controller", "plant_sim", "--ros-args",
                  "--params-file", str(CONFIG / "paper.yaml"), "-p", "duration:=2.0",
                  "-p", "wait_for_recorder:=false"], env, log=log)
    try:
        assert proc.wait(timeout=120) == 3, log.read_text()
    finally:
        stop(proc)
    assert wait_for_line(log, "diverged at t = 0 s", 1.0), log.read_text()
