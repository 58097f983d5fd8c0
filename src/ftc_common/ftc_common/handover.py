"""Intra-process hand-over for composed processes: a message published on a topic with subscribers in the
same process reaches them directly, without DDS, and goes to DDS only while a reader in another process
is matched.

rclpy (Jazzy) has no intra-process communication: between two nodes of one process every message is
serialized, written to DDS, read back by Fast DDS's threads and queued for the executor, about 21 us a
delivery here against about 1 us handed over. This module gives a composed process one:

- Fast DDS's participant property `fastdds.ignore_local_endpoints` (set through an XML profile before
  rclpy starts) stops the process's own readers and writers from matching each other. The graph still
  lists every endpoint (`ros2 node list`, `ros2 topic info -v` are unchanged), and readers and writers in
  other processes still match as before.
- Every publisher and subscription a hosted node creates is registered with the process's `Bus`. A
  publish hands the serialized bytes (raw subscriptions) or a deserialized copy (the others) to each
  subscription of that topic in the process, in the publishing thread, in publishing order; each
  subscription keeps its depth (keep_last drops its oldest undelivered sample, as DDS does), and one
  created after a latched (transient_local) sample was published gets the publisher's kept samples.
- The publisher writes to DDS only while it is matched with a reader outside the process (readers in the
  process no longer match), and always on latched topics, so that a late outside reader gets their
  samples from DDS as before.

Delivery is synchronous and re-entrant calls only queue: a subscription callback that publishes (the
loop: plant -> observer -> diagnoser -> controller -> plant) appends to the queue that the outermost
publish is draining, so the stack does not grow with the loop. A drain that runs longer than
DRAIN_BUDGET_S (a lockstep loop never runs dry by itself) leaves the rest queued, and the process's spin
loop (ftc_common.process) lets the executor serve what is ready (timers, services, DDS callbacks) before
it drains on. (Not a timer or a guard condition: the events executor refuses guard conditions, and a
timer re-armed at every slice keeps it from ever returning from its spin.) Only one thread drains at a
time; another thread's publish waits for it (in realtime, the ticker and the executor thread).

FTC_HANDOVER=off (or 0) turns the hand-over off, for comparisons: the process then talks to itself over
DDS as before. It is off as well when another RMW than Fast DDS is chosen or FASTRTPS_DEFAULT_PROFILES_FILE
names a profile of the user's (the property could not be added to it); the process's log says which.
"""

from __future__ import annotations

import os
import struct
import threading
import time
from collections import deque
from pathlib import Path

from builtin_interfaces.msg import Time
from rclpy.qos import DurabilityPolicy, HistoryPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Bool, String, UInt64

from ftc_core.graph import topics
from ftc_core.graph.cdr import serialize_bool, serialize_string, serialize_uint64

#: how long one drain runs in the publishing thread before it leaves the rest to the executor
DRAIN_BUDGET_S = 0.02

#: the Fast DDS profile that keeps the process's endpoints apart (installed beside this module)
PROFILE = Path(__file__).with_name("handover_profile.xml")

#: the process's bus while the hand-over is on (set by `enable`, before any node is made)
BUS: Bus | None = None


def requested() -> tuple[bool, str]:
    """Whether this process may hand over (FTC_HANDOVER, the RMW, the user's profile), and why not."""
    setting = os.environ.get("FTC_HANDOVER", "on").strip().lower()
    if setting in ("off", "0", "false", "no"):
        return False, "off (FTC_HANDOVER)"
    if setting not in ("on", "1", "true", "yes", ""):
        raise ValueError(f"FTC_HANDOVER={setting!r}: expected on or off")
    rmw = os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if rmw not in ("", "rmw_fastrtps_cpp"):
        return False, f"off (RMW_IMPLEMENTATION={rmw}: it needs Fast DDS)"
    if os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE"):
        return False, "off (FASTRTPS_DEFAULT_PROFILES_FILE names a profile of its own)"
    return True, "on"


def enable() -> None:
    """Before rclpy.init: the profile that keeps the process's endpoints apart, named for the first
    participant (`profile_read` takes it back once the first node exists), and the bus."""
    global BUS
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(PROFILE)
    BUS = Bus()


def profile_read() -> None:
    """The profile no longer named in the environment (idempotent): once the first node's participant has
    read it, or when no node will. (An installed file: nothing to clean up however the process ends.)"""
    if BUS is not None and os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE") == str(PROFILE):
        del os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"]


def _keeps(qos) -> int | None:
    """How many undelivered samples a subscription (or a latched writer) keeps: None for keep_all."""
    return None if qos.history == HistoryPolicy.KEEP_ALL else max(qos.depth, 1)


class LocalSubscription:
    __slots__ = ("node", "callback", "decode", "pending", "latched", "subscription")

    def __init__(self, node, subscription, msg_type, callback, qos, raw: bool):
        self.node, self.subscription, self.callback = node, subscription, callback
        self.decode = None if raw else _decoder(msg_type)
        self.pending: deque = deque(maxlen=_keeps(qos))
        self.latched = qos.durability == DurabilityPolicy.TRANSIENT_LOCAL


class LocalPublisher:
    """A hosted node's publisher: hands each message to the process's subscriptions of its topic, and
    writes it to DDS only while a reader in another process is matched (always when latched)."""

    def __init__(self, bus: Bus, publisher, qos):
        self._bus, self._publisher = bus, publisher
        self.topic_name = publisher.topic_name
        durable = qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
        # kept for a late local joiner: what DDS keeps for a late reader
        self.kept: deque = deque(maxlen=_keeps(qos) if durable else 0)
        # always written to DDS: a latched topic (its late outside readers get its samples from DDS). The
        # lockstep loop topics are transient_local too, but only so that no sample is lost while a reader
        # is being matched: the readers a run needs are matched before it starts.
        kind = next((t.qos for t in topics.GRAPH if t.name == self.topic_name), None)
        self.latched = kind == "latched" if kind is not None else durable

    def publish(self, msg) -> None:
        if self.latched or self._publisher.get_subscription_count():
            self._publisher.publish(msg)          # a message object as before: the bytes DDS always wrote
        if not (self.kept.maxlen or self._bus.local_subscriptions(self.topic_name)):
            return                                # nobody in the process, now or later
        data = msg if isinstance(msg, bytes) else _serialized(msg)
        self.kept.append(data)
        self._bus.hand_over(self, data)

    def get_subscription_count(self) -> int:
        """Readers matched: those in this process and those DDS matched (in other processes)."""
        return len(self._bus.local_subscriptions(self.topic_name)) + self._publisher.get_subscription_count()

    def __getattr__(self, name):
        return getattr(self._publisher, name)


_ENCODERS = {Bool: lambda msg: serialize_bool(msg.data), String: lambda msg: serialize_string(msg.data),
             UInt64: lambda msg: serialize_uint64(msg.data)}


def _clock_message(data: bytes) -> ClockMsg:
    """The /clock a time source reads at every step, built from its 8 bytes (deserialize_message costs
    several times as much)."""
    sec, nanosec = struct.unpack_from("<iI", data, 4)
    return ClockMsg(clock=Time(sec=sec, nanosec=nanosec))


#: message types delivered as objects that are decoded by hand (one a step)
_DECODERS = {ClockMsg: _clock_message}


def _decoder(msg_type):
    decode = _DECODERS.get(msg_type)
    return decode if decode is not None else lambda data: deserialize_message(data, msg_type)


def _serialized(msg) -> bytes:
    """A message object's CDR bytes as a reader in another process gets them: Fast DDS pads a sample to a
    multiple of 4 bytes with zeros, while rclpy's serialize_message leaves that padding out or
    uninitialized. The small latched and progress types are encoded by hand (the bytes a recorder in
    the process records are then those one outside records); any other type is padded with zeros."""
    encode = _ENCODERS.get(type(msg))
    if encode is not None:
        return encode(msg)
    data = serialize_message(msg)
    return data + b"\x00" * (-len(data) % 4)


class Bus:
    """The process's local subscriptions by topic, and the queue of deliveries the draining thread runs."""

    def __init__(self):
        self._subscriptions: dict[str, list[LocalSubscription]] = {}
        self._by_subscription: dict[int, LocalSubscription] = {}
        self._publishers: dict[str, list[LocalPublisher]] = {}
        self._queue: deque[LocalSubscription] = deque()
        self._lock = threading.Lock()
        self._draining: int | None = None        # the thread id draining, if any

    # --- registration (hosted nodes' create_* and destroy_*) ------------------------------------------
    def publisher(self, publisher, qos) -> LocalPublisher:
        local = LocalPublisher(self, publisher, qos)
        self._publishers.setdefault(local.topic_name, []).append(local)
        return local

    def subscribe(self, node, subscription, msg_type, callback, qos, raw: bool) -> None:
        local = LocalSubscription(node, subscription, msg_type, callback, qos, raw)
        topic = subscription.topic_name
        # writers matched: those in this process (DDS no longer matches them) and those DDS matched
        dds_count = subscription.get_publisher_count
        subscription.get_publisher_count = lambda: len(self._publishers.get(topic, ())) + dds_count()
        self._subscriptions[topic] = [*self._subscriptions.get(topic, ()), local]
        self._by_subscription[id(subscription)] = local
        if local.latched:             # a late joiner: the samples kept, delivered by the spin loop's drain
            kept = [data for publisher in self._publishers.get(topic, ()) for data in publisher.kept]
            with self._lock:
                self._enqueue([local], *kept)

    def pending(self, subscription) -> int:
        """How many samples wait for `subscription` (a hosted node's) behind the one being delivered."""
        local = self._by_subscription.get(id(subscription))
        return len(local.pending) if local is not None else 0

    def unsubscribe(self, subscription) -> None:
        self._by_subscription.pop(id(subscription), None)
        topic = subscription.topic_name
        self._subscriptions[topic] = [s for s in self._subscriptions.get(topic, ()) if s.subscription is not subscription]

    def local_subscriptions(self, topic: str) -> list[LocalSubscription]:
        return self._subscriptions.get(topic, [])

    # --- delivery -----------------------------------------------------------------------------------------
    def hand_over(self, publisher: LocalPublisher, data: bytes) -> None:
        subscriptions = self._subscriptions.get(publisher.topic_name)
        if not subscriptions:
            return
        if self._draining == threading.get_ident():     # from a callback of this drain: queue it
            self._enqueue(subscriptions, data)
            return
        with self._lock:
            self._enqueue(subscriptions, data)
            self._drain_locked()

    def _enqueue(self, subscriptions, *samples) -> None:
        for data in samples:
            for local in subscriptions:
                local.pending.append(data)
                self._queue.append(local)

    def has_work(self) -> bool:
        """Deliveries are queued that no drain is running for (one ran out of its budget)."""
        return bool(self._queue) and self._draining is None

    def drain(self) -> None:
        """Deliver what is queued (the spin loop's turn), for at most DRAIN_BUDGET_S."""
        if self._draining == threading.get_ident():
            return
        with self._lock:
            self._drain_locked()

    def _drain_locked(self) -> None:
        self._draining = threading.get_ident()
        deadline = time.monotonic() + DRAIN_BUDGET_S
        queue = self._queue
        try:
            while queue:
                local = queue.popleft()
                if not local.pending:         # dropped (depth) while queued
                    continue
                data = local.pending.popleft()
                try:
                    local.callback(data if local.decode is None else local.decode(data))
                except Exception as exc:       # the subscriber's failure, not the publisher's
                    local.node.get_logger().error(f"callback of {local.subscription.topic_name} failed: {exc!r}")
                if queue and time.monotonic() > deadline:
                    return            # the rest after the executor's turn (or at the next publish)
        finally:
            self._draining = None
