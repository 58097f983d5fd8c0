"""Fault snapshot node (``snapshot``): for long online runs where recording everything is too much.

Subscribes to every topic of the ftc_ros graph (raw, with the graph's QoS for `graph_mode`), keeps the
last `before` simulated seconds in a ring of at most `max_bytes` (ftc_core.recording.snapshots) and,
when the fault flag rises (the `fault` entry of /ftc/diagnoser/evaluation, the decision the observer
and the controller act on; /ftc/fault_detected follows it), writes the messages of
[t_d - before, t_d + after] to `output_dir/snapshot_t<t_d>s.mcap` with the parameter file in its
`ftc_ros` metadata record, like the recorder's bags: ftc-tune, ftc-replay and load_run read it as any bag.
A window still open at SIGINT/SIGTERM is written as far as it got.

Stdout: ``snapshot: wrote <path> (<n> messages, t_d=<s>)`` once per snapshot.
Parameters: ftc_core.parameters.tools.SNAPSHOT (docs/parameters.md). Exit codes: 0 on SIGINT/SIGTERM,
2 on a bad parameter.
"""

from __future__ import annotations

import sys
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ftc_common import process
from ftc_common.process import Hosted
from ftc_common.qos import graph_qos
from ftc_core.graph import topics as graph
from ftc_core.graph.cdr import deserialize_joint_state
from ftc_core.parameters.tools import SNAPSHOT
from ftc_core.recording.snapshots import SnapshotRing, write_snapshot

from .tools import ParameterProblem, declare_tool_parameters, header_stamp_ns, message_class, run_metadata

NODE_NAME = "snapshot"
DIAGNOSTICS_PERIOD = 1.0   # s wall
CHECK_PERIOD = 0.05        # s wall: how often a complete window is written
_FAULT = graph.EVALUATION_NAMES.index("fault")
_LATCHED = tuple(t.name for t in graph.GRAPH if t.qos == "latched")


class SnapshotNode(Hosted, Node):
    error_prefix = "snapshot: bad parameter "

    def __init__(self, argv: list[str] | None = None):
        super().__init__(NODE_NAME)
        p = declare_tool_parameters(self, SNAPSHOT)
        if not p["output_dir"]:
            raise ParameterProblem("output_dir: required (the directory the snapshots go to)")
        self._dir = Path(p["output_dir"])
        self._metadata = self._bag_metadata(p, argv if argv is not None else sys.argv)
        self._ring = SnapshotRing(p["before"], p["after"], p["max_bytes"], _LATCHED, graph.LOOP_TOPICS)
        lockstep = p["graph_mode"] == "lockstep"
        self._topics = {t.name: (t.type, [graph.qos_for(t.qos, lockstep)]) for t in graph.GRAPH
                        if t.name != graph.RECORDER_PROGRESS}
        self._now = 0              # sim time [ns]: the newest /clock (for the unstamped topics)
        self._fault = False
        self.written: list[Path] = []
        self._subs = [self._subscribe(name, type_name, graph_qos(graph.topic(name).qos, lockstep))
                      for name, (type_name, _) in self._topics.items()]
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_pub = self.create_publisher(DiagnosticArray, graph.DIAGNOSTICS, graph_qos("diagnostics", True))
        self.create_timer(CHECK_PERIOD, self._write_if_complete, clock=steady)
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics, clock=steady)

    def _bag_metadata(self, p, argv: list[str]) -> dict[str, dict[str, str]]:
        meta = run_metadata(self, p["metadata_file"], argv)
        return {"ftc_ros": meta, "ftc_ros_snapshot": {"before": str(p["before"]), "after": str(p["after"]),
                                                      "max_bytes": str(p["max_bytes"])}}

    def _subscribe(self, topic: str, type_name: str, qos):
        msg_class = message_class(type_name)
        first_field = next(iter(msg_class.get_fields_and_field_types().values()), "")
        stamped = first_field in ("std_msgs/Header", "builtin_interfaces/Time")
        is_clock, is_evaluation = topic == graph.CLOCK, topic == graph.EVALUATION
        ring = self._ring

        def on_message(data: bytes) -> None:
            stamp = header_stamp_ns(data) if stamped else None
            t = self._now if stamp is None else stamp
            if is_clock:
                self._now = t
            ring.add(topic, data, t)
            if is_evaluation:
                self._watch_flag(data)

        return self.create_subscription(msg_class, topic, on_message, qos, raw=True)

    def _watch_flag(self, data: bytes) -> None:
        try:
            stamp, _, names, position, _, _ = deserialize_joint_state(data)
            fault = len(position) > _FAULT and names[_FAULT] == "fault" and position[_FAULT] > 0.5
        except (ValueError, IndexError, UnicodeDecodeError):    # a malformed message says nothing
            return
        if fault and not self._fault and self._ring.detect(stamp):
            self.get_logger().info(f"fault flag rose at t = {stamp / 1e9:.6f} s: snapshot window "
                                   f"[{self._ring.window.start_ns / 1e9:.3f}, {self._ring.window.end_ns / 1e9:.3f}] s")
        self._fault = fault

    def _write_if_complete(self, force: bool = False) -> None:
        if self._ring.window is None or not (force or self._ring.complete()):
            return
        whole, evicted = self._ring.complete(), self._ring.evicted_early
        window, messages = self._ring.take()
        path = write_snapshot(self._dir, window, messages, self._topics, self._metadata, evicted=evicted,
                              window_complete=whole)
        self.written.append(path)
        print(f"snapshot: wrote {path} ({len(messages)} messages, t_d={window.detection_ns / 1e9:.6f})", flush=True)

    def _publish_diagnostics(self) -> None:
        ring = self._ring
        values = {"ring_bytes": ring.bytes, "max_bytes": ring.max_bytes, "window_open": ring.window is not None,
                  "evicted_early": ring.evicted_early, "restarts": ring.restarts, "snapshots": len(self.written),
                  "last_snapshot": self.written[-1].name if self.written else ""}
        level = DiagnosticStatus.WARN if ring.evicted_early else DiagnosticStatus.OK
        message = f"{len(self.written)} snapshot(s)" + ("; ring full: window start lost" if ring.evicted_early else "")
        status = DiagnosticStatus(level=level, name=NODE_NAME, message=message, hardware_id="ftc_ros",
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self._now, 1_000_000_000)
        self._diag_pub.publish(msg)

    def finish(self, signal_name: str | None) -> None:
        self._write_if_complete(force=True)


def main(args: list[str] | None = None) -> int:
    return process.run([SnapshotNode], args)


if __name__ == "__main__":
    sys.exit(main())
