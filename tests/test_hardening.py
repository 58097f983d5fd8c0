"""Hardening against bad input, bad parameters, stale and dying processes, over real DDS.

Every test starts real node processes in a ROS domain of its own (90..101, localhost only) and a
`Probe` in the test process: an rclpy node with its own context, spun in a thread, that publishes
crafted raw CDR messages with the graph's QoS, records what the nodes publish, reads /diagnostics
and calls the parameter services. Scenarios are short (a second or two of simulated time).
Needs the colcon workspace (scripts/setup.sh).
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIG, console_script
from rosgraph import (
    domain_id,
    executable,
    ros_env,
    signal_group,
    start,
    stop,
    wait_for_line,
)

from ftc_core.cli.processes import participant_segments, remove_stale_shared_memory
from ftc_core.graph import topics
from ftc_core.graph.cdr import deserialize_joint_state, serialize_joint_state
from ftc_core.parameters.schema import load_parameter_file
from ftc_core.recording.codec import deserialize
from ftc_core.recording.reader import BagReader
from ftc_core.recording.runs import parameters_text
from ftc_core.scheme.observer import Estimate

rclpy = pytest.importorskip("rclpy")
from probe import LEVEL, Probe  # noqa: E402

from ftc_common.qos import graph_qos  # noqa: E402

try:
    NODES = {role: executable(f"ftc_{role}", f"{role}_node")
             for role in ("plant_sim", "observer", "diagnoser", "controller")}
    NODES["recorder"] = executable("ftc_bag", "recorder_node")
except FileNotFoundError as exc:  # pragma: no cover
    pytest.skip(str(exc), allow_module_level=True)

DOMAINS = (90, 101)
DT_NS = 1_000_000
EST_NAMES = Estimate.names(3)


# --- helpers ------------------------------------------------------------------------------------

def write_params(path: Path, base: str = "practical.yaml", node: str | None = None, **overrides) -> Path:
    """A preset with some values replaced, as one effective parameter file."""
    params = load_parameter_file(CONFIG / base)
    if overrides:
        params = params.with_overrides(node=node, **overrides)
    path.write_text(parameters_text(params))
    return path


def start_node(role: str, params: Path, env: dict, log_dir: Path, *extra: str):
    return start([NODES[role], "--ros-args", "--params-file", params, *extra], env, log=log_dir / f"{role}.log")


def processes_mentioning(text: str) -> list[tuple[int, str]]:
    """(pid, command line) of every live process whose command line contains `text`."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = next((line for line in (entry / "status").read_text().splitlines()
                          if line.startswith("State:")), "")
        except OSError:
            continue
        if text in cmdline and "zombie" not in state:
            found.append((int(entry.name), cmdline))
    return found


def level_of(status) -> str:
    """The level name of a DiagnosticStatus read from a bag (an int there, bytes in rclpy)."""
    level = status.level
    return LEVEL[bytes([level]) if isinstance(level, int) else level]


def kill_pids(pids) -> None:
    for pid, _ in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.fixture
def domain(monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")   # read by rclpy.init of the probe
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    return domain_id(*DOMAINS)


# --- 4. parameters ------------------------------------------------------------------------------

def _edit(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


PRACTICAL = (CONFIG / "practical.yaml").read_text()
BAD_FILES = {   # case: (file text, the key the line must name, words of the reason)
    "unknown key": (_edit(PRACTICAL, "    window: 1.0\n", "    window: 1.0\n    windw: 2.0\n"),
                    "diagnoser.windw", "unknown key"),
    "wrong type": (_edit(PRACTICAL, "    window: 1.0\n", "    window: fast\n"), "diagnoser.window",
                   "expected a number"),
    "integer for a double": (_edit(PRACTICAL, "    window: 1.0\n", "    window: 1\n"), "diagnoser.window",
                             "expected a double"),
    "out of range": (_edit(PRACTICAL, "    threshold: 0.001962\n", "    threshold: -0.5\n"),
                     "diagnoser.threshold", "must be > 0"),
    "inconsistent": (_edit(PRACTICAL, "    window: 1.0\n", "    window: 20.0\n"), "window",
                     "exceeds max_window"),
    "missing value": (_edit(PRACTICAL, "    window: 1.0\n", "    window:\n"), "diagnoser.window",
                      "expected a number, got None"),
    "wrong array length": (_edit(PRACTICAL, "    kappa: [16.7, 4.9, 2.8, 0.15]\n", "    kappa: [16.7, 4.9]\n"),
                           "kappa", "expected 4 entries"),
    "not YAML": (_edit(PRACTICAL, "    window: 1.0\n", "    window: [1.0\n"), "not valid YAML", "line"),
    "unknown section": (PRACTICAL + "diagnoserr:\n  ros__parameters:\n    window: 1.0\n", "diagnoserr",
                        "unknown node"),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_parameter_file_stops_the_node_with_one_line(case, tmp_path, domain):
    text, key, reason = BAD_FILES[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    env = ros_env(domain)
    proc = subprocess.run([NODES["diagnoser"], "--ros-args", "--params-file", path], env=env,
                          capture_output=True, text=True, timeout=30)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert len(lines) == 1, proc.stderr
    assert key in lines[0] and reason in lines[0], lines[0]
    assert "Traceback" not in proc.stdout + proc.stderr


@pytest.mark.parametrize("role", ["plant_sim", "observer", "controller"])
def test_every_node_refuses_an_unknown_key_in_its_section(role, tmp_path, domain):
    path = tmp_path / "bad.yaml"
    path.write_text(_edit(PRACTICAL, f"{role}:\n  ros__parameters:\n",
                          f"{role}:\n  ros__parameters:\n    not_a_key: 1.0\n"))
    proc = subprocess.run([NODES[role], "--ros-args", "--params-file", path], env=ros_env(domain),
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and f"'{role}.not_a_key': unknown key" in proc.stderr


@pytest.mark.parametrize("override, words", [
    ("bogus:=1.0", "parameter 'bogus': unknown key for node 'diagnoser'"),
    ("wait_for_recorder:=maybe", "parameter 'wait_for_recorder': expected true or false, got 'maybe'"),
    ("dt:=0.5", "parameter 'dt': must be <= 0.1, got 0.5"),
])
def test_bad_command_line_override_stops_the_node(override, words, tmp_path, domain):
    proc = subprocess.run([NODES["diagnoser"], "--ros-args", "--params-file", CONFIG / "practical.yaml",
                           "-p", override], env=ros_env(domain), capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and words in proc.stderr, proc.stderr
    assert proc.stderr.strip().count("\n") == 0, proc.stderr


def test_recorder_without_output_stops_with_one_line(tmp_path, domain):
    proc = subprocess.run([NODES["recorder"], "--ros-args", "-p", "compression:=zstd"], env=ros_env(domain),
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "output: required" in proc.stderr, proc.stderr


def test_launcher_refuses_a_bad_file_before_starting_anything(tmp_path, domain):
    text, key, reason = BAD_FILES["out of range"]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    out = tmp_path / "run"
    proc = subprocess.run([console_script("ftc-launch"), "--params", path, "--out", out, "--domain-id",
                           str(domain), "--quiet", "--no-figures"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and key in proc.stderr and reason in proc.stderr
    assert not (out / "ftc").exists() and not processes_mentioning(str(path))


# --- the diagnoser alone in lockstep, fed by the probe ----------------------------------------------

def diagnoser_inputs(steps: int, seed: int = 0):
    """Plausible inputs per step: (estimate vector, y)."""
    rng = np.random.default_rng(seed)
    return [(rng.normal(0.0, 0.05, len(EST_NAMES)), float(rng.normal(0.0, 0.5))) for _ in range(steps)]


def estimate_msg(k: int, values, names=EST_NAMES, stamp_ns: int | None = None) -> bytes:
    return serialize_joint_state(k * DT_NS if stamp_ns is None else stamp_ns, names, values)


def y_msg(k: int, y, stamp_ns: int | None = None) -> bytes:
    return serialize_joint_state(k * DT_NS if stamp_ns is None else stamp_ns, topics.MEASUREMENT_NAMES, [y])


class DiagnoserRig:
    """A lockstep diagnoser process, and the probe playing the observer and the plant for it."""

    def __init__(self, tmp_path: Path, domain: int, name: str = "diagnoser"):
        self.dir = tmp_path / name
        self.dir.mkdir()
        self.env = ros_env(domain)
        self.params = write_params(self.dir / "params.yaml")
        self.proc = start_node("diagnoser", self.params, self.env, self.dir)
        self.probe = Probe(domain)
        self.probe.record(topics.EVALUATION, copies=2)       # the observer's and the controller's readers
        self.probe.watch_diagnostics()
        for topic in (topics.ESTIMATE, topics.MEASUREMENT):
            self.probe.wait(lambda: self.probe.matched(topic), 30, f"the diagnoser on {topic}", [self.proc])
        self.sent = 0

    @property
    def log(self) -> str:
        return (self.dir / "diagnoser.log").read_text(errors="replace")

    def feed(self, inputs, k0: int) -> None:
        """Publish the inputs of steps k0.. and wait for their evaluations."""
        for i, (estimate, y) in enumerate(inputs):
            self.probe.publish(topics.ESTIMATE, estimate_msg(k0 + i, estimate))
            self.probe.publish(topics.MEASUREMENT, y_msg(k0 + i, y))
        self.wait_steps(k0 + len(inputs))

    def wait_steps(self, count: int) -> None:
        self.probe.wait(lambda: len(self.probe.messages(topics.EVALUATION)) >= count, 30,
                        f"{count} evaluations", [self.proc])

    def evaluations(self) -> list[tuple[int, np.ndarray]]:
        return self.probe.vectors(topics.EVALUATION)

    def latest_status(self, predicate=lambda s: True, timeout: float = 5.0):
        return self.probe.wait(lambda: next((s for s in reversed(self.probe.status("diagnoser")) if predicate(s)),
                                            None), timeout, "a diagnoser status", [self.proc])

    def close(self) -> None:
        try:
            self.probe.close()
        finally:
            stop(self.proc)


@pytest.fixture
def rig(tmp_path, domain):
    rig = DiagnoserRig(tmp_path, domain)
    try:
        yield rig
    finally:
        rig.close()


def test_runtime_parameter_changes_are_validated(rig):
    P_TH = topics.EVALUATION_NAMES.index("P_th")
    WINDOW = topics.EVALUATION_NAMES.index("window")
    inputs = diagnoser_inputs(30)
    rig.feed(inputs[:10], 0)
    assert all(v[P_TH] == 0.001962 for _, v in rig.evaluations())

    refused = {
        "threshold": (-1.0, "parameter 'threshold': must be > 0, got -1.0"),
        "window": (20.0, "parameter 'window': 20.0 exceeds max_window 10.0"),
        "arm_time": (-3.0, "Parameter arm_time out of range Min: 0.0"),      # rclpy's range check
        "max_window": (20.0, "read-only"),
    }
    for name, (value, reason) in refused.items():
        (result,) = rig.probe.set_parameters("diagnoser", **{name: value})
        assert not result.successful and reason in result.reason, (name, result.reason)
    (result,) = rig.probe.set_parameters("diagnoser", threshold="high")      # wrong type
    assert not result.successful and "Wrong parameter type" in result.reason, result.reason    # rclpy's
    (result,) = rig.probe.set_parameters("diagnoser", no_such_parameter=1.0)
    assert not result.successful, result.reason
    assert rig.probe.get_parameter("diagnoser", "threshold") == 0.001962
    assert rig.probe.get_parameter("diagnoser", "window") == 1.0
    rig.feed(inputs[10:20], 10)
    assert all(v[P_TH] == 0.001962 and v[WINDOW] == 1.0 for _, v in rig.evaluations()), "a refused value applied"

    (result,) = rig.probe.set_parameters("diagnoser", threshold=0.5)
    assert result.successful, result.reason
    (result,) = rig.probe.set_parameters("diagnoser", window=2.0)
    assert result.successful, result.reason
    rig.feed(inputs[20:21], 20)
    k, values = rig.evaluations()[20]
    assert k == 20 and values[P_TH] == 0.5 and values[WINDOW] == 2.0
    assert rig.probe.get_parameter("diagnoser", "threshold") == 0.5
    assert "applied threshold = 0.5, window = 2.0" in rig.log
    level, _, values = rig.latest_status(lambda s: s[2].get("P_th") == "0.5")
    assert level == "OK" and values["window"] == "2.0"
    assert rig.proc.poll() is None


# --- 1. bad messages ----------------------------------------------------------------------------

def test_bad_messages_to_the_diagnoser_are_rejected_counted_and_change_nothing(tmp_path, domain):
    inputs = diagnoser_inputs(30, seed=1)
    clean = DiagnoserRig(tmp_path, domain, "clean")
    try:
        clean.feed(inputs, 0)
        reference = clean.probe.messages(topics.EVALUATION)
        clean_status = clean.latest_status(lambda s: s[2].get("next_step") == "30")
    finally:
        clean.close()
    assert clean_status[0] == "OK" and not any(k.startswith("rejected") for k in clean_status[2])

    rig = DiagnoserRig(tmp_path, domain_id(*DOMAINS), "disturbed")
    started = time.monotonic()
    try:
        E, Y = topics.ESTIMATE, topics.MEASUREMENT
        est, y = inputs[10]
        bad_names = list(EST_NAMES)
        bad_names[-1] = "fault_weight"
        nan_est = est.copy()
        nan_est[EST_NAMES.index("e0")] = np.nan
        inf_est = est.copy()
        inf_est[0] = np.inf
        # before start-up is complete: nothing has been processed yet
        rig.probe.publish(E, estimate_msg(0, nan_est))
        rig.probe.publish(Y, b"\x00\x01\x00\x00")                          # not a JointState
        rig.probe.publish(E, estimate_msg(0, est, names=bad_names))        # an unknown name
        rig.feed(inputs[:10], 0)
        # mid-run: the diagnoser waits for step 10
        burst = [
            (E, estimate_msg(10, inf_est), "nonfinite"),
            *[(E, estimate_msg(10, nan_est), "nonfinite")] * 4,
            (Y, y_msg(10, -np.inf), "nonfinite"),
            (Y, y_msg(10, np.nan), "nonfinite"),
            (E, serialize_joint_state(10 * DT_NS, EST_NAMES, est[:-1]), "size"),             # one value short
            (E, estimate_msg(10, est[:-1], names=EST_NAMES[:-1]), "names"),                  # a name missing
            (E, serialize_joint_state(10 * DT_NS, [], []), "names"),
            (Y, serialize_joint_state(10 * DT_NS, ["y", "z"], [y, y]), "names"),
            (E, estimate_msg(10, est, stamp_ns=10 * DT_NS + 500), "stamp"),                  # between steps
            (Y, y_msg(10, y, stamp_ns=-DT_NS), "stamp"),                                     # negative
            (E, estimate_msg(3, inputs[3][0] + 1.0), "old"),
            (Y, y_msg(9, 7.0), "old"),
            (E, estimate_msg(10 + 64, est), "future"),
            (E, estimate_msg(10 ** 6, est), "future"),
            (E, estimate_msg(10, est), None),                                                # the real one
            (E, estimate_msg(10, est + 1.0), "duplicate"),                                   # a second copy
        ]
        for topic, data, _ in burst:
            rig.probe.publish(topic, data)
        expected: dict[str, int] = defaultdict(int)
        expected[f"rejected {E}:nonfinite"] += 1
        expected[f"rejected {Y}:decode"] += 1
        expected[f"rejected {E}:names"] += 1
        for topic, _, kind in burst:
            if kind:
                expected[f"rejected {topic}:{kind}"] += 1
        total = sum(expected.values())
        level, message, values = rig.latest_status(
            lambda s: sum(int(v) for k, v in s[2].items() if k.startswith("rejected")) == total, timeout=10)
        assert rig.evaluations()[-1][0] == 9                       # nothing was stepped by the bad input
        rig.probe.publish(Y, y_msg(10, y))                          # step 10 completes with the first estimate
        rig.feed(inputs[11:], 11)
        level, message, values = rig.latest_status(lambda s: s[2].get("next_step") == "30")
        elapsed = time.monotonic() - started
    finally:
        rig.close()
    assert rig.probe.messages(topics.EVALUATION) == reference      # bit-identical outputs
    assert all(np.isfinite(v).all() for _, v in rig.evaluations())
    assert level == "WARN" and message == f"no fault; {total} rejected input message(s)", (level, message)
    assert {k: int(v) for k, v in values.items() if k.startswith("rejected")} == dict(expected)
    # logged once per kind (throttled to one line per kind per 5 s)
    log = rig.log
    for key, count in expected.items():
        topic, kind = key.removeprefix("rejected ").rsplit(":", 1)
        lines = log.count(f"rejected message on {topic} ({kind})")
        assert 1 <= lines <= (1 if elapsed < 5 else 2) and lines <= count, (key, lines, log)


# --- the whole graph in lockstep, started by hand as ftc-launch does --------------------------------

LOOP_READERS = {t.name: t.subscribers for t in topics.GRAPH if t.qos == "loop" and t.subscribers}


class Graph:
    """The recorder and the four nodes as ftc-launch starts them (wait_for_recorder), by hand, with a
    probe that can publish on the loop topics and reads /clock and /diagnostics."""

    def __init__(self, tmp_path: Path, name: str, params: Path | None = None, lockstep: bool = True,
                 record: bool = True):
        self.dir = tmp_path / name
        self.dir.mkdir()
        self.domain = domain_id(*DOMAINS)
        self.env = ros_env(self.domain)
        self.params = params or write_params(self.dir / "params.yaml", duration=1.0)
        self.bag = self.dir / "bag"
        self.procs: dict[str, subprocess.Popen] = {}
        self.lockstep = lockstep
        self.probe = None
        self.clock = 0
        mode = "lockstep" if lockstep else "realtime"
        if record:
            self.procs["recorder"] = start_node(
                "recorder", self.params, self.env, self.dir, "-p", f"output:={self.bag}", "-p", f"graph_mode:={mode}",
                "-p", "end_topics:=[" + ",".join(topics.LOOP_TOPICS + (topics.CLOCK,)) + "]",
                "-p", f"metadata_file:={self.params}")
        try:
            if record:
                assert wait_for_line(self.dir / "recorder.log", f"recording {topics.COMMAND}", 30,
                                     self.procs["recorder"])
            self.probe = Probe(self.domain, lockstep)
            self.probe.watch_diagnostics()
            self.probe.node.create_subscription(
                __import__("rosgraph_msgs.msg", fromlist=["Clock"]).Clock, topics.CLOCK, self._on_clock,
                graph_qos("clock", lockstep), raw=True)
            for topic in LOOP_READERS:
                self.probe.publisher(topic)
        except BaseException:
            self.close()
            raise

    def _on_clock(self, data: bytes) -> None:
        sec, nsec = np.frombuffer(data[4:12], "<i4, <u4")[0]
        self.clock = max(self.clock, (int(sec) * 1_000_000_000 + int(nsec)) // DT_NS)

    def start(self, *roles: str, extra=(), log_suffix: str = "") -> None:
        for role in roles:
            args = ["-p", "wait_for_recorder:=true"] if self.lockstep and "recorder" in self.procs else []
            self.procs[role] = start([NODES[role], "--ros-args", "--params-file", self.params, *args, *extra],
                                     self.env, log=self.dir / f"{role}{log_suffix}.log")

    def wait_matched(self) -> None:
        """Until the probe's publishers reach every running reader of each loop topic (and the recorder)."""
        for topic, readers in LOOP_READERS.items():
            count = sum(role in self.procs for role in readers) + 1
            self.probe.wait(lambda: self.probe.matched(topic, count), 30, f"readers of {topic}",
                            self.procs.values())

    def status(self, role: str):
        got = self.probe.status(role)
        return got[-1] if got else None

    def log(self, role: str) -> str:
        return (self.dir / f"{role}.log").read_text(errors="replace")

    def finish_recording(self) -> None:
        rec = self.procs["recorder"]
        signal_group(rec, signal.SIGINT)
        assert rec.wait(30) == 0, self.log("recorder")

    def close(self) -> None:
        try:
            if self.probe is not None:
                self.probe.close()
        finally:
            stop(*self.procs.values())


def loop_payloads(bag: Path, exclude: set[bytes] = frozenset()) -> dict[str, list]:
    """Every loop, clock and latched message of a bag (not /diagnostics: wall-clock figures)."""
    out: dict[str, list] = defaultdict(list)
    for topic, log_time, data in BagReader(bag).messages():
        if topic != topics.DIAGNOSTICS and data not in exclude:
            out[topic].append((log_time, data))
    return dict(out)


def bad_messages(topic: str, k: int, phase: str) -> list[tuple[bytes, str]]:
    """Crafted bad messages for a loop topic at step k: (bytes, the rejection kind)."""
    names = EST_NAMES if topic == topics.ESTIMATE else {topics.MEASUREMENT: ["y"], topics.COMMAND: ["u"],
                                                        topics.EVALUATION: list(topics.EVALUATION_NAMES)}[topic]
    field = "effort" if topic == topics.COMMAND else "position"

    def msg(step_ns, values, names=names):
        return serialize_joint_state(step_ns, names, values if field == "position" else [],
                                     effort=values if field == "effort" else [])

    good = [0.25] * len(names)
    nan, inf = list(good), list(good)
    nan[-1], inf[0] = np.nan, -np.inf
    wrong = list(names)
    wrong[0] = wrong[0] + "_"
    out = [(msg(k * DT_NS, nan), "nonfinite"), (msg(k * DT_NS, good + [0.25]), "size"),
           (msg(k * DT_NS, good, wrong), "names"), (msg(k * DT_NS + 1, good), "stamp"),
           (b"\x00\x01\x00\x00", "decode"), (msg(10 ** 9 * DT_NS, good), "future")]
    if phase == "running":
        out += [(msg(k * DT_NS, inf), "nonfinite"), (msg(0, [12345.0] * len(names)), "old"),
                (msg(k * DT_NS, good, names[:-1]), "names")]
    return out


def run_lockstep_graph(tmp_path: Path, name: str, disturb: bool):
    """A 1 s lockstep scenario; with `disturb`, bad messages on every loop topic before the plant
    starts and again at step >= 300. Returns (bag, injected payloads, expected counts per node)."""
    g = Graph(tmp_path, name)
    injected: set[bytes] = set()
    expected: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))

    def inject(k: int, phase: str) -> None:
        for topic, readers in LOOP_READERS.items():
            for data, kind in bad_messages(topic, k, phase):
                g.probe.publish(topic, data)
                injected.add(data)
                for role in readers:
                    expected[role][f"rejected {topic}:{kind}"] += 1

    try:
        g.start("observer", "diagnoser", "controller")
        g.wait_matched()
        if disturb:
            inject(0, "start-up")
        g.start("plant_sim")
        if disturb:
            g.probe.wait(lambda: g.clock >= 300, 60, "step 300", [g.procs["plant_sim"]])
            inject(g.clock, "running")
        assert g.procs["plant_sim"].wait(120) == 0, g.log("plant_sim")
        for role in ("observer", "diagnoser", "controller", "plant_sim"):
            total = sum(expected[role].values())
            g.probe.wait(lambda: (s := g.status(role)) is not None and
                         sum(int(v) for key, v in s[2].items() if key.startswith("rejected")) == total,
                         10, f"the {role}'s diagnostics")
        statuses = {role: g.status(role) for role in ("observer", "diagnoser", "controller", "plant_sim")}
        g.finish_recording()
        alive = {role: g.procs[role].poll() is None for role in ("observer", "diagnoser", "controller")}
    finally:
        g.close()
    return g, injected, expected, statuses, alive


def test_bad_messages_on_every_loop_topic_leave_the_lockstep_run_bit_identical(tmp_path):
    clean, _, _, clean_status, _ = run_lockstep_graph(tmp_path, "clean", disturb=False)
    g, injected, expected, statuses, alive = run_lockstep_graph(tmp_path, "disturbed", disturb=True)
    assert all(alive.values()), alive                                      # nobody was knocked over
    reference = loop_payloads(clean.bag)
    disturbed = loop_payloads(g.bag, exclude=injected)
    assert len(reference[topics.COMMAND]) == 1000
    assert disturbed.keys() == reference.keys()
    for topic in reference:
        assert disturbed[topic] == reference[topic], topic                 # bit-identical, every topic
    for topic in topics.LOOP_TOPICS:                                       # nothing non-finite published
        for _, data in disturbed[topic]:
            _, _, _, position, _, effort = deserialize_joint_state(data)
            assert np.isfinite(position).all() and np.isfinite(effort).all()
    for role, (level, message, values) in statuses.items():
        assert clean_status[role][0] == "OK" or role == "plant_sim", clean_status[role]
        assert level == "WARN" and message.endswith(f"{sum(expected[role].values())} rejected input message(s)")
        assert {k: int(v) for k, v in values.items() if k.startswith("rejected")} == expected[role], role
    # the WARN status is in the bag too
    warned = set()
    for _, _, data in BagReader(g.bag).messages([topics.DIAGNOSTICS]):
        for s in deserialize("diagnostic_msgs/msg/DiagnosticArray", data).status:
            if level_of(s) == "WARN" and any(kv.key.startswith("rejected") for kv in s.values):
                warned.add(s.name)
    assert warned == {"observer", "diagnoser", "controller", "plant_sim"}


# --- 5. the launcher: signals, a node that fails to start -------------------------------------------

def launcher(tmp_path: Path, params: Path, out: Path, domain: int, env=None, *extra):
    env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
    return start([console_script("ftc-launch"), "--params", params, "--out", out, "--domain-id", str(domain),
                  "--quiet", "--no-figures", *extra], env, log=tmp_path / f"{out.name}.log")


def recorded_time(out: Path) -> float:
    """The recorder's last progress line ('recorder: t=...') in the run's log, or -1."""
    try:
        lines = (out / "logs" / "ftc" / "recorder.log").read_text().splitlines()
    except OSError:
        return -1.0
    times = [float(line.split("t=", 1)[1].split()[0]) for line in lines if line.startswith("recorder: t=")]
    return times[-1] if times else -1.0


@pytest.mark.parametrize("signals, when", [
    ((signal.SIGINT,), "running"),
    ((signal.SIGTERM,), "running"),
    ((signal.SIGTERM, signal.SIGINT), "running"),      # a second signal while it cleans up
    ((signal.SIGINT,), "starting"),                     # while the processes are being started
], ids=["SIGINT", "SIGTERM", "SIGTERM+SIGINT", "SIGINT-at-start"])
def test_launcher_signal_stops_everything_and_finalizes_the_bag(signals, when, tmp_path, domain):
    params = write_params(tmp_path / "long.yaml", duration=30.0)
    out = tmp_path / f"run_{os.getpid()}_{signals[0]}"
    proc = launcher(tmp_path, params, out, domain)
    try:
        if when == "running":
            deadline = time.monotonic() + 60
            while recorded_time(out) <= 0.0:
                assert time.monotonic() < deadline and proc.poll() is None, "the run did not start"
                time.sleep(0.1)
        else:
            assert wait_for_line(tmp_path / f"{out.name}.log", "run 'ftc'", 30, proc)
            time.sleep(1.2)           # the recorder is up, the nodes are being started
        for sig in signals:
            os.kill(proc.pid, sig)
            time.sleep(0.05)
        assert proc.wait(30) == 130
        output = (tmp_path / f"{out.name}.log").read_text()
        assert "stopped every node; the bags so far are kept" in output, output
        assert processes_mentioning(str(out)) == []                             # no orphans
        reader = BagReader(out / "ftc")
        assert not reader.truncated
        assert reader.metadata["ftc_ros_recorder"]["ended_by"] == "SIGINT"
        if when == "running":
            assert reader.counts[topics.COMMAND] > 0
    finally:
        kill_pids(processes_mentioning(str(out)))
        stop(proc)


def fake_prefix(tmp_path: Path, role: str, script: str) -> Path:
    """An ament prefix, put first on AMENT_PREFIX_PATH, whose `role` executable is `script`."""
    package = f"ftc_{role}"
    prefix = tmp_path / "fake_prefix"
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / package
    marker.parent.mkdir(parents=True)
    marker.write_text("")
    exe = prefix / "lib" / package / f"{role}_node"
    exe.parent.mkdir(parents=True)
    exe.write_text(script)
    exe.chmod(0o755)
    return prefix


def test_launcher_stops_the_rest_when_a_node_fails_to_start(tmp_path, domain):
    # the diagnoser executable refuses its command line (as with a bad -p override): exit 2 at start-up
    prefix = fake_prefix(tmp_path, "diagnoser", f'#!/bin/sh\nexec {NODES["diagnoser"]} "$@" -p bogus_key:=1.0\n')
    env = dict(os.environ, AMENT_PREFIX_PATH=f"{prefix}:{os.environ['AMENT_PREFIX_PATH']}")
    params = write_params(tmp_path / "short.yaml", duration=5.0)
    out = tmp_path / f"failed_{os.getpid()}"
    proc = launcher(tmp_path, params, out, domain, env)
    try:
        assert proc.wait(90) == 4
        output = (tmp_path / f"{out.name}.log").read_text()
        assert "diagnoser exited with code 2" in output and "parameter 'bogus_key': unknown key" in output, output
        assert "ftc-launch: run failed: diagnoser exited with code 2" in output
        assert "Traceback" not in output
        assert processes_mentioning(str(out)) == []
    finally:
        kill_pids(processes_mentioning(str(out)))
        stop(proc)


def test_launcher_second_signal_does_not_leave_a_hung_node_behind(tmp_path, domain):
    # a controller that hangs at start-up and ignores SIGINT and SIGTERM: the launcher must escalate to
    # SIGKILL even when a second Ctrl-C arrives while it waits for the node to stop
    prefix = fake_prefix(tmp_path, "controller", "#!/bin/sh\ntrap '' INT TERM\nwhile :; do sleep 0.2; done\n")
    env = dict(os.environ, AMENT_PREFIX_PATH=f"{prefix}:{os.environ['AMENT_PREFIX_PATH']}")
    params = write_params(tmp_path / "short.yaml", duration=5.0)
    out = tmp_path / f"hung_{os.getpid()}"
    proc = launcher(tmp_path, params, out, domain, env)
    try:
        deadline = time.monotonic() + 30
        while not any("fake_prefix/lib/ftc_controller" in c for _, c in processes_mentioning(str(out))):
            assert time.monotonic() < deadline and proc.poll() is None, "the hung controller did not start"
            time.sleep(0.1)
        time.sleep(1.0)
        os.kill(proc.pid, signal.SIGINT)
        time.sleep(0.5)
        os.kill(proc.pid, signal.SIGINT)             # while the launcher waits for the controller to stop
        assert proc.wait(40) == 130
        assert processes_mentioning(str(out)) == []
        assert BagReader(out / "ftc").metadata["ftc_ros_recorder"]["ended_by"] == "SIGINT"
    finally:
        kill_pids(processes_mentioning(str(out)))
        stop(proc)


# --- 3. divergence -----------------------------------------------------------------------------------

def test_divergence_through_the_launcher_keeps_the_bag_with_the_error(tmp_path, domain):
    path = tmp_path / "paper.yaml"
    path.write_text((CONFIG / "paper.yaml").read_text())
    out = tmp_path / f"paper_{os.getpid()}"
    proc = subprocess.run([console_script("ftc-launch"), "--params", path, "--out", out, "--duration", "2",
                           "--domain-id", str(domain), "--quiet", "--no-figures"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    line = next(l for l in proc.stderr.splitlines() if l.startswith("ftc-launch: run failed"))
    assert "controller exited with code 3" in line and "diverged at t = 0 s (step 0): command u" in line, line
    assert "Traceback" not in proc.stdout + proc.stderr and "nan" not in proc.stdout.lower()
    assert processes_mentioning(str(out)) == []
    reader = BagReader(out / "ftc")                                 # kept, finalized, readable
    assert not reader.truncated and reader.metadata["ftc_ros_recorder"]["ended_by"] == "SIGINT"
    errors = []
    for _, _, data in reader.messages([topics.DIAGNOSTICS]):
        for s in deserialize("diagnostic_msgs/msg/DiagnosticArray", data).status:
            if s.name == "controller" and level_of(s) == "ERROR":
                errors.append(s.message)
    assert errors and errors[-1].startswith("diverged at t = 0 s (step 0): command u = "), errors
    # the controller published no command for the diverged step, and nothing non-finite anywhere
    assert reader.counts.get(topics.COMMAND, 0) == 0
    for topic in topics.LOOP_TOPICS:
        if reader.counts.get(topic):
            _, _, position, _, effort = reader.joint_states(topic)
            assert np.isfinite(position).all() and (effort.size == 0 or np.isfinite(effort).all()), topic


# --- 2. stale inputs (realtime) ----------------------------------------------------------------------
# dt = 5 ms: five Python processes on two cores cannot all serve a 1 kHz loop (bench/ measures that).

REALTIME_ROLES = ("diagnoser", "controller", "observer", "plant_sim")
SILENCED = {   # the node that stops -> {who reports it: (words of its STALE message, of its log line when back)}
    "observer": {"controller": ("estimate stale: publishing safe_command", "estimate stream back"),
                 "diagnoser": (f"stale input: {topics.ESTIMATE}", f"{topics.ESTIMATE} back after")},
    "diagnoser": {"observer": (f"stale input: {topics.EVALUATION}", f"{topics.EVALUATION} back after"),
                  "controller": (f"stale input: {topics.EVALUATION}", f"{topics.EVALUATION} back after")},
    "controller": {"plant_sim": ("command stale: applying safe_command", "command stream back"),
                   "observer": (f"stale input: {topics.COMMAND}", f"{topics.COMMAND} back after")},
    "plant_sim": {"observer": (topics.MEASUREMENT, f"{topics.MEASUREMENT} back after"),
                  "diagnoser": (topics.MEASUREMENT, f"{topics.MEASUREMENT} back after"),
                  "controller": ("estimate stale: publishing safe_command", "estimate stream back")},
}


def realtime_graph(tmp_path: Path, name: str, duration: float = 30.0) -> Graph:
    # timeouts of 0.2 s (not 0.05/0.1): the machine is shared, and a hiccup is not what is tested here
    params = load_parameter_file(CONFIG / "practical.yaml").with_overrides(dt=0.005, lockstep=False,
                                                                            duration=duration)
    params = params.with_overrides(node="plant_sim", command_timeout=0.2)
    # no decision: at dt = 5 ms the practical P_th (calibrated at 1 ms) raises an alarm at arm_time
    params = params.with_overrides(node="diagnoser", arm_time=1000.0)
    for role in ("observer", "diagnoser", "controller"):
        params = params.with_overrides(node=role, input_timeout=0.2)
    path = tmp_path / f"{name}.yaml"
    path.write_text(parameters_text(params))
    g = Graph(tmp_path, name, params=path, lockstep=False, record=False)
    g.probe.dt_ns = 5_000_000
    g.probe.record(topics.COMMAND)
    g.probe.record(topics.ESTIMATE)
    g.start(*REALTIME_ROLES)
    return g


def wait_running(g: Graph, role: str, since_step: int = 0, steps: int = 100) -> None:
    """Until `role`'s output carries on for `steps` more steps after `since_step`."""
    topic = topics.COMMAND if role in ("controller", "plant_sim") else topics.ESTIMATE
    g.probe.wait(lambda: (v := g.probe.vectors(topic)) and v[-1][0] >= since_step + steps, 30,
                 f"{topic} past step {since_step + steps}", [p for r, p in g.procs.items() if r in REALTIME_ROLES])


def status_of(g: Graph, role: str, predicate, timeout: float = 5.0, what: str = ""):
    return g.probe.wait(lambda: (s := g.status(role)) is not None and predicate(s) and s, timeout,
                        what or f"the {role}'s status")


@pytest.mark.realtime
@pytest.mark.parametrize("silent", list(SILENCED))
def test_realtime_input_that_stops_is_reported_stale_and_resumes(silent, tmp_path):
    g = realtime_graph(tmp_path, f"stale_{silent}")
    try:
        wait_running(g, "controller", steps=600)         # past the start-up transient (t = 3 s)
        for role in SILENCED[silent]:
            status_of(g, role, lambda s: s[0] in ("OK", "WARN"), what=f"{role} running")
        seen = {role: len(g.probe.status(role)) for role in SILENCED[silent]}
        commands_before = len(g.probe.messages(topics.COMMAND))
        signal_group(g.procs[silent], signal.SIGSTOP)        # its output stops, the process lives on
        try:
            # 0.5 s: twice the timeouts. Much longer and the plant drifts open-loop far enough for the
            # resumed controller to leave its bound (the guard then stops it, exit 3, as designed)
            time.sleep(0.5)
            commands = g.probe.vectors(topics.COMMAND)[commands_before:]
        finally:
            signal_group(g.procs[silent], signal.SIGCONT)
        if silent == "observer":                             # the controller published its safe command
            assert commands and commands[-1][1][0] == 0.0, commands[-3:]
        if silent == "diagnoser":                            # the loop went on with the last decision
            assert len(commands) > 40 and commands[-1][1][0] != 0.0
        if silent == "plant_sim":       # like an rcl timer, the stopped ticker skips the periods it missed
            skipped = status_of(g, "plant_sim", lambda s: int(s[2]["skipped_periods"]) >= 80, timeout=5,
                                what="the plant counting the 0.5 s it missed as skipped periods")
            assert float(skipped[2]["real_time_factor"]) < 1.0, skipped
        for role, (words, back) in SILENCED[silent].items():
            g.probe.wait(lambda: any(s[0] == "STALE" and words in s[1] for s in g.probe.status(role)[seen[role]:]),
                         5, f"{role} reporting STALE: {words}")
            status_of(g, role, lambda s: s[0] in ("OK", "WARN"), timeout=10, what=f"{role} no longer STALE")
            assert wait_for_line(g.dir / f"{role}.log", back, 5), (role, g.log(role))
        step = g.probe.vectors(topics.COMMAND)[-1][0]
        wait_running(g, "controller", since_step=step, steps=100)
        assert all(p.poll() is None for r, p in g.procs.items() if r in REALTIME_ROLES)
        assert all(np.isfinite(v).all() for _, v in g.probe.vectors(topics.COMMAND))
    finally:
        g.close()
    for role in REALTIME_ROLES:                  # and a clean stop on SIGINT
        assert g.procs[role].returncode == 0, (role, g.log(role))
        assert "Traceback" not in g.log(role) and "FATAL" not in g.log(role), g.log(role)


# --- 5. SIGKILL of a node, and its restart (realtime) --------------------------------------------------

RESTART_LOG = {   # what the restarted node (or, for the plant, the others) log: the state it restarts from
    "observer": None, "diagnoser": None, "controller": None,
    "plant_sim": "the plant restarted; restarting from the initial state",
}


@pytest.mark.realtime
@pytest.mark.parametrize("killed", list(SILENCED))
def test_realtime_sigkill_and_restart_of_a_node(killed, tmp_path):
    g = realtime_graph(tmp_path, f"kill_{killed}")
    try:
        wait_running(g, "controller", steps=600)
        seen = {role: len(g.probe.status(role)) for role in SILENCED[killed]}
        signal_group(g.procs[killed], signal.SIGKILL)
        assert g.procs[killed].wait(5) == -signal.SIGKILL
        for role, (words, _) in SILENCED[killed].items():        # the others report STALE...
            g.probe.wait(lambda: any(s[0] == "STALE" and words in s[1] for s in g.probe.status(role)[seen[role]:]),
                         5, f"{role} reporting STALE: {words}")
        time.sleep(0.3)
        survivors = [r for r in REALTIME_ROLES if r != killed]
        assert all(g.procs[r].poll() is None for r in survivors)    # ...and stay up
        before = len(g.probe.messages(topics.COMMAND))
        g.start(killed, log_suffix="_restarted")
        # the loop resumes: 100 more commands with increasing stamps
        def resumed():
            steps = [k for k, _ in g.probe.vectors(topics.COMMAND)[before:]]
            tail = steps[-100:]
            return len(tail) == 100 and all(b > a for a, b in zip(tail, tail[1:]))
        g.probe.wait(resumed, 30, "the loop to resume", [g.procs[r] for r in REALTIME_ROLES])
        for role, (_, back) in SILENCED[killed].items():
            status_of(g, role, lambda s: s[0] in ("OK", "WARN"), timeout=10, what=f"{role} no longer STALE")
            assert wait_for_line(g.dir / f"{role}.log", back, 5), (role, g.log(role))
        if killed == "plant_sim":            # a new scenario from t = 0: the others start over too
            assert g.probe.vectors(topics.COMMAND)[-1][0] < 600
            for role in survivors:
                assert RESTART_LOG[killed] in g.log(role), (role, g.log(role))
        assert all(np.isfinite(v).all() for _, v in g.probe.vectors(topics.COMMAND))
        assert all(g.procs[r].poll() is None for r in REALTIME_ROLES)
    finally:
        g.close()
    for role in REALTIME_ROLES:
        assert g.procs[role].returncode == 0, (role, g.log(role))


def test_sigkill_of_the_recorder_leaves_a_readable_truncated_bag(tmp_path, domain):
    params = write_params(tmp_path / "long.yaml", duration=30.0)
    out = tmp_path / f"reckill_{os.getpid()}"
    proc = launcher(tmp_path, params, out, domain)
    try:
        deadline = time.monotonic() + 60
        while recorded_time(out) < 1.0:
            assert time.monotonic() < deadline and proc.poll() is None, "the run did not start"
            time.sleep(0.1)
        (recorder,) = [pid for pid, cmd in processes_mentioning(str(out)) if "recorder_node" in cmd]
        os.kill(recorder, signal.SIGKILL)
        assert proc.wait(60) == 4
        output = (tmp_path / f"{out.name}.log").read_text()
        assert "recorder failed (code -9 (SIGKILL))" in output, output
        assert processes_mentioning(str(out)) == []
    finally:
        kill_pids(processes_mentioning(str(out)))
        stop(proc)
    with pytest.warns(UserWarning, match="unfinished MCAP file"):
        reader = BagReader(out / "ftc")
    assert reader.truncated and reader.counts[topics.COMMAND] > 500
    assert "ftc_ros_recorder" not in reader.metadata and "ftc_ros" in reader.metadata
    tune = subprocess.run([console_script("ftc-tune"), str(out / "ftc"), "--out", str(tmp_path / "tune")],
                          capture_output=True, text=True, timeout=120)
    assert "unfinished MCAP file" in tune.stdout + tune.stderr
    assert "unfinished MCAP file" in output


def shared_memory_locked_by(pid: int) -> list[Path]:
    """The Fast DDS participant segments (and their lock files) of a live process, from /proc/locks."""
    inodes = {int(f.split()[5].rsplit(":", 1)[1]) for f in Path("/proc/locks").read_text().splitlines()
              if f.split()[1] == "FLOCK" and f.split()[4] == str(pid)}
    found = []
    for lock, segment in participant_segments():
        try:
            if lock.stat().st_ino in inodes:
                found += [lock, segment]
        except FileNotFoundError:
            continue
    return found


def test_stale_shared_memory_segments_are_removed_and_live_ones_kept(tmp_path):
    for name in ("fastrtps_00000000000000aa", "fastrtps_00000000000000bb", "fastrtps_port7000"):
        (tmp_path / name).write_bytes(b"\0" * 64)
        (tmp_path / f"{name}_el").touch()
    live = os.open(tmp_path / "fastrtps_00000000000000bb_el", os.O_RDWR)
    fcntl.flock(live, fcntl.LOCK_EX)                   # as a running participant holds it
    try:
        assert remove_stale_shared_memory(tmp_path) == 1
    finally:
        os.close(live)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "fastrtps_00000000000000bb", "fastrtps_00000000000000bb_el", "fastrtps_port7000", "fastrtps_port7000_el"]


@pytest.mark.parametrize("role", ["observer", "plant_sim"])
def test_launcher_stops_the_run_when_a_node_is_killed(role, tmp_path, domain):
    params = write_params(tmp_path / "long.yaml", duration=30.0)
    out = tmp_path / f"nodekill_{os.getpid()}"
    proc = launcher(tmp_path, params, out, domain)
    try:
        deadline = time.monotonic() + 60
        while recorded_time(out) < 0.5:
            assert time.monotonic() < deadline and proc.poll() is None, "the run did not start"
            time.sleep(0.1)
        (pid,) = [pid for pid, cmd in processes_mentioning(str(out)) if f"{role}_node" in cmd]
        segments = shared_memory_locked_by(pid)
        assert segments, "the node's shared-memory segment was not found"
        os.kill(pid, signal.SIGKILL)
        assert proc.wait(60) == 4
        output = (tmp_path / f"{out.name}.log").read_text()
        assert f"ftc-launch: run failed: {role} exited with code -9 (SIGKILL)" in output, output
        assert processes_mentioning(str(out)) == []
        assert not any(p.exists() for p in segments), segments      # the launcher removed what it left
    finally:
        kill_pids(processes_mentioning(str(out)))
        stop(proc)
    reader = BagReader(out / "ftc")                 # the recorder was stopped cleanly: finalized
    assert not reader.truncated and reader.counts[topics.COMMAND] > 0


@pytest.mark.realtime
def test_realtime_stamp_from_the_future_is_rejected_and_the_loop_goes_on(tmp_path):
    # before: one valid-looking message stamped far ahead made every genuine message after it "old"
    # (the plant then applied safe_command for good, the observer and controller stopped)
    g = realtime_graph(tmp_path, "future")
    try:
        for topic, readers in LOOP_READERS.items():      # a sample written while matching can be lost
            g.probe.publisher(topic)
            g.probe.wait(lambda: g.probe.matched(topic, len(readers)), 10, f"the probe's {topic} matched")
        wait_running(g, "controller", steps=400)
        k = g.probe.vectors(topics.COMMAND)[-1][0]
        stamp = (k + 10 ** 6) * 5_000_000
        for topic in LOOP_READERS:
            names = {topics.MEASUREMENT: ["y"], topics.COMMAND: ["u"], topics.ESTIMATE: EST_NAMES,
                     topics.EVALUATION: list(topics.EVALUATION_NAMES)}[topic]
            values = [0.25] * len(names)
            g.probe.publish(topic, serialize_joint_state(stamp, names, [] if topic == topics.COMMAND else values,
                                                         effort=values if topic == topics.COMMAND else []))
        wait_running(g, "controller", since_step=k, steps=200)
        for topic, readers in LOOP_READERS.items():
            for role in readers:
                status_of(g, role, lambda s: s[2].get(f"rejected {topic}:future") == "1", timeout=5,
                          what=f"{role} counting the future {topic}")
        assert all(g.procs[r].poll() is None for r in REALTIME_ROLES)
        level, message, values = g.status("plant_sim")
        assert "command stale" not in message
    finally:
        g.close()
