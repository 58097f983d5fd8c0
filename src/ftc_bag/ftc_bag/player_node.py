"""MCAP player node (``player``): ``ros2 bag play``-like, for running live nodes on a recording.

Publishes the recorded CDR bytes of the chosen topics (by default the measurement and the command,
which is what a live observer and diagnoser need), each with the QoS its publisher offered in the
recording (a latched topic replays latched; with ``offer`` a mode, the loop topics with that mode's
QoS instead, which its live nodes match whatever mode the recording was made in), and ``/clock`` at
every recorded step, so that nodes with ``use_sim_time`` run on the recording's time. The schedule is
:mod:`ftc_core.recording.playback`.

Pacing:
- ``follow`` empty: at ``rate`` times the recorded speed on the wall clock (realtime nodes).
- ``follow`` a topic (e.g. ``/ftc/diagnoser/evaluation``): as fast as the live nodes follow, never more
  than ``lead`` steps ahead of the newest stamp on that topic (lockstep nodes; their inputs must not
  run further ahead than they accept). The loop nodes, re-tuned with ``ros2 param set`` during the
  playback, then give exactly the outputs an offline rerun would.

Start: once every played topic has a matched subscriber (and the followed topic a publisher), after
``delay`` seconds; or after ``wait_timeout`` seconds anyway, with a warning. End: after the last step
(follow: once the followed topic has reached it). Exit codes: 0 played to the end or stopped by
SIGINT/SIGTERM, 2 bad parameter or unplayable bag (one line naming it), 4 the followed topic stalled
for ``wait_timeout`` seconds, or (``fail_on_incompatible_qos``) a subscriber's QoS cannot match the
offer. An incomplete recording (:attr:`BagReader.completeness`) is played as far as it goes, with a warning naming it; in follow mode only up to its first damaged chunk, since lockstep
nodes would wait for the lost steps for ever.

Stdout: ``player: t=<sim s> steps=<i>/<n>`` every ~2 s of wall time and ``player: played <n> steps
(<m> messages) in <s> s`` at the end.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import UInt64

from ftc_common import process
from ftc_common.process import Hosted
from ftc_common.qos import graph_qos, to_rclpy
from ftc_core.graph import topics as graph
from ftc_core.graph.cdr import serialize_clock
from ftc_core.graph.exit_codes import EXIT_RUN_FAILED
from ftc_core.graph.lockstep import RECORDER_LAG
from ftc_core.graph.qos import QosProfile as BagQos
from ftc_core.parameters.tools import PLAYER
from ftc_core.recording.playback import Playback, PlaybackError

from .tools import (
    ParameterProblem,
    check_topic_names,
    declare_tool_parameters,
    header_stamp_ns,
    message_class,
)

NODE_NAME = "player"
PROGRESS_PERIOD = 2.0     # s wall
LINGER = 0.5              # s wall after the last step: let reliable samples reach slow readers
NAME_WAIT = 5.0           # s wall an unmatched subscriber's node name is waited for before it is reported


class Player(Hosted, Node):
    error_prefix = "player: error: "

    def __init__(self, argv: list[str] | None = None):
        super().__init__(NODE_NAME)
        self.p = self._read_parameters()
        try:
            # lockstep nodes cannot step over missing steps: played up to the first damaged chunk
            self.playback = Playback.from_bag(self.p["bag"], self.p["topics"], until_gap=bool(self.p["follow"]))
        except (PlaybackError, OSError, ValueError) as e:
            raise ParameterProblem(f"bag: {e}") from None
        pb = self.playback
        if pb.incomplete:
            self.get_logger().warning(pb.describe())
        self.outputs = {}
        self.unmatched: dict[str, tuple[str, float]] = {}   # topic -> (policy, since when) not yet said
        for topic in self.p["topics"]:
            events = PublisherEventCallbacks(incompatible_qos=lambda info, topic=topic: self._incompatible(topic, info))
            self.outputs[topic] = self.create_publisher(
                message_class(pb.types[topic]), topic, self._qos(topic), event_callbacks=events)
        follow = bool(self.p["follow"])
        # /clock as deep as the loop topics (reliable, 1000), so that a recorder never loses a step of it
        self.clock_pub = (self.create_publisher(ClockMsg, graph.CLOCK, graph_qos("clock", True))
                          if self.p["clock"] else None)
        self.followed_ns: int | None = None
        self.recorded: int | None = None     # wait_for_recorder: steps the recorder has (None: not yet heard)
        self.last_progress = time.monotonic()
        if follow:
            self.create_subscription(message_class(self._follow_type()), self.p["follow"], self._on_followed,
                                     QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE), raw=True)
            if self.p["wait_for_recorder"]:
                self.create_subscription(UInt64, graph.RECORDER_PROGRESS, self._on_recorded, graph_qos("clock", True))
        self.sent = 0                    # steps published
        self.messages = 0
        self.state = "waiting"           # waiting -> playing -> done
        self.result: int | None = None   # the exit code once done or stalled
        self.started_wall = None
        self.waiting_since = time.monotonic()
        self.matched_at = None
        self.waiting_logged = 0.0
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, graph.DIAGNOSTICS,
                                                     graph_qos("diagnostics", True))
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.start_timer = self.create_timer(0.02, self._start_when_matched, clock=wall)
        self.create_timer(1.0, self._publish_diagnostics, clock=wall)
        self.create_timer(PROGRESS_PERIOD, self._progress, clock=wall)
        pace = f"following {self.p['follow']}, {self.p['lead']} steps ahead" if follow else f"rate {self.p['rate']:g}"
        self.get_logger().info(f"playing {len(pb)} steps of {', '.join(self.p['topics'])} from {self.p['bag']} "
                               f"({pace}{', with /clock' if self.clock_pub else ''})")

    # -- parameters and QoS

    def _read_parameters(self) -> dict[str, Any]:
        values = declare_tool_parameters(self, PLAYER)       # types and bounds checked there
        if not values["bag"]:
            raise ParameterProblem("bag: required (a bag directory or a .mcap file)")
        if not values["topics"]:
            raise ParameterProblem("topics: empty (name the topics to play)")
        check_topic_names(values, "topics", "follow")
        return values

    def _qos(self, topic: str) -> QoSProfile:
        """The QoS the recording's publisher offered (the first, if several; rosbag2's default when
        the bag says nothing), or with `offer` a mode, the graph's loop QoS of that mode: a realtime
        recording's loop topics are volatile, which lockstep nodes (transient_local) cannot match."""
        if self.p["offer"] != "recorded" and topic in graph.LOOP_TOPICS:
            return graph_qos("loop", self.p["offer"] == "lockstep")
        offered = self.playback.qos[topic]
        return to_rclpy(offered[0] if offered else BagQos())

    def _follow_type(self) -> str:
        try:
            return graph.topic(self.p["follow"]).type
        except StopIteration:
            raise ParameterProblem(f"follow: {self.p['follow']} is not a topic of the ftc_ros graph") from None

    def _incompatible(self, topic: str, info) -> None:
        # said once the graph knows the subscriber's node name (discovery of names lags the event)
        self.unmatched.setdefault(topic, (info.last_policy_kind.name, time.monotonic()))

    def _report_unmatched(self) -> None:
        for topic, (policy, since) in list(self.unmatched.items()):
            names = self._unmatched_subscribers(topic)
            if names or time.monotonic() - since > NAME_WAIT:
                del self.unmatched[topic]
                self._say_unmatched(topic, policy, ", ".join(names) or "a subscriber")

    def _say_unmatched(self, topic: str, policy: str, who: str) -> None:
        line = (f"{topic}: the QoS of {who} is incompatible with the offer ({policy}, offered "
                f"{self.outputs[topic].qos_profile.durability.name.lower()}/"
                f"{self.outputs[topic].qos_profile.reliability.name.lower()}); it receives nothing (e.g. a lockstep "
                f"node, transient_local, on a realtime recording, volatile: give offer:=lockstep, or run the nodes "
                f"with lockstep:=false)")
        if self.p["fail_on_incompatible_qos"]:
            self.get_logger().error(line)
            self._finish(EXIT_RUN_FAILED)
        else:
            self.get_logger().warning(line)

    def _unmatched_subscribers(self, topic: str) -> list[str]:
        """The nodes subscribed to `topic` whose durability or reliability the offer cannot serve."""
        offered = self.outputs[topic].qos_profile
        names = []
        for info in self.get_subscriptions_info_by_topic(topic):
            wants = info.qos_profile
            durable = (wants.durability == DurabilityPolicy.TRANSIENT_LOCAL
                       and offered.durability != DurabilityPolicy.TRANSIENT_LOCAL)
            reliable = (wants.reliability == ReliabilityPolicy.RELIABLE
                        and offered.reliability != ReliabilityPolicy.RELIABLE)
            if (durable or reliable) and info.node_name != "_NODE_NAME_UNKNOWN_":
                names.append(info.node_name)
        return names

    # -- start

    def _start_when_matched(self) -> None:
        now = time.monotonic()
        waiting = [t for t, pub in self.outputs.items() if pub.get_subscription_count() == 0]
        if self.p["follow"] and self.count_publishers(self.p["follow"]) == 0:
            waiting.append(f"a publisher of {self.p['follow']}")
        if self.p["wait_for_recorder"] and (self.count_publishers(graph.RECORDER_PROGRESS) == 0 or (
                self.clock_pub is not None and self.clock_pub.get_subscription_count() == 0)):
            waiting.append("the recorder")
        if waiting and now - self.waiting_since < self.p["wait_timeout"]:
            if now - self.waiting_logged > 5.0:
                self.waiting_logged = now
                self.get_logger().info(f"waiting for {', '.join(waiting)}")
            return
        if waiting:
            self.get_logger().warning(f"still waiting for {', '.join(waiting)} after "
                                      f"{self.p['wait_timeout']:g} s; playing anyway")
        if self.matched_at is None:
            self.matched_at = now
        if now - self.matched_at < self.p["delay"]:
            return
        self.destroy_timer(self.start_timer)
        self.state, self.started_wall, self.last_progress = "playing", now, now
        if self.p["follow"]:
            self._play_followed()
        else:
            threading.Thread(target=self._play_by_rate, daemon=True).start()

    # -- playing

    def _publish_step(self, i: int) -> None:
        if self.clock_pub is not None:
            self.clock_pub.publish(serialize_clock(self.playback.times[i]))
        for topic, data in self.playback.groups[i]:
            self.outputs[topic].publish(data)
        self.messages += len(self.playback.groups[i])
        self.sent = i + 1

    def _play_by_rate(self) -> None:
        pb, rate = self.playback, self.p["rate"]
        for i in range(len(pb)):
            wait = self.started_wall + (pb.times[i] - pb.times[0]) / rate / 1e9 - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            if self.closing:
                return
            self._publish_step(i)
        time.sleep(LINGER)
        self._finish(0)

    def _on_followed(self, data: bytes) -> None:
        stamp = header_stamp_ns(data)
        if stamp is None or (self.followed_ns is not None and stamp <= self.followed_ns):
            return
        self.followed_ns = stamp
        self.last_progress = time.monotonic()
        if self.state == "playing":
            self._play_followed()

    def _on_recorded(self, msg: UInt64) -> None:
        self.recorded = msg.data
        self.last_progress = time.monotonic()
        if self.state == "playing":
            self._play_followed()

    def _play_followed(self) -> None:
        due = self.playback.due_by_follow(self.followed_ns, self.p["lead"])
        if self.p["wait_for_recorder"]:
            due = min(due, (self.recorded or 0) + RECORDER_LAG)
        while self.sent < due:
            self._publish_step(self.sent)
        if self.followed_ns is not None and self.followed_ns >= self.playback.times[-1]:
            self._finish(0)

    def check_stall(self) -> None:
        """Follow: the live nodes stopped answering for wait_timeout seconds."""
        if (self.p["follow"] and self.state == "playing"
                and time.monotonic() - self.last_progress > self.p["wait_timeout"]):
            at = "nothing" if self.followed_ns is None else f"t = {self.followed_ns / 1e9:.6f} s"
            self.get_logger().error(f"{self.p['follow']} stalled at {at} for {self.p['wait_timeout']:g} s "
                                    f"({self.sent} of {len(self.playback)} steps played{self._held_by_recorder()}); "
                                    f"giving up")
            self._finish(EXIT_RUN_FAILED)

    def _held_by_recorder(self) -> str:
        """What a stall message adds when the recorder's progress, not the followed topic, held the playback
        back (the followed nodes then stop too, for want of steps)."""
        if not self.p["wait_for_recorder"] or self.sent < (self.recorded or 0) + RECORDER_LAG:
            return ""
        if self.recorded is None:
            return ("; held back by the recorder, which has reported no progress: a recorder without end_topics "
                    "reports none")
        return f"; held back by the recorder, whose progress stopped at {self.recorded} steps"

    def _finish(self, code: int) -> None:
        if self.result is None:
            self.state = "done" if code == 0 else "stalled"
            self.result = code

    # -- the process (ftc_common.process.run)

    def exit_code(self) -> int | None:
        return self.result

    def on_spin(self) -> None:
        self.check_stall()
        if self.unmatched:
            self._report_unmatched()

    def finish(self, signal_name: str | None) -> None:
        self.closing = True
        self._publish_diagnostics()
        if self.result == 0 and self.p["follow"]:
            time.sleep(LINGER)
        print(self.summary(), flush=True)

    # -- reporting

    def _progress(self) -> None:
        if self.sent:
            print(f"player: t={self.playback.times[self.sent - 1] / 1e9:.3f} steps={self.sent}/{len(self.playback)}",
                  flush=True)

    def _publish_diagnostics(self) -> None:
        level = DiagnosticStatus.OK if self.state in ("waiting", "playing", "done") else DiagnosticStatus.ERROR
        values = {"state": self.state, "bag": self.p["bag"], "steps_played": self.sent,
                  "steps_total": len(self.playback), "messages_played": self.messages,
                  "followed_time": "" if self.followed_ns is None else f"{self.followed_ns / 1e9:.6f}",
                  "truncated_bag": self.playback.truncated, "incomplete_bag": bool(self.playback.incomplete)}
        status = DiagnosticStatus(level=level, name=NODE_NAME, message=f"{self.state}: {self.sent} of "
                                  f"{len(self.playback)} steps", hardware_id="ftc_ros",
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        if self.sent:
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.playback.times[self.sent - 1], 10**9)
        self.diagnostics_pub.publish(msg)

    def summary(self) -> str:
        elapsed = time.monotonic() - self.started_wall if self.started_wall else 0.0
        return f"player: played {self.sent} steps ({self.messages} messages) in {elapsed:.2f} s"


def main(args: list[str] | None = None) -> int:
    return process.run([Player], args)


if __name__ == "__main__":
    sys.exit(main())
