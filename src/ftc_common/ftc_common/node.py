"""What the four loop nodes share: parameters, step stamps, named vectors, rejections, diagnostics,
the divergence stop, and what ftc_common.process.run needs of a hosted node."""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String

from ftc_core.graph import topics
from ftc_core.graph.cdr import JointStateLayout, deserialize_joint_state
from ftc_core.graph.lockstep import LOOKAHEAD
from ftc_core.scheme.parameter_set import load_parameter_file

from . import handover
from .parameters import (
    changed_values,
    declare_node_parameters,
    doubles_from_integers,
    params_files,
    validate_change,
)
from .process import Hosted
from .qos import graph_qos

OK, WARN, ERROR, STALE = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
                          DiagnosticStatus.STALE)
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}
# rmw names a writer so until its node's announcement arrives; one that stays so is a plain DDS writer
UNDISCOVERED_NODE = "_NODE_NAME_UNKNOWN_"
UNDISCOVERED_GRACE_S = 3.0
#: what the plant publishes at every step together with /clock (see LoopNode.superseded)
PLANT_STEP_TOPICS = (topics.MEASUREMENT, topics.PLANT_STATE)
#: How often a loop node asks the graph whether the plant has ended (end_with_plant).
PLANT_CHECK_S = 0.1
#: Realtime: how long a node whose output fell short of the scenario's last step waits once the plant is gone.
END_GRACE_S = 2.0
#: Lockstep: how long a stopping node waits for the recorder to be matched on /diagnostics (see stop).
STOP_MATCH_S = 5.0


class NodeStopped(Exception):
    """How a node ends by itself (divergence, scenario done): the exit code and the reason."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


class Rejected(ValueError):
    """An input message that cannot be used; `kind` counts it (nan, size, names, order, future, ...)."""

    def __init__(self, kind: str, detail: str):
        super().__init__(detail)
        self.kind = kind


@dataclass
class WatchedInput:
    """Realtime: an input that is reported STALE when silent for longer than `timeout` s (wall)."""
    timeout: float
    last_arrival: float | None = None     # time.monotonic()
    last_step: int = -1


class LoopNode(Hosted, Node):
    """Base of the loop nodes. Subclasses set `schema` (their section of the parameter schema)."""

    schema = ""
    runtime_parameters: tuple[str, ...] = ()
    #: realtime: the node's own thread runs the loop (the plant's ticker; composed with every other loop
    #: node, the hand-over runs their steps in it too)
    ticks = False

    def __init__(self, node_name: str, argv: list[str]):
        super().__init__(node_name)
        self.p = declare_node_parameters(self, self.schema, argv)
        self.n = self.p["order"]
        self.dt = self.p["dt"]
        self.dt_ns = int(round(self.dt * 1e9))
        self.steps = int(round(self.p["duration"] / self.dt)) if "duration" in self.p else None
        self.lockstep = self.p["lockstep"]
        # read at every realtime input (a parameter look-up costs more than the rest of current_step)
        self.sim_time = self.get_parameter("use_sim_time").value
        self.loop_qos = graph_qos("loop", self.lockstep)
        self.input_qos = graph_qos("input", self.lockstep)      # what the subscriptions keep
        self.latched_qos = graph_qos("latched", self.lockstep)
        self.stopped: NodeStopped | None = None
        self.started = False                      # start_outputs has run
        self.closing = False                      # the process is ending (signal or stop)
        self.rejections: Counter[str] = Counter()
        self.foreign_writers: dict[str, list[str]] = {}   # loop topic -> the writers besides the expected one
        self.undiscovered_since: dict[str, float] = {}    # loop topic -> when a writer of no known node appeared
        if self.get_parameter("use_sim_time").value:      # /clock is an input too: its writers are checked alike
            self.foreign_writers[topics.CLOCK] = []
        self._last_warning: dict[str, float] = {}
        self.level, self.message = OK, "starting"
        self.wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._watched: dict[str, WatchedInput] = {}   # realtime: the inputs reported STALE when silent
        self._layouts: dict = {}                  # vector publisher -> its topic's JointStateLayout
        self._primary = None                      # the first vector publisher: its messages are counted
        self.outputs = 0
        self._rate_mark = (time.monotonic(), 0)   # (when, outputs) at the last diagnostics
        self.superseded_samples = 0               # realtime: samples passed over for a newer one waiting
        self.stale_inputs: dict[str, float] = {}  # realtime: silent inputs -> since when (monotonic)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                                     graph_qos("diagnostics", self.lockstep))
        self.create_timer(1.0, self.publish_diagnostics, clock=self.wall)
        # `ros2 param set`: integers made doubles, then checked (refused with the schema's reason, or
        # accepted changing nothing), then, once rclpy has stored them, applied
        self.add_pre_set_parameters_callback(lambda changes: doubles_from_integers(self.schema, changes))
        self.add_on_set_parameters_callback(lambda changes: validate_change(self.schema, self.p, changes))
        self.add_post_set_parameters_callback(self._apply_parameters)

    # --- parameters -------------------------------------------------------------------------------
    def _apply_parameters(self, changes) -> None:
        self.sim_time = self.get_parameter("use_sim_time").value
        self.p = changed_values(self.schema, self.p, changes)
        applied = {c.name for c in changes} & set(self.runtime_parameters)
        if applied:
            self.on_parameters_changed(applied)

    def on_parameters_changed(self, names: set[str]) -> None:
        """Apply run-time changes (at the next step). Only names in `runtime_parameters` arrive here."""

    # --- stamps and named vectors (serialized directly: no Python message objects on the hot path) ------
    def vector_publisher(self, topic: str, names, field: str = "position"):
        """A publisher of named vectors (sensor_msgs/JointState) on a loop topic, its values in `field`;
        publish_vector sends on it."""
        publisher = self.create_publisher(JointState, topic, self.loop_qos)
        self._layouts[publisher] = JointStateLayout(names, field)
        if self._primary is None:
            self._primary = publisher           # one message per step: the loop rate is counted on it
        return publisher

    def publish_vector(self, publisher, k: int, values) -> None:
        """Publish one value per name (see vector_publisher) stamped t_k, encoded into the topic's template."""
        publisher.publish(self._layouts[publisher].encode(k * self.dt_ns, values))
        self._published(publisher, k)

    def vector_values(self, publisher):
        """The values of `publisher`'s next message, to be written in place (by a compiled step) and sent
        with publish_values: one thread at a time."""
        return self._layouts[publisher].values

    def publish_values(self, publisher, k: int) -> None:
        """Publish what vector_values holds, stamped t_k."""
        publisher.publish(self._layouts[publisher].stamped(k * self.dt_ns))
        self._published(publisher, k)

    def _published(self, publisher, k: int) -> None:
        self.output_step = k
        if publisher is self._primary:
            self.outputs += 1
            if self.steps is not None and k == self.steps - 1:
                # the node's figures at the scenario's last step, in the bag however short the run's wall
                # time (the timer's reports come once a second)
                self.publish_diagnostics()

    def subscribe_vector(self, topic: str, names, on_vector, field: str = "position"):
        """Subscribe to a named vector; `on_vector(k, values)` gets only checked input (names, length,
        finite, stamp on the step grid), the values a sequence of floats (a tuple, or an array for a message
        not in the topic's usual layout); anything else is rejected and counted. `on_vector` may raise
        Rejected too (old, duplicate, future steps)."""
        names = list(names)
        layout = JointStateLayout(names, field)
        self.foreign_writers.setdefault(topic, [])
        dt_ns, watched = self.dt_ns, self._watched
        subscription = []                           # set below: the callback needs its own subscription
        every_step = topic in PLANT_STEP_TOPICS
        newest = -1                                 # the last step handed to on_vector

        decode = layout.decode

        def callback(data: bytes) -> None:
            nonlocal newest
            try:
                usual = decode(data)               # the usual message: one comparison with the topic's template
                stamp_ns, values = usual if usual is not None else self._decode_vector(data, names, field)
                # a finite sum: every value is finite (NaN and inf propagate; an overflow is checked one by one)
                if not math.isfinite(sum(values)) and not all(map(math.isfinite, values)):
                    raise Rejected("nonfinite", f"non-finite value in {field}")
                k, rest = divmod(stamp_ns, dt_ns)
                if rest or stamp_ns < 0:
                    raise Rejected("stamp", f"stamp {stamp_ns} ns is not a non-negative multiple of dt = {dt_ns} ns")
                if not self.lockstep:
                    now = self.current_step()
                    self.check_not_future(k, now)
                    if self.superseded(subscription[0], every_step, k, now, newest):
                        self.superseded_samples += 1
                        return
                on_vector(k, values)
                newest = k
                if topic in watched:
                    self._arrived(topic, k)
            except Rejected as exc:
                self.reject(topic, exc)

        subscription.append(self.create_subscription(JointState, topic, callback, self.input_qos, raw=True))
        return subscription[0]

    def superseded(self, subscription, every_step: bool, k: int, now: int | None, newest: int) -> bool:
        """Realtime: a newer sample of the same input is already waiting, so this one is passed over and
        the node bridges to the newer one (a loop that fell behind catches up at once, and the command's
        age stays bounded instead of growing with a backlog worked through in order). Known for a sample
        handed over in the process (the bus holds the newer one) and for the plant's per-step outputs:
        the plant publishes /clock first, so one stamped behind the clock has a newer one behind it, however
        far behind (a backlog as deep as the input's history). Only for steps past `newest`, the last one
        used: an older one goes on to be refused (old) or taken for a restarted plant."""
        bus = handover.BUS
        if bus is not None and bus.pending(subscription):
            return True
        return every_step and now is not None and newest < k < now

    @staticmethod
    def _decode_vector(data: bytes, names: list[str], field: str) -> tuple[int, np.ndarray]:
        """(stamp_ns, values in `field`) of a JointState that is not in its topic's usual layout, decoded in
        full; Rejected when it is not a JointState, names other entries or has too few or many values."""
        try:
            stamp_ns, _, got, position, _, effort = deserialize_joint_state(data)
        except Exception as exc:
            raise Rejected("decode", f"not a JointState: {exc}") from None
        if got != names:
            i = next((i for i, (a, b) in enumerate(zip(got, names)) if a != b), min(len(got), len(names)))
            raise Rejected("names", f"expected {len(names)} names, got {len(got)}; entry {i} is "
                                    f"{got[i] if i < len(got) else None!r}, expected "
                                    f"{names[i] if i < len(names) else None!r}")
        values = position if field == "position" else effort
        if values.shape != (len(names),):
            raise Rejected("size", f"expected {len(names)} values in {field}, got {values.size}")
        return stamp_ns, values

    def reject(self, topic: str, exc: Rejected) -> None:
        """Count a rejected message and warn (once per kind per 5 s); the node's state is untouched."""
        key = f"{topic}:{exc.kind}"
        self.rejections[key] += 1
        now = time.monotonic()
        if now - self._last_warning.get(key, -math.inf) > 5.0:
            self._last_warning[key] = now
            self.get_logger().warning(f"rejected message on {topic} ({exc.kind}): {exc} "
                                      f"[{self.rejections[key]} so far]")

    def check_writers(self) -> None:
        """Find, from the graph, the writers of each subscribed loop topic other than its one expected
        writer (topics.expected_writer): another node, or a second node of the expected name (another
        graph's). Each is a WARN on /diagnostics, whether it has sent anything or not."""
        for topic in self.foreign_writers:
            expected = topics.expected_writer(topic, self.p["loop_nodes"])
            infos = self.get_publishers_info_by_topic(topic)
            writers = sorted(f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                             for info in infos if info.node_name != UNDISCOVERED_NODE)
            writers += self._undiscovered_writers(topic, sum(info.node_name == UNDISCOVERED_NODE for info in infos))
            if f"/{expected}" in writers:
                writers.remove(f"/{expected}")
            if writers != self.foreign_writers[topic]:
                if writers:
                    self.get_logger().warning(f"{topic}: written by {', '.join(writers)} besides /{expected}, "
                                              f"its only expected writer")
                self.foreign_writers[topic] = writers

    def _undiscovered_writers(self, topic: str, count: int) -> list[str]:
        """Writers of no known node: named once they stay so past UNDISCOVERED_GRACE_S (a plain DDS writer),
        not while their node's announcement is merely on its way (start-up)."""
        if not count:
            self.undiscovered_since.pop(topic, None)
            return []
        since = self.undiscovered_since.setdefault(topic, time.monotonic())
        return [f"{count} writer(s) of no ROS node"] if time.monotonic() - since > UNDISCOVERED_GRACE_S else []

    # --- realtime: stamps from the future, inputs that stop ---------------------------------------------
    def current_step(self) -> int | None:
        """The step the loop is at, from /clock (use_sim_time); None when unknown (no /clock yet)."""
        if not self.sim_time:
            return None
        now = self.get_clock().now().nanoseconds
        return now // self.dt_ns if now > 0 else None

    def check_not_future(self, k: int, now: int | None) -> None:
        """Realtime: a stamp more than LOOKAHEAD steps past the loop's clock (step `now`) is refused (once
        accepted it would make every genuine message after it look old)."""
        if now is not None and k > now + LOOKAHEAD:
            raise Rejected("future", f"step {k} while the clock is at step {now}")

    def scenario_over(self, k: int) -> bool:
        """Step k is the scenario's last (`duration` / dt - 1): the streams end there."""
        return self.steps is not None and k >= self.steps - 1

    def refuse_unless_plant_restarted(self, k: int, last: int, what: str) -> None:
        """Realtime: `what` arrived for step k <= `last`, the last one used. Either the plant restarted, and
        the node goes back to its initial state (`restart`), or the input is old and refused."""
        if not self.clock_went_back(k, last):
            raise Rejected("old", f"{what} for step {k} after step {last}")
        self.restart(k)

    def restart(self, k: int) -> None:
        """Hook: back to the initial state, the plant having restarted at step k."""

    def clock_went_back(self, k: int, last: int) -> bool:
        """Realtime: an input for step k <= `last` while /clock itself is far behind `last`: the plant was
        restarted (its scenario begins again at t = 0). The node then restarts from its initial state."""
        now = self.current_step()
        restarted = now is not None and k <= now + LOOKAHEAD < last
        if restarted:
            self.get_logger().warning(f"/clock went back from step {last} to step {now}: the plant restarted; "
                                      f"restarting from the initial state")
        return restarted

    def watch_input(self, topic: str, timeout: float) -> None:
        """Realtime: report STALE while `topic` (a subscribe_vector input) is silent for > timeout s of
        wall time, once it has arrived at least once; log when it stops and when it is back. Silence
        after the scenario's last step is its end, not a stale input."""
        if self.lockstep:
            return
        if not self._watched:
            self.create_timer(timeout / 4, self._check_inputs, clock=self.wall)
        self._watched[topic] = WatchedInput(timeout)

    def _arrived(self, topic: str, k: int) -> None:
        now = time.monotonic()
        watched = self._watched[topic]
        watched.last_arrival, watched.last_step = now, k
        since = self.stale_inputs.pop(topic, None)
        if since is not None:
            self.get_logger().info(f"{topic} back after {now - since + watched.timeout:.3f} s without it: resuming")
            self.publish_diagnostics()

    def _check_inputs(self) -> None:
        now = time.monotonic()
        changed = False
        for topic, watched in self._watched.items():
            last, timeout = watched.last_arrival, watched.timeout
            if self.scenario_over(watched.last_step):
                continue
            if last is not None and topic not in self.stale_inputs and now - last > timeout:
                self.stale_inputs[topic] = last + timeout
                self.get_logger().warning(f"{topic} stale: nothing for {now - last:.3f} s (timeout {timeout:g} s)")
                changed = True
        if changed:
            self.publish_diagnostics()

    # --- start-up ----------------------------------------------------------------------------------
    def start_outputs(self, publisher, topic: str, k: int) -> None:
        """Before the node's first output (once), for step k: wait until `publisher` is matched with every
        reader of `topic` (lockstep, see wait_for_subscribers), then `on_start` publishes the latched
        initial values. Sent once the loop runs: by then every endpoint is matched."""
        if self.started:
            return
        self.started = True
        if not self.lockstep:
            self.get_logger().info(f"joined the running loop at step {k}: first {topic} output")
        self.wait_for_subscribers(publisher, topic)
        self.on_start()

    def on_start(self) -> None:
        """Hook: the first outputs (the latched mode, law or flag), once the readers are matched."""

    def expected_readers(self, topic: str) -> int:
        """How many subscriptions `topic` has once the graph is up: the loop nodes of `loop_nodes` that
        read it, and the recorder and the snapshot node when they are expected."""
        readers = [name for name in topics.topic(topic).subscribers if name in self.p["loop_nodes"]]
        return len(readers) + self.expected_recorders()

    def expected_recorders(self) -> int:
        """The recorder and the snapshot node, as far as the node is told to expect them: they read every topic."""
        return self.p.get("wait_for_recorder", False) + self.p.get("wait_for_snapshot", False)

    def readers_missing(self, publisher, topic: str) -> int:
        """How many expected readers `publisher` is not yet matched with. A count, not names: the loop's
        roles may be played by nodes of other names (a test probe, a renamed node), hence every reader
        that is there must be expected (a snapshot node: wait_for_snapshot)."""
        return max(self.expected_readers(topic) - publisher.get_subscription_count(), 0)

    def wait_for_subscribers(self, publisher, topic: str, timeout: float = 30.0) -> None:
        """Lockstep: block until `publisher` is matched with every node that reads `topic` (and the
        recorder, when one is expected). A sample written while a reader is still being matched can
        be lost even with transient_local (seen here with Fast DDS), so each node holds its first
        output until then; the DDS matching runs in its own threads, so waiting here is safe."""
        if self.lockstep and not self.wait_until(lambda: not self.readers_missing(publisher, topic), timeout) \
                and not self.closing:
            self.get_logger().warning(f"{topic}: {self.readers_missing(publisher, topic)} of "
                                      f"{self.expected_readers(topic)} subscribers not matched after {timeout:g} s; "
                                      f"starting anyway")

    def wait_until(self, done, timeout: float) -> bool:
        """Poll `done()` until it holds (True), the node is closing or `timeout` s have passed (False)."""
        deadline = time.monotonic() + timeout
        while not done():
            if self.closing or time.monotonic() > deadline:
                return False
            time.sleep(0.005)
        return True

    # --- health -------------------------------------------------------------------------------------
    def diagnostic_values(self) -> dict[str, object]:
        return {}

    def publish_diagnostics(self) -> None:
        self.check_writers()
        level, message = self.level, self.message
        if self.rejections and level == OK:
            level, message = WARN, f"{message}; {sum(self.rejections.values())} rejected input message(s)"
        foreign = {topic: writers for topic, writers in self.foreign_writers.items() if writers}
        if foreign and level == OK:
            level = WARN
        if foreign and level in (OK, WARN):
            message = f"{message}; foreign writer on {', '.join(sorted(foreign))}"
        if self.stale_inputs and level in (OK, WARN):
            level, message = STALE, f"{message}; stale input: {', '.join(sorted(self.stale_inputs))}"
        values = {"mode": "lockstep" if self.lockstep else "realtime", **self.diagnostic_values()}
        now = time.monotonic()
        then, outputs = self._rate_mark
        self._rate_mark = (now, self.outputs)
        values["loop_rate_hz"] = f"{(self.outputs - outputs) / max(now - then, 1e-9):.1f}"
        if not self.lockstep:
            values["superseded_samples"] = self.superseded_samples
        values.update({f"rejected {key}": count for key, count in sorted(self.rejections.items())})
        values.update({f"foreign writers {topic}": " ".join(writers) for topic, writers in sorted(foreign.items())})
        values.update({f"stale {topic}": f"{now - since:.3f}" for topic, since in sorted(self.stale_inputs.items())})
        status = DiagnosticStatus(level=level, name=self.get_fully_qualified_name().lstrip("/"),
                                  message=message, hardware_id="ftc_ros")
        status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_pub.publish(array)

    def stop(self, code: int, message: str, level=ERROR) -> None:
        """End the node after this callback: log, publish the final diagnostics, and let the process exit.

        (The events executor swallows exceptions raised in callbacks, so the request is recorded.)"""
        if self.stopped is not None:
            return
        self.level, self.message = level, message
        (self.get_logger().error if level == ERROR else self.get_logger().info)(message)
        self.wait_for_diagnostics_readers()
        self.publish_diagnostics()
        self.wait_for_diagnostics_acknowledged()
        self.stopped = NodeStopped(code, message)

    def wait_for_diagnostics_readers(self, timeout: float = STOP_MATCH_S) -> None:
        """Lockstep: a node that stops before its first output (diverged at step 0) may not yet be matched
        with the recorder on /diagnostics, and its last word would be lost for the bag: wait (bounded)
        until the expected recorder and snapshot node read it."""
        expected = self.expected_recorders()
        if self.lockstep:
            self.wait_until(lambda: self.diagnostics_pub.get_subscription_count() >= expected, timeout)

    def wait_for_diagnostics_acknowledged(self, timeout: float = STOP_MATCH_S) -> None:
        """Until every matched reader has acknowledged the final diagnostics (bounded). A reader the writer
        has matched may not yet have matched the writer: it drops the sample, which is sent again only
        once it asks, and the process exits LINGER_S after this callback, its writer with it (a diverged
        node's ERROR status was missing from the bag under load)."""
        if not self.diagnostics_pub.wait_for_all_acked(Duration(seconds=timeout)):
            self.get_logger().warning(f"{topics.DIAGNOSTICS}: the final status not acknowledged by every reader "
                                      f"after {timeout:g} s")

    # --- the process (ftc_common.process.run) ----------------------------------------------------------
    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls.error_prefix = f"{cls.__name__}: error: "

    @classmethod
    def check_command_line(cls, argv: list[str]) -> None:
        """The parameter files, with the offline validator: rcl parses them in rclpy.init and answers a
        YAML error or a key without a value with a traceback instead of a line naming the key."""
        for path in params_files(argv):
            load_parameter_file(path)

    def exit_code(self) -> int | None:
        return None if self.stopped is None else self.stopped.code

    # --- the end of the scenario (issue 23 item 9) ------------------------------------------------------
    _plant_checked = 0.0
    _clock_gone_since: float | None = None
    output_step = -1                              # the step of the node's latest output (publish_vector)

    def on_spin(self) -> None:
        """End cleanly once the plant has ended, unless `end_with_plant` is false (a robot has no end)."""
        now = time.monotonic()
        if self.stopped is not None or not self.p.get("end_with_plant") or now - self._plant_checked < PLANT_CHECK_S:
            return
        self._plant_checked = now
        if self.plant_has_ended():
            self.stop(0, f"the plant has ended (its scenario's last step, t = {(self.steps - 1) * self.dt:g} s, "
                         f"and no /clock publisher left): done", level=OK)

    def plant_has_ended(self) -> bool:
        """The scenario's last step has come on /clock and /clock has no publisher left (the plant, or the
        player, finished its scenario and its process is gone), and the node has given its own output of
        that step: inputs still queued are worked off first. Realtime, where an input may be lost, an
        output short of it is waited for END_GRACE_S."""
        k = self.current_step()
        if k is None or not self.scenario_over(k) or self.count_publishers(topics.CLOCK):
            self._clock_gone_since = None
            return False
        now = time.monotonic()
        if self._clock_gone_since is None:
            self._clock_gone_since = now
        return self.scenario_over(self.output_step) or (not self.lockstep and now - self._clock_gone_since > END_GRACE_S)

    def on_process_end(self) -> None:
        """The node's figures once more when its process ends (a run shorter than the diagnostics timer's
        period would otherwise end without any)."""
        self.publish_diagnostics()

    def finish(self, signal_name: str | None) -> None:
        self.close()

    def close(self) -> None:
        """Stop any thread of its own before the node is destroyed."""
        self.closing = True

    def latched_bool(self, topic: str):
        return self.create_publisher(Bool, topic, self.latched_qos)

    def latched_string(self, topic: str):
        return self.create_publisher(String, topic, self.latched_qos)
