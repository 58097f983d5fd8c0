"""MCAP recorder node (``recorder``): ``ros2 bag record``-like, in simulated time, without rosbag2.

Discovers topics on a wall-clock timer, subscribes to each with a raw (serialized) subscription
whose QoS is adapted to its publishers the way rosbag2 does it, and writes the CDR bytes as they
come through :class:`ftc_core.recording.bag_writer.BagWriter` (rosbag2-compatible MCAP). ``log_time`` and
``publish_time`` are the header stamp read straight from the CDR bytes (or the /clock value);
messages without a stamp get the last /clock value (before any /clock: the newest stamp seen, or 0 with
``graph_mode``, where /clock always comes). Nothing is deserialized.

Metadata: the ``ftc_ros`` record (written first) holds the parameter file text (``parameters``),
its path, the mode, versions, the command line and the steps expected; a last ``ftc_ros_recorder``
record says what ended the recording and how many messages DDS reported lost, and the completion
mark (:mod:`ftc_core.recording.completion`) whether the run was recorded to its end (the end criterion
met) or not (a signal, a failed write), with the steps recorded on the plant state (else the first end
topic). A write that fails (a full disk) ends the recording with one line and exit 4; the bag then has
no mark (no room for it) and reads as incomplete.

Parameters: see ``ftc_core.parameters.tools.RECORDER`` (and docs/parameters.md). Exit codes: 0 after
the end criterion or SIGINT/SIGTERM (the bag is finalized either way), 2 on a bad parameter (one line
naming the key).

Stdout, for launchers: ``recorder: t=<sim s> messages=<n> topics=<k>`` every ~2 s of wall time and
``recorder: wrote <path> (<n> messages, <k> topics), ended by <reason>`` once finalized (the reason as in the
``ftc_ros_recorder`` record: ``end_time`` when the end criterion was met).
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt64

from ftc_common import handover, process
from ftc_common.process import Hosted
from ftc_common.qos import from_rclpy, graph_qos
from ftc_core.graph import topics as graph
from ftc_core.graph.exit_codes import EXIT_RUN_FAILED
from ftc_core.graph.roles import RECORDER_READY
from ftc_core.parameters.tools import RECORDER
from ftc_core.recording.completion import FINISHED, expected_steps
from ftc_core.recording.msgdefs import MsgDefinitionError
from ftc_core.recording.bag_writer import BagWriter
from ftc_core.recording.foreign_writers import WRITERS_RECORD

from .tools import (
    ParameterProblem,
    check_topic_names,
    declare_tool_parameters,
    header_stamp_ns,
    message_class,
    run_metadata,
)

NODE_NAME = "recorder"
PROGRESS_PERIOD = 2.0      # s wall
ANNOUNCE_PERIOD = 0.01     # s wall: how often the recorded step count goes to /ftc/recorder/progress
REANNOUNCE_PERIOD = 0.5    # s wall: ... and how often when it has not changed
DIAGNOSTICS_PERIOD = 1.0   # s wall
FLUSH_PERIOD = 0.5         # s wall
MIN_DEPTH = 1000           # subscription queue: deep, so that bursts are never dropped

# A message is "stamped" when its first field is one of these (JointState, DiagnosticArray, ...:
# std_msgs/Header; rosgraph_msgs/Clock: builtin_interfaces/Time). Both start with sec:int32,
# nanosec:uint32 right after the 4-byte encapsulation header.
_STAMP_FIELDS = ("std_msgs/Header", "builtin_interfaces/Time")




def adapted_policy(offered) -> tuple[int, bool, bool]:
    """(depth, reliable, transient_local) of the subscription recording a topic with these offers:
    rosbag2's adaptation, the strictest policy every publisher offers, at least MIN_DEPTH deep."""
    return (max([MIN_DEPTH] + [q.depth for q in offered]), all(q.reliability == "reliable" for q in offered),
            all(q.durability == "transient_local" for q in offered))


def _offer_with_depth(topic: str, offered):
    """DDS discovery carries no history/depth (Fast DDS reports history 'unknown', depth 0). For the
    ftc_ros graph topics we know what the nodes offer (ftc_core.graph.topics): fill history and depth in
    from the table entry whose reliability and durability match the discovered offer."""
    if offered.history != "unknown":
        return offered
    try:
        kind = graph.topic(topic).qos
    except StopIteration:
        return offered
    for lockstep in (True, False):
        ref = graph.qos_for(kind, lockstep)
        if (ref.reliability, ref.durability) == (offered.reliability, offered.durability):
            return dataclasses.replace(offered, history=ref.history, depth=ref.depth)
    return offered


class WritingThread:
    """The recorder's writes in a thread of their own, for a recorder hosted in a composed process: there
    its messages are handed over in the publishing thread (ftc_common.handover), which is the loop's, and
    the loop should not wait for the disk. Every write and flush runs here, in order. The loop only appends
    to a queue; the thread wakes every WRITE_PERIOD_S and writes what has come: waking it for each message
    cost the loop a thread switch (and a wait for the GIL) per message, a quarter of its time."""

    WRITE_PERIOD_S = 0.002

    def __init__(self, logger):
        self._pending: deque = deque()
        self._stopping = threading.Event()
        self._logger = logger
        self._thread = threading.Thread(target=self._run, name="recorder writer", daemon=True)
        self._thread.start()

    def submit(self, function, data=None) -> None:
        self._pending.append((function, data))

    def _run(self) -> None:
        while True:
            stopping = self._stopping.is_set()   # read first: what was submitted before stop() is written
            self._write_pending()
            if stopping:
                return
            self._stopping.wait(self.WRITE_PERIOD_S)

    def _write_pending(self) -> None:
        pending = self._pending
        while pending:
            function, data = pending.popleft()
            try:
                function(data)
            except Exception as exc:        # one bad message must not stop the recording
                self._logger.error(f"recording a message failed: {exc!r}")

    def stop(self) -> None:
        """Write what is queued, then end the thread."""
        self._stopping.set()
        self._thread.join()


class Recorder(Hosted, Node):
    error_prefix = "recorder: bad parameter "

    def __init__(self, argv: list[str] | None = None):
        super().__init__(NODE_NAME)
        p = self._read_parameters()
        self._out_path = Path(p["output"])
        self._topics_wanted = set(p["topics"])
        self._exclude = set(p["exclude"])
        self._end_ns = None if p["end_time"] < 0 else int(round(p["end_time"] * 1e9))
        self._end_pending = set(p["end_topics"]) if self._end_ns is not None else set()
        # back-pressure for a lockstep plant: messages recorded on each end topic (one per step)
        self._counts = {topic: 0 for topic in p["end_topics"]}
        self._announced = -1
        self._announced_at = 0.0
        self.done = False           # the end criterion was met
        self._now = 0               # sim time [ns]: the last /clock, else the newest stamp seen
        self._clock_seen = False    # once /clock is recorded, only it sets _now (one forged stamp cannot)
        # an ftc_ros graph always has /clock: there, only /clock sets _now, even before its first message
        self._stamps_set_time = not p["graph_mode"]
        self._subs: dict[str, Any] = {}
        self._skipped: set[str] = set()
        self._lost: dict[str, int] = {}   # samples DDS reports lost, per topic
        # every node seen writing a loop topic or /clock
        self._writers: dict[str, set[str]] = {t: set() for t in (*graph.LOOP_TOPICS, graph.CLOCK)}
        self._writer_counts: dict[str, int] = {}   # each topic's writers when last listed
        self._write_failed = ""           # why a write failed (then the recording stops)

        self._writer = self._open_writer(p, argv if argv is not None else sys.argv)
        # hosted with the loop nodes in a process that hands messages over: write in a thread of its own
        self._writing = WritingThread(self.get_logger()) if handover.BUS is not None else None

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_pub = self.create_publisher(DiagnosticArray, graph.DIAGNOSTICS,
                                               graph_qos("diagnostics", True))
        self.create_timer(p["discovery_period"], self._discover, clock=steady)
        self.create_timer(FLUSH_PERIOD, self._flush, clock=steady)
        self.create_timer(PROGRESS_PERIOD, self._progress, clock=steady)
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics, clock=steady)
        self._progress_pub = self.create_publisher(UInt64, graph.RECORDER_PROGRESS, graph_qos("clock", True))
        self.create_timer(ANNOUNCE_PERIOD, self._announce, clock=steady)
        if p["graph_mode"]:
            self._subscribe_graph(p["graph_mode"])
        self._discover()
        print(f"recorder: {RECORDER_READY} {self._writer.mcap_path}", flush=True)

    # -- parameters

    def _read_parameters(self) -> dict[str, Any]:
        values = declare_tool_parameters(self, RECORDER)     # types, choices and bounds checked there
        if not values["output"]:
            raise ParameterProblem("output: required (a bag directory or a .mcap file)")
        if values["end_time"] >= 0 and not values["end_topics"]:
            raise ParameterProblem("end_topics: empty while end_time is set (name the topics to wait for)")
        check_topic_names(values, "topics", "exclude", "end_topics")
        return values

    def _open_writer(self, p: dict[str, Any], argv: list[str]) -> BagWriter:
        meta = run_metadata(self, p["metadata_file"], argv)
        meta.update(started_wall=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                    qos_depth_source="ftc_core.graph.topics for the graph topics "
                                     "(DDS discovery reports history unknown, depth 0)")
        if self._end_ns is not None:
            meta.update(end_time=str(p["end_time"]), end_topics=",".join(p["end_topics"]))
        path = self._out_path
        end_topics = p["end_topics"] if self._end_ns is not None else []
        step_topic = graph.PLANT_STATE if graph.PLANT_STATE in end_topics else next(iter(end_topics), None)
        try:
            if path.suffix == ".mcap":
                if path.exists():
                    raise FileExistsError(f"{path} exists")
                path.parent.mkdir(parents=True, exist_ok=True)
            compression = p["compression"] or "none"
            # flush_interval=None: the wall timer below finishes chunks (also when idle)
            return BagWriter(path, compression=compression, metadata={"ftc_ros": meta}, flush_interval=None,
                             step_topic=step_topic, expected_steps=expected_steps(self._end_ns, meta.get("parameters", "")))
        except (OSError, ValueError) as e:
            raise ParameterProblem(f"output: {e}") from None

    # -- discovery and recording

    def _wanted(self, topic: str) -> bool:
        if topic in self._exclude or topic == graph.RECORDER_PROGRESS:   # its own flow-control signal
            return False
        return topic in self._topics_wanted if self._topics_wanted else True

    def _discover(self) -> None:
        if self._writer.closed:
            return
        self._note_writers()
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self._skipped or not self._wanted(topic):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if infos:   # no publisher yet: wait
                type_name = infos[0].topic_type or types[0]
                self._subscribe(topic, type_name, [_offer_with_depth(topic, from_rclpy(i.qos_profile))
                                                   for i in infos if i.topic_type == type_name])

    def _note_writers(self) -> None:
        """The nodes writing each loop topic, for the bag's ``ftc_ros_writers`` record: readers of the
        bag tell a foreign writer by it (its messages cannot be told apart one by one). The writers are
        listed again only when a topic's count of them has changed, or its last list had a writer whose
        node was not discovered yet: a listing (get_publishers_info_by_topic) at every discovery was a
        tenth of the CPU of a composed process at 1 kHz."""
        for topic, names in self._writers.items():
            count = self.count_publishers(topic)
            if self._writer_counts.get(topic) == count:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            names.update(f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                         for info in infos if info.node_name != "_NODE_NAME_UNKNOWN_")
            if all(info.node_name != "_NODE_NAME_UNKNOWN_" for info in infos):
                self._writer_counts[topic] = count

    def _subscribe_graph(self, mode: str) -> None:
        """Subscribe to every topic of the ftc_ros graph at once, with the QoS its publishers offer in
        this mode: the readers then exist before any writer, and nothing depends on discovery timing."""
        for t in graph.GRAPH:
            if self._wanted(t.name):
                self._subscribe(t.name, t.type, [graph.qos_for(t.qos, mode == "lockstep")])

    def _subscribe(self, topic: str, type_name: str, offered) -> None:
        try:
            msg_class = message_class(type_name)
        except (ImportError, AttributeError, ValueError):
            self.get_logger().warning(f"{topic}: type {type_name} is not installed; not recorded")
            self._skipped.add(topic)
            return
        depth, reliable, latched = adapted_policy(offered)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        try:
            self._writer.add_topic(topic, type_name, offered)
        except MsgDefinitionError as e:   # no .msg text to put in the schema
            self.get_logger().warning(f"{topic}: {e}; not recorded")
            self._skipped.add(topic)
            return
        first_field = next(iter(msg_class.get_fields_and_field_types().values()), "")
        callback = self._make_callback(topic, first_field in _STAMP_FIELDS)
        if self._writing is not None:
            callback = functools.partial(self._writing.submit, callback)
        self._lost.setdefault(topic, 0)

        def on_lost(info, topic=topic):   # a lower bound: reader-queue overflows are not reported
            self._lost[topic] += info.total_count_change

        events = SubscriptionEventCallbacks(message_lost=on_lost)
        self._subs[topic] = self.create_subscription(msg_class, topic, callback, qos, raw=True,
                                                     event_callbacks=events)
        self.get_logger().info(
            f"recording {topic} [{type_name}] from {len(offered)} publisher(s): "
            f"{'reliable' if reliable else 'best_effort'}, "
            f"{'transient_local' if latched else 'volatile'}, depth {qos.depth}")

    def _make_callback(self, topic: str, stamped: bool):
        write = self._writer.write
        end_ns = self._end_ns
        watch = topic in self._end_pending
        counts = self._counts if topic in self._counts else None
        is_clock = topic == graph.CLOCK

        def on_message(data: bytes) -> None:
            if self._write_failed:
                return
            if len(data) % 4:
                # a sample as a reader in another process gets it: Fast DDS pads it there to a multiple of 4
                # bytes with zeros, but hands a reader in the writer's own process the bytes unpadded (a
                # recorder hosted with the loop nodes while the hand-over is off)
                data += b"\x00" * (-len(data) % 4)
            stamp = header_stamp_ns(data) if stamped else None   # a malformed (short) one: None
            if stamp is not None:
                t = stamp
                if is_clock:
                    self._now, self._clock_seen = t, True
                elif t > self._now and not self._clock_seen and self._stamps_set_time:
                    self._now = t
            else:
                t = self._now
            try:
                write(topic, data, t)
            except OSError as exc:
                self._stop_writing(exc)
                return
            if counts is not None:
                counts[topic] += 1
            if watch and t >= end_ns and topic in self._end_pending:
                self._end_pending.discard(topic)
                if not self._end_pending:
                    self.done = True

        return on_message

    # -- timers

    def _announce(self) -> None:
        """Publish how many steps every end topic has recorded (a lockstep plant stays close to it).
        Nothing until each end topic has a matched publisher: the first message also says that the
        recorder is connected to the whole loop (a realtime plant starts only then)."""
        if not self._counts:
            return
        if self._announced < 0 and not all(t in self._subs and self._subs[t].get_publisher_count() > 0
                                           for t in self._counts):
            return
        recorded = min(self._counts.values())
        now = time.monotonic()
        # unchanged counts again every REANNOUNCE_PERIOD: a plant that missed the first one still starts
        if recorded > self._announced or now - self._announced_at > REANNOUNCE_PERIOD:
            self._announced, self._announced_at = recorded, now
            self._progress_pub.publish(UInt64(data=recorded))

    def _flush(self, _=None) -> None:
        if self._writing is not None:
            self._writing.submit(self._flush_now)
        else:
            self._flush_now()

    def _flush_now(self, _=None) -> None:
        if not self._writer.closed and not self._write_failed:
            try:
                self._writer.flush()
            except OSError as exc:
                self._stop_writing(exc)

    def _stop_writing(self, exc: OSError) -> None:
        """A write failed (a full disk): stop recording and say so, once; the process then exits 4."""
        if not self._write_failed:
            self._write_failed = f"cannot write {self._writer.mcap_path}: {exc.strerror or exc}"
            print(f"recorder: error: {self._write_failed}; recording stopped at t = {self._now / 1e9:.3f} s",
                  file=sys.stderr, flush=True)

    def _progress(self) -> None:
        s = self._writer.stats
        print(f"recorder: t={self._now / 1e9:.3f} messages={s.messages} topics={len(self._subs)}",
              flush=True)

    def _publish_diagnostics(self) -> None:
        s = self._writer.stats
        values = [KeyValue(key="messages", value=str(s.messages)),
                  KeyValue(key="topics", value=str(len(self._subs))),
                  KeyValue(key="sim_time", value=f"{self._now / 1e9:.6f}"),
                  KeyValue(key="bytes_written", value=str(s.bytes_written))]
        values += [KeyValue(key=f"messages {t}", value=str(n)) for t, n in s.per_topic.items()]
        values += [KeyValue(key=f"out_of_order {t}", value=str(n))
                   for t, n in s.out_of_order.items()]
        values += [KeyValue(key=f"lost {t}", value=str(n)) for t, n in self._lost.items()]
        lost = sum(self._lost.values())
        status = DiagnosticStatus(level=DiagnosticStatus.WARN if lost else DiagnosticStatus.OK,
                                  name=NODE_NAME,
                                  message=(f"recording {len(self._subs)} topics"
                                           + (f"; DDS reported {lost} lost messages" if lost else "")),
                                  hardware_id="ftc_ros", values=values)
        msg = DiagnosticArray(status=[status])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self._now, 1_000_000_000)
        self._diag_pub.publish(msg)

    # -- finishing

    def exit_code(self) -> int | None:
        if self._write_failed:
            return EXIT_RUN_FAILED
        return 0 if self.done else None

    def ends_by_itself(self) -> bool:
        return self._end_ns is not None          # hosted with the plant: the process ends once both have

    def finish(self, signal_name: str | None) -> None:
        if signal_name is not None:
            self._take_delivered(signal_name)
        if self._writing is not None:
            self._writing.stop()                 # what was handed over is written first
        # "process ended": hosted, another node ended the process (a failure) before the last step
        self.finalize("end_time" if self.done else "write failed" if self._write_failed else signal_name or "process ended")

    def _take_delivered(self, signal_name: str) -> None:
        """Stopped by a signal: record what DDS has already delivered to the subscriptions and the executor
        has not yet handed over. A node's last word (a diverged node's ERROR status) is acknowledged before
        its process exits, and a launcher then stops the recorder, which on a loaded machine may not have
        run its callback yet. Each subscription holds at most its depth."""
        count = 0
        for subscription in self._subs.values():
            for _ in range(subscription.qos_profile.depth):
                with subscription.handle:
                    taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
                if taken is None:
                    break
                subscription.callback(taken[0])
                count += 1
        if count:
            self.get_logger().info(f"recorded {count} message(s) still queued at {signal_name}")

    def finalize(self, reason: str) -> None:
        """Close the bag (idempotent) and say where it went. ``reason``: why the recording ended,
        stored with the lost-message counts in a last ``ftc_ros_recorder`` metadata record."""
        if self._writer.closed:
            return
        lost = sum(self._lost.values())
        try:
            self._writer.add_metadata("ftc_ros_recorder", {
                "ended_by": reason, "sim_time_end_ns": self._now, "lost_total": lost,
                **{f"lost {t}": n for t, n in self._lost.items()}})
            self._writer.add_metadata(WRITERS_RECORD, {t: " ".join(sorted(n)) for t, n in self._writers.items() if n})
            self._writer.close(FINISHED if reason == "end_time" else f"interrupted ({reason})")
        except OSError as exc:                    # no room for the summary: the file reads as unfinished
            self._writer.abandon()
            why = self._write_failed or f"could not finish {self._writer.mcap_path} ({exc.strerror or exc})"
            # the last line, the one a launcher quotes
            print(f"recorder: error: {why}; recording stopped at t = {self._now / 1e9:.3f} s; the bag has no "
                  f"summary and reads as incomplete, up to its last whole chunk", file=sys.stderr, flush=True)
            return
        s = self._writer.stats
        path = self._writer.bag_dir if self._writer.bag_dir is not None else self._writer.mcap_path
        if lost:
            print(f"recorder: DDS reported {lost} lost messages {self._lost}", flush=True)
        print(f"recorder: wrote {path} ({s.messages} messages, {len(s.per_topic)} topics), ended by {reason}", flush=True)


def main(args: list[str] | None = None) -> int:
    return process.run([Recorder], args)


if __name__ == "__main__":
    sys.exit(main())
