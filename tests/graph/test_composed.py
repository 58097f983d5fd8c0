"""Composed mode: the loop nodes hosted in one or two container processes instead of four. The recordings
must be bit for bit those of separate processes, each hosted node must stay a ROS node of its own on the
graph, and a container stops cleanly (divergence, signal, bad roles) like a single node does."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest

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


def health_values(bag) -> dict[str, dict[str, str]]:
    """Per node, the key/values of its last /diagnostics."""
    last: dict[str, dict[str, str]] = {}
    for _, _, data in BagReader(bag).messages([topics.DIAGNOSTICS]):
        for status in deserialize("diagnostic_msgs/msg/DiagnosticArray", data).status:
            last[status.name] = {kv.key: kv.value for kv in status.values}
    return last


def test_separate_two_process_and_one_process_runs_record_the_same_bytes(tmp_path):
    """Lockstep runs, each its own processes and DDS participants: the same bytes on every topic, whether
    the composed nodes hand their messages over in the process or go through DDS, and whether the recorder
    is hosted in their process (the default of the composed layouts: it reads the hand-over, and writes in
    a thread of its own) or runs apart; hence also a lockstep run repeats bit for bit."""
    path, params = short_params(tmp_path, duration=1.5)
    recordings = {}
    runs = {"separate": ("separate", "on", "apart"), "plant-apart": ("plant-apart", "on", "hosted"),
            "one": ("one", "on", "hosted"), "one-recorder-apart": ("one", "on", "apart"),
            "one-through-dds": ("one", "off", "hosted")}
    for name, (layout, handover, recorder) in runs.items():
        proc, out, _ = launch(tmp_path, path, "--processes", layout, "--handover", handover, "--recorder", recorder,
                              name=name)
        assert proc.returncode == 0 and "did not see the last step" not in proc.stdout, proc.stdout + proc.stderr
        assert f"the recorder {'hosted' if recorder == 'hosted' else 'in a process of its own'}" in proc.stdout
        recordings[name] = recorded(out / "ftc")
        assert BagReader(out / "ftc").completeness.complete, name
        # every loop node's clock follows /clock, however many nodes share the process's one subscription
        stamps = health_stamps(out / "ftc")
        for node in ("plant_sim", "observer", "diagnoser", "controller"):
            assert max(stamps[node]) > 0 and all(0 <= t <= 1.5e9 for t in stamps[node]), (name, node, stamps[node])
        # no node got a message twice (once handed over, once more through DDS): it would reject the copy
        rejected = {node: [k for k in values if k.startswith("rejected")] for node, values in health_values(out / "ftc").items()}
        assert not any(rejected.values()), (name, rejected)
        logs = {log.name: log.read_text() for log in (out / "logs" / "ftc").glob("*.log")}
        assert ("recorder.log" in logs) == (recorder == "apart"), (name, sorted(logs))
        if recorder == "hosted":         # first in the process of the observer, which has the plant's closing line
            (host,) = [log for log in logs if log.startswith("recorder+")]
            assert "observer" in host and ("plant_sim" in host) == (layout == "one"), host
            assert "scenario complete: 1500 steps" in "".join(logs.values()), name
        if layout != "separate":
            assert f"intra-process hand-over {'on' if handover == 'on' else 'off (FTC_HANDOVER)'}" in "".join(logs.values()), name
    reference = recordings["separate"]
    assert len(reference[topics.COMMAND]) == 1500
    for layout in runs:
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


def test_a_container_leaves_no_hand_over_profile_behind_however_it_ends(tmp_path):
    """The hand-over's Fast DDS profile is a file installed with ftc_common, not a temporary one: nothing is
    left in TMPDIR after a clean run, after a divergence and when a node cannot be made (a bad parameter,
    exit 2). (Temporary profiles leaked whenever a process was killed.)"""
    from conftest import CONFIG
    scratch = tmp_path / "tmpdir"
    scratch.mkdir()
    env = {**ros_env(domain_id(40, 69)), "TMPDIR": str(scratch)}
    roles = ["observer", "diagnoser", "controller", "plant_sim"]
    for extra, code in ((["-p", "dt:=-1.0"], 2), (["-p", "duration:=0.2"], 0), ([], 3)):
        params = CONFIG / ("paper.yaml" if code == 3 else "practical.yaml")   # the paper's numbers diverge at once
        proc = subprocess.run([str(executable(*CONTAINER)), *roles, "--ros-args", "--params-file", str(params),
                               "-p", "wait_for_recorder:=false", "-p", "duration:=2.0", *extra], env=env,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == code, (extra, proc.stderr[-2000:])
        assert "intra-process hand-over on" in proc.stderr or code == 2, proc.stderr[-2000:]
        assert not list(scratch.glob("ftc_handover_*")), (extra, sorted(scratch.iterdir()))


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


def graph_endpoints(topic: str, timeout: float = 20.0) -> tuple[set[str], set[str]]:
    """(the nodes writing `topic`, the nodes reading it) as `ros2 topic info -v` lists them."""
    context = Context()
    rclpy.init(context=context)
    try:
        node = Node("composed_test_probe", context=context)
        deadline = time.monotonic() + timeout
        while True:
            writers = {info.node_name for info in node.get_publishers_info_by_topic(topic)}
            readers = {info.node_name for info in node.get_subscriptions_info_by_topic(topic)}
            if (writers and len(readers) >= 2) or time.monotonic() > deadline:
                node.destroy_node()
                return writers, readers
            time.sleep(0.2)
    finally:
        rclpy.shutdown(context=context)


def test_a_reader_in_another_process_gets_what_the_hand_over_keeps_in_the_process(tmp_path, monkeypatch):
    """All four nodes composed, handing over in the process: the graph still lists every endpoint, and an
    echo from another process gets the loop's messages (the writer then writes to DDS too) and a latched
    value it joined late for."""
    import sys

    domain = domain_id(40, 69)
    env = ros_env(domain)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    path, _ = short_params(tmp_path, duration=600.0)
    log = tmp_path / "container.log"
    proc = start([executable(*CONTAINER), "observer", "diagnoser", "controller", "plant_sim", "--ros-args",
                  "--params-file", str(path), "-p", "wait_for_recorder:=false"], {**env, "FTC_HANDOVER": "on"}, log=log)
    echo = Path(__file__).parent / "topic_echo.py"
    try:
        assert wait_for_line(log, "intra-process hand-over on", 60), log.read_text()
        writers, readers = graph_endpoints(topics.COMMAND)
        assert writers == {"controller"} and {"observer", "plant_sim"} <= readers, (writers, readers)
        command = subprocess.run([sys.executable, str(echo), topics.COMMAND, "--timeout", "30"], env=env,
                                 capture_output=True, text=True, timeout=60)
        assert command.returncode == 0 and "effort:" in command.stdout, command.stdout + command.stderr
        law = subprocess.run([sys.executable, str(echo), topics.CONTROLLER_LAW, "--timeout", "30"], env=env,
                             capture_output=True, text=True, timeout=60)
        assert law.returncode == 0 and law.stdout.strip() in ("data: (30)\n---", "data: (51)\n---"), law.stdout + law.stderr
        assert proc.poll() is None, log.read_text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=15) == 0, log.read_text()
    finally:
        stop(proc)
    assert "Traceback" not in log.read_text()


def realtime_too_fast(tmp_path, dt: float, duration: float) -> Path:
    from ftc_core.analysis.runs import parameters_text
    _, params = short_params(tmp_path, duration=duration)
    # a command is STALE after command_timeout of wall time too: on a loaded machine the whole process
    # can be descheduled for more than the default 50 ms, which is the safety net at work, not a backlog.
    # The backlog this test is about shows in the command's age in steps (command_lag_p99_steps).
    params = params.with_overrides(dt=dt, lockstep=False, command_timeout=1.0)
    path = tmp_path / "too_fast.yaml"
    path.write_text(parameters_text(params))
    return path


def run_too_fast(tmp_path, groups: list[list[str]], dt: float, duration: float,
                 **env_extra: str) -> dict[str, dict[str, str]]:
    """Realtime at a rate no 2-core machine keeps in Python: the processes of `groups` (the plant's last),
    to the end of the scenario; the last /diagnostics values of each node."""
    from probe import Probe
    domain = domain_id(40, 69)
    env = ros_env(domain, **env_extra)
    path = realtime_too_fast(tmp_path, dt, duration)
    probe = Probe(domain, lockstep=False)
    probe.watch_diagnostics()
    procs = []
    try:
        for i, roles in enumerate(groups):
            command = [executable(*CONTAINER), *roles] if len(roles) > 1 else [executable(*ROLE_EXECUTABLES[roles[0]])]
            procs.append(start([*command, "--ros-args", "--params-file", str(path), "-p", "wait_for_recorder:=false"],
                               env, log=tmp_path / f"group{i}.log"))
        logs = "\n".join((tmp_path / f"group{i}.log").read_text() for i in range(len(groups)))
        assert procs[-1].wait(timeout=180) == 0, logs
        time.sleep(0.5)                      # the last diagnostics on their way
        statuses = {name: probe.status(name) for name in ("plant_sim", "observer", "diagnoser", "controller")}
        assert all(statuses.values()), f"no /diagnostics from {[name for name, got in statuses.items() if not got]}"
        return {name: got[-1][2] for name, got in statuses.items()}
    finally:
        stop(*procs)
        probe.close()


ROLE_EXECUTABLES = {"plant_sim": ("ftc_plant_sim", "plant_sim_node"), "observer": ("ftc_observer", "observer_node")}


def test_realtime_too_fast_for_the_machine_degrades_instead_of_diverging_when_composed(tmp_path):
    """dt = 0.1 ms: no Python loop of four nodes keeps 10 kHz. Composed with the hand-over, each tick
    runs the whole loop in the ticker's thread, so the plant falls behind the wall clock (skipped periods,
    real-time factor below 1) while the command it applies stays at most a step old: the run ends
    normally instead of diverging on an ever older command."""
    # 3 s: a shorter run can end before the probe has discovered the container (1.2 s did once, on a quiet
    # machine: no /diagnostics from any node); the probe reads the nodes' /diagnostics, which are volatile
    last = run_too_fast(tmp_path, [["observer", "diagnoser", "controller", "plant_sim"]], dt=1e-4, duration=3.0)
    plant = last["plant_sim"]
    assert int(plant["skipped_periods"]) > 0 and float(plant["real_time_factor"]) < 0.9, plant
    assert int(plant["command_lag_p99_steps"]) <= 2, plant
    assert int(plant["stale_steps"]) == 0, plant
    assert all(float(values["loop_rate_hz"]) >= 0 for values in last.values()), last
    # the ticker's CPU a step (the whole loop's here) is some, and no more than the wall time a step took
    assert 0 < float(plant["step_cpu_us"]) * 1e-6 <= 1e-4 / float(plant["real_time_factor"]), plant


@pytest.mark.realtime
def test_realtime_too_fast_for_the_machine_skips_to_the_newest_sample_across_processes(tmp_path):
    """dt = 0.5 ms with the plant in a process of its own: the composed nodes cannot follow its rate, so
    they pass over the measurements a newer one has overtaken and bridge the steps; the command's age
    stays bounded (a backlog worked through in order grew it without bound and diverged). Scheduling left
    alone (FTC_REALTIME_PRIORITY=0): with their loop threads in SCHED_FIFO the three kept up with 2 kHz
    here, and at 10 kHz a loaded machine's stalls were longer than the preset tolerates."""
    # 5 s: in 2 s runs on a quiet machine the probe twice had the observer's /diagnostics alone
    last = run_too_fast(tmp_path, [["observer", "diagnoser", "controller"], ["plant_sim"]], dt=5e-4, duration=5.0,
                        FTC_REALTIME_PRIORITY="0")
    plant, observer = last["plant_sim"], last["observer"]
    assert int(observer["superseded_samples"]) > 0 and int(observer["skipped_steps"]) > 0, last
    # The command's age stays bounded; how small is the scheduler's. Without SCHED_FIFO and with other work
    # on the machine, p99 was 22-104 steps; with the passing-over disabled (a scratch run) 51 and 88, as
    # the plant fell behind its 2 kHz too: the counts above are what tell the passing-over works.
    lag = {key: plant[key] for key in ("command_lag_p99_steps", "max_command_lag_steps", "late_steps",
                                       "skipped_periods", "real_time_factor")}
    assert int(plant["command_lag_p99_steps"]) <= 250, lag
