"""What the hardening tests share: a node or the launcher started in a ROS domain of its own (90..101,
localhost only), the diagnoser alone fed by a `Probe` (an rclpy node with its own context, spun in a
thread, that publishes crafted raw CDR messages with the graph's QoS, records what the nodes publish,
reads /diagnostics and calls the parameter services), and the whole lockstep graph started by hand.
Needs the colcon workspace (scripts/setup.sh)."""


from __future__ import annotations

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

from ftc_core.graph import topics
from ftc_core.graph.cdr import serialize_joint_state
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.recording.reader import BagReader
from ftc_core.analysis.runs import parameters_text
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


# --- the whole graph in lockstep, started by hand as ftc-launch does --------------------------------

# the readers in the default graph (the robot adapter reads the command only where it stands in for plant_sim)
LOOP_READERS = {t.name: tuple(r for r in t.subscribers if r != topics.ROBOT_ADAPTER)
                for t in topics.GRAPH if t.qos == "loop" and t.subscribers}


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
        # still up, or ended by themselves once the plant had (end_with_plant), not knocked over
        alive = {role: g.procs[role].poll() is None or (g.procs[role].returncode == 0 and
                                                        "the plant has ended" in g.log(role))
                 for role in ("observer", "diagnoser", "controller")}
    finally:
        g.close()
    return g, injected, expected, statuses, alive



# --- 5. the launcher: signals, a node that fails to start -------------------------------------------

def launcher(tmp_path: Path, params: Path, out: Path, domain: int, env=None, *extra):
    env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
    return start([console_script("ftc-launch"), "--params", params, "--out", out, "--domain-id", str(domain),
                  "--quiet", "--no-figures", *extra], env, log=tmp_path / f"{out.name}.log")


def recorded_time(out: Path) -> float:
    """The recorder's last progress line ('recorder: t=...') in the run's log (its own, or that of the process
    hosting it), or -1."""
    try:
        log = next((out / "logs" / "ftc").glob("*recorder*.log"))
        lines = log.read_text().splitlines()
    except (OSError, StopIteration):
        return -1.0
    times = [float(line.split("t=", 1)[1].split()[0]) for line in lines if line.startswith("recorder: t=")]
    return times[-1] if times else -1.0


def wait_until_recorded(out: Path, seconds: float, proc, timeout: float = 60.0) -> None:
    """Until the run's recorder reports at least `seconds` of simulated time; fails if `proc` (the launcher)
    exits first or `timeout` passes."""
    deadline = time.monotonic() + timeout
    while recorded_time(out) < seconds:
        assert time.monotonic() < deadline and proc.poll() is None, "the run did not start"
        time.sleep(0.1)


