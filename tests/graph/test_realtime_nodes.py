"""Each realtime node alone, with the test's probe playing the rest of the loop at 200 Hz over real DDS.

The realtime rows of the hardening table (an input that stops, a stamp from the future, SIGKILL and a
restart, a plant that restarts) are node behaviours. Here no loop is closed, so a machine that stalls
a process for a while cannot make the control diverge, and these tests run in the default CI run. The
same rows in a closed loop (every node together) are the `realtime` group of test_realtime_graph.py.
"""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIG
from rosgraph import (
    domain_id,
    executable,
    ros_env,
    signal_group,
    start,
    stop,
    wait_for_line,
)

from ftc_core.graph import topics
from ftc_core.graph.cdr import (
    deserialize_joint_state,
    serialize_clock,
    serialize_joint_state,
)
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.analysis.runs import parameters_text
from ftc_core.scheme.observer import Estimate, Observer

rclpy = pytest.importorskip("rclpy")
from probe import Probe  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from ftc_common.qos import graph_qos  # noqa: E402

DOMAINS = (90, 101)           # shared with the hardening tests (ids are claimed with a lock)
DT = 0.005
DT_NS = 5_000_000
TIMEOUT = 0.2                 # input and command timeouts [s]

INPUTS = {                    # role -> the topics the probe plays for it
    "observer": (topics.MEASUREMENT, topics.COMMAND, topics.EVALUATION),
    "diagnoser": (topics.ESTIMATE, topics.MEASUREMENT),
    "controller": (topics.ESTIMATE, topics.EVALUATION),
    "plant_sim": (topics.COMMAND,),
}
OUTPUT = {"observer": topics.ESTIMATE, "diagnoser": topics.EVALUATION, "controller": topics.COMMAND,
          "plant_sim": topics.MEASUREMENT}
STALE_WORDS = {               # (role, silent input) -> (words of its STALE message, of its log line when back)
    ("observer", topics.MEASUREMENT): (f"stale input: {topics.MEASUREMENT}", f"{topics.MEASUREMENT} back after"),
    ("observer", topics.COMMAND): (f"stale input: {topics.COMMAND}", f"{topics.COMMAND} back after"),
    ("observer", topics.EVALUATION): (f"stale input: {topics.EVALUATION}", f"{topics.EVALUATION} back after"),
    ("diagnoser", topics.ESTIMATE): (f"stale input: {topics.ESTIMATE}", f"{topics.ESTIMATE} back after"),
    ("diagnoser", topics.MEASUREMENT): (f"stale input: {topics.MEASUREMENT}", f"{topics.MEASUREMENT} back after"),
    ("controller", topics.ESTIMATE): ("estimate stale: publishing safe_command", "estimate stream back"),
    ("controller", topics.EVALUATION): (f"stale input: {topics.EVALUATION}", f"{topics.EVALUATION} back after"),
    ("plant_sim", topics.COMMAND): ("command stale: applying safe_command", "command stream back"),
}
PLANT_RESTARTED = "the plant restarted; restarting from the initial state"


def node_params(path: Path, role: str, duration: float = 600.0) -> Path:
    # the plant starts once its measurement has a reader (the probe, standing in for the observer)
    loop_nodes = [role, "observer"] if role == "plant_sim" else [role]
    params = load_parameter_file(CONFIG / "practical.yaml").with_overrides(
        dt=DT, lockstep=False, duration=duration, loop_nodes=loop_nodes)
    params = params.with_overrides(node="plant_sim", command_timeout=TIMEOUT)
    params = params.with_overrides(node="diagnoser", arm_time=1000.0)       # no decision: not what is tested
    for node in ("observer", "diagnoser", "controller"):
        params = params.with_overrides(node=node, input_timeout=TIMEOUT)
    path.write_text(parameters_text(params))
    return path


class Feeder:
    """The rest of the loop at 1/dt: /clock and the role's inputs stamped t_k, from a thread, up to
    the scenario's last step. For the plant, a command for each new measurement, stamped like it (as
    the controller does)."""

    def __init__(self, probe: Probe, role: str, params: Path, payloads=None, command_lag: int = 0):
        self.probe, self.role = probe, role
        p = load_parameter_file(params)
        self.last_step = int(round(p["plant_sim"]["duration"] / DT)) - 1
        estimate = Observer(p["observer"]).estimate().to_vector()
        evaluation = [0.0, p["diagnoser"]["threshold"], 0.0, 0.0, p["diagnoser"]["raw_threshold"], 0.0, 0.0, 1.0, 0.0]
        self.payloads = {
            topics.MEASUREMENT: lambda ns: serialize_joint_state(ns, ["y"], [0.5]),
            topics.COMMAND: lambda ns: serialize_joint_state(ns, ["u"], [], effort=[0.0]),
            topics.ESTIMATE: lambda ns: serialize_joint_state(ns, Estimate.names(3), estimate),
            topics.EVALUATION: lambda ns: serialize_joint_state(ns, list(topics.EVALUATION_NAMES), evaluation),
            **(payloads or {}),
        }
        self.clock_pub = probe.node.create_publisher(Clock, topics.CLOCK, graph_qos("clock", False))
        for topic in INPUTS[role]:
            probe.publisher(topic)
        self.k = 0
        self.paused: set[str] = set()
        self.dropped: set[tuple[str, int]] = set()     # (topic, step): an input not sent at that step
        self.command_lag = command_lag                 # plant: commands stamped this many steps back
        self.longest_publish = (0.0, 0)                # (s, step): the longest a step's publishing took
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        tick = time.monotonic()
        answered = None
        while self.running:
            tick += DT
            time.sleep(max(0.0, tick - time.monotonic()))
            if self.role == "plant_sim":
                measured = self.probe.messages(topics.MEASUREMENT)[-1:]     # the newest arrival
                stamp = deserialize_joint_state(measured[0])[0] if measured else None
                lagged = None if stamp is None else stamp - self.command_lag * DT_NS
                if stamp != answered and topics.COMMAND not in self.paused and lagged is not None and lagged >= 0:
                    answered = stamp
                    self.probe.publish(topics.COMMAND, self.payloads[topics.COMMAND](lagged))
                continue
            if self.k >= self.last_step:
                continue                        # the scenario is over: the plant has stopped
            self.k += 1
            began = time.monotonic()
            self.clock_pub.publish(serialize_clock(self.k * DT_NS))
            for topic in INPUTS[self.role]:
                if topic not in self.paused and (topic, self.k) not in self.dropped:
                    self.probe.publish(topic, self.payloads[topic](self.k * DT_NS))
            self.longest_publish = max(self.longest_publish, (time.monotonic() - began, self.k))

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=2.0)


class Rig:
    def __init__(self, tmp_path: Path, role: str, duration: float = 600.0, **feeder):
        self.role = role
        self.dir = tmp_path
        self.params = node_params(tmp_path / f"{role}.yaml", role, duration)
        self.env = ros_env(domain_id(*DOMAINS))
        self.probe = Probe(int(self.env["ROS_DOMAIN_ID"]), lockstep=False)
        self.probe.dt_ns = DT_NS
        self.probe.watch_diagnostics()
        self.probe.record(OUTPUT[role])
        self.proc = None
        self.feeder = None
        try:
            self.start()
            # the feeder plays the scenario from its first step: the node must be listening by then (a
            # process starting slowly on a loaded machine missed all 400 steps of a 2 s scenario)
            for topic in INPUTS[role]:
                self.probe.wait(lambda topic=topic: self.probe.matched(topic), 60,
                                f"the {role} to subscribe to {topic}", [self.proc])
            self.feeder = Feeder(self.probe, role, self.params, **feeder)
        except BaseException:
            self.close()
            raise

    def start(self, log_suffix: str = "") -> None:
        self.log_path = self.dir / f"{self.role}{log_suffix}.log"
        self.proc = start([executable(f"ftc_{self.role}", f"{self.role}_node"), "--ros-args", "--params-file",
                           self.params], self.env, log=self.log_path)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def outputs(self) -> list[tuple[int, np.ndarray]]:
        return self.probe.vectors(OUTPUT[self.role])

    def wait_outputs(self, count: int, since: int = 0, timeout: float = 30.0) -> list:
        """Until the last `count` outputs, all after the first `since`, have increasing stamps; returns them."""
        def enough():
            got = self.outputs()[since:][-count:]
            return len(got) == count and all(b[0] > a[0] for a, b in zip(got, got[1:])) and got
        return self.probe.wait(enough, timeout, f"{count} outputs of the {self.role} after {since}", [self.proc])

    def statuses(self, since: int = 0):
        return self.probe.status(self.role)[since:]

    def wait_status(self, predicate, what: str, since: int = 0, timeout: float = 10.0):
        return self.probe.wait(lambda: next((s for s in self.statuses(since) if predicate(s)), None), timeout,
                               f"the {self.role} {what}", [self.proc])

    def close(self) -> None:
        try:
            if self.feeder is not None:
                self.feeder.close()
            self.probe.close()
        finally:
            if self.proc is not None:
                stop(self.proc)


@pytest.fixture
def rig(request, tmp_path):
    rig = Rig(tmp_path, request.param)
    yield rig
    rig.close()


def running(status) -> bool:
    return status[0] in ("OK", "WARN")


@pytest.mark.parametrize("rig", list(INPUTS), indirect=True)
def test_realtime_node_reports_a_silent_input_stale_and_resumes_when_it_is_back(rig):
    rig.wait_outputs(100)
    for topic in INPUTS[rig.role]:
        words, back = STALE_WORDS[(rig.role, topic)]
        seen, produced = len(rig.statuses()), len(rig.outputs())
        rig.feeder.paused.add(topic)
        try:
            rig.wait_status(lambda s: s[0] == "STALE" and words in s[1], f"reporting STALE: {words}", seen)
            time.sleep(0.2)
            during = rig.outputs()[produced:]
        finally:
            rig.feeder.paused.discard(topic)
        if (rig.role, topic) == ("controller", topics.ESTIMATE):      # its safe command, at the clock's step
            assert during and during[-1][1][0] == 0.0, during[-3:]
        if rig.role == "plant_sim":                                     # the plant ticks on with safe_command
            assert len(during) > 20, len(during)
        seen = len(rig.statuses())
        rig.wait_status(running, "running again", seen)
        assert wait_for_line(rig.log_path, back, 5), rig.log()
        rig.wait_outputs(50, since=len(rig.outputs()))
    assert all(np.isfinite(v).all() for _, v in rig.outputs())


@pytest.mark.parametrize("rig", list(INPUTS), indirect=True)
def test_realtime_node_refuses_a_stamp_from_the_future_and_goes_on(rig):
    rig.wait_outputs(100)
    future = (rig.feeder.k + 10 ** 6) * DT_NS
    for topic in INPUTS[rig.role]:
        rig.probe.publish(topic, rig.feeder.payloads[topic](future))
    for topic in INPUTS[rig.role]:
        rig.wait_status(lambda s: s[2].get(f"rejected {topic}:future") == "1", f"counting the future {topic}")
    # the genuine messages after it are still taken: the outputs go on, stamped at the loop's steps
    after = rig.wait_outputs(100, since=len(rig.outputs()))
    assert after[-1][0] < 10 ** 6
    if rig.role == "plant_sim":       # one ticker (a second one ran the plant at twice real time)
        assert rig.log().count("realtime ticker at") == 1, rig.log()
    assert "command stale" not in rig.statuses()[-1][1]


@pytest.mark.parametrize("rig", list(INPUTS), indirect=True)
def test_realtime_node_killed_and_restarted_resumes(rig):
    last = rig.wait_outputs(300)[-1][0]
    signal_group(rig.proc, signal.SIGKILL)
    assert rig.proc.wait(5) == -signal.SIGKILL
    time.sleep(0.5)
    killed_at = rig.feeder.k
    statuses_before = len(rig.statuses())
    rig.start(log_suffix="_restarted")
    # the restarted process's outputs are told from the killed one's by their writer, not by when they
    # arrived: on a loaded machine the probe took the killed process's last output after this point
    try:
        since = rig.probe.wait(lambda: rig.probe.writer_start(OUTPUT[rig.role]), 30,
                               "an output of the restarted node", [rig.proc])
        rig.wait_outputs(100, since=since)
    except AssertionError as exc:
        # which side a silent restart is on: the probe's writers matched with its readers or not, and what
        # the node said of its inputs (rejected, superseded) in its last status
        matched = {topic: rig.probe.publisher(topic).get_subscription_count() for topic in INPUTS[rig.role]}
        raise AssertionError(f"{exc}; killed at step {killed_at}, the feeder at step {rig.feeder.k}, its longest "
                             f"publishing (s, step) {rig.feeder.longest_publish}; readers matched by the probe's "
                             f"writers (the killed node's included until its lease ends) {matched}; the node's "
                             f"statuses since the restart {rig.statuses(statuses_before)[-2:]}; the restarted node's "
                             f"log:\n{rig.log()}") from None
    first = rig.outputs()[since][0]
    if rig.role == "plant_sim":          # a new scenario: it restarts from its initial state at t = 0
        assert first < 50 < last, (first, last)
    else:                                # it joins the running loop at the clock's step, from its initial state
        assert first >= killed_at, (first, killed_at)
    rig.wait_status(running, "running after the restart")
    assert all(np.isfinite(v).all() for _, v in rig.outputs())


@pytest.mark.parametrize("rig", ["observer", "diagnoser", "controller"], indirect=True)
def test_realtime_node_restarts_from_its_initial_state_when_the_plant_restarts(rig):
    rig.wait_outputs(200)
    before = len(rig.outputs())
    rig.feeder.k = 0                    # /clock and the inputs start again from t = 0
    resumed = rig.wait_outputs(100, since=before)
    assert resumed[-1][0] < 200, resumed[-3:]
    assert wait_for_line(rig.log_path, PLANT_RESTARTED, 5), rig.log()
    rig.wait_status(running, "running after the plant's restart", len(rig.statuses()))


@pytest.mark.parametrize("rig", list(INPUTS), indirect=True)
def test_realtime_node_stops_cleanly_on_sigint(rig):
    rig.wait_outputs(50)
    signal_group(rig.proc, signal.SIGINT)
    assert rig.proc.wait(10) == 0, rig.log()
    assert "Traceback" not in rig.log(), rig.log()


@pytest.mark.parametrize("role", ["observer", "diagnoser", "controller"])
def test_realtime_node_takes_the_end_of_the_scenario_for_its_end_not_for_stale_inputs(role, tmp_path):
    rig = Rig(tmp_path, role, duration=2.0)             # the inputs stop after step 399
    try:
        last = rig.probe.wait(lambda: (out := rig.outputs()) and out[-1][0] >= 399 and out[-1][0], 30,
                              "the last step", [rig.proc])
        time.sleep(3 * TIMEOUT)
        assert rig.outputs()[-1][0] == last == 399               # no safe command after the end
        assert all(s[0] != "STALE" for s in rig.statuses()), rig.statuses()[-1]
        assert "stale" not in rig.log(), rig.log()
    finally:
        rig.close()
