"""One process of a bare ring with the lockstep graph's messages (for bench/bench_graph.py): the topics,
message types, QoS, bytes and readers of one of the graph's processes (plant_sim, observer, diagnoser,
controller, recorder), forwarding as that node does, with no ftc_ros code and no maths. The ring's
description (the JSON written by bench_graph.graph_ring_spec, from the graph's tables and a real bag)
gives each role:

- `publishers`: topic -> type, QoS, the CDR bytes sent (a real message of the topic: the same size each
  step) and the readers its first sample waits for (as LoopNode.wait_for_subscribers);
- `subscriptions`: topic, type, QoS and kind of each reader, raw; a callback that counts, nothing more
  (`none`: nothing at all; the /clock readers stand for rclpy's time sources, whose work on each sample is
  the node's, not the ring's);
- `step_inputs` / `step_outputs`: once the k-th message of every step input has come, the role publishes
  one message on each step output (reliable, in order: counting matches steps as the stamps do);
  `lead`: how many steps' outputs go out before any input step is complete (the plant's step 0 at once,
  the observer's estimate 0 on its first measurement); `once`: latched topics sent before the first output;
  `finishes`: the plant's end, once `steps` input steps are complete;
- `holds_on`: the plant's back-pressure topic (it holds a step while `recorder_lag` steps ahead of the
  recorder's count); `counts`: the recorder's topics whose least count it announces every 10 ms
  on `announces`, as the recorder does. The recorder's stand-in writes nothing.

Every role publishes its /diagnostics bytes once a second. The plant role prints
`<steps/s> steps/s, <cpu s> cpu s` once its last command has come.

    python bench/graph_ring.py ROLE SPEC_JSON
"""

from __future__ import annotations

import importlib
import json
import struct
import sys
import time

import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

_HISTORY = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL}
_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}
ANNOUNCE_PERIOD_S, REANNOUNCE_PERIOD_S = 0.01, 0.5
UINT64 = struct.Struct("<Q")


def qos_profile(q: dict) -> QoSProfile:
    return QoSProfile(history=_HISTORY[q["history"]], depth=q["depth"], reliability=_RELIABILITY[q["reliability"]],
                      durability=_DURABILITY[q["durability"]])


def message_type(name: str):
    package, _, cls = name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), cls)


class RingRole:
    def __init__(self, node: Node, role: dict, steps: int, recorder_lag: int):
        self.node, self.role, self.steps, self.recorder_lag = node, role, steps, recorder_lag
        self.publishers = {topic: node.create_publisher(message_type(p["type"]), topic, qos_profile(p["qos"]))
                           for topic, p in role["publishers"].items()}
        self.data = {topic: bytes.fromhex(p["data"]) for topic, p in role["publishers"].items()}
        self.arrived = dict.fromkeys(role["step_inputs"], 0)
        self.counted = dict.fromkeys(role["counts"], 0)
        self.complete = 0                  # input steps complete
        self.sent = 0                      # steps whose outputs went out
        self.recorded = 0                  # the recorder's last announced count (holds_on)
        self.held = False
        self.done = False
        self.started_at = self.cpu_at = None
        self.subscriptions = [node.create_subscription(message_type(s["type"]), s["topic"], self.callback(s),
                                                       qos_profile(s["qos"]), raw=True) for s in role["subscriptions"]]
        if "/diagnostics" in self.publishers:
            node.create_timer(1.0, lambda: self.publishers["/diagnostics"].publish(self.data["/diagnostics"]))
        if role["announces"]:
            self.announced, self.announced_at = -1, 0.0
            node.create_timer(ANNOUNCE_PERIOD_S, self.announce)

    def callback(self, subscription: dict):
        """What a reader does with a sample: `step` (a step input), `progress` (the recorder's count, which
        the plant holds on), `count` (the recorder's), or nothing."""
        topic, kind = subscription["topic"], subscription["kind"]
        if kind == "step":
            return lambda _data: self.step_input(topic)
        if kind == "progress":
            return self.on_progress
        if kind == "count":
            def count(_data: bytes) -> None:
                self.counted[topic] += 1
            return count
        return lambda _data: None

    def start(self) -> None:
        """The plant's start: its step 0 once its readers are matched and its input has a writer."""
        while not all(self.node.count_publishers(topic) for topic in self.arrived):
            time.sleep(0.005)
        self.send()

    def send(self) -> None:
        if self.sent >= self.steps:
            return
        if self.sent == 0:
            for topic, p in self.role["publishers"].items():
                while self.publishers[topic].get_subscription_count() < p["readers"]:
                    time.sleep(0.005)
            for topic in self.role["once"]:
                self.publishers[topic].publish(self.data[topic])
            self.started_at, self.cpu_at = time.perf_counter(), time.process_time()
        for topic in self.role["step_outputs"]:
            self.publishers[topic].publish(self.data[topic])
        self.sent += 1

    def step_input(self, topic: str) -> None:
        self.arrived[topic] += 1
        if self.sent < self.role["lead"]:
            self.send()
        while min(self.arrived.values()) > self.complete:
            self.complete += 1
            if self.role["finishes"]:
                self.plant_step()
            else:
                self.send()

    def plant_step(self) -> None:
        if self.complete >= self.steps:
            wall, cpu = time.perf_counter() - self.started_at, time.process_time() - self.cpu_at
            print(f"{self.steps / wall:.1f} steps/s, {cpu:.3f} cpu s", flush=True)
            self.done = True
        elif self.role["holds_on"] and self.sent - 1 - self.recorded > self.recorder_lag:
            self.held = True
        else:
            self.send()

    def on_progress(self, data: bytes) -> None:
        (self.recorded,) = UINT64.unpack_from(data, 4)
        if self.held and self.sent - 1 - self.recorded <= self.recorder_lag:
            self.held = False
            self.send()

    def announce(self) -> None:
        if self.announced < 0 and not all(s.get_publisher_count() for s in self.subscriptions
                                          if s.topic_name in self.counted):
            return
        recorded, now = min(self.counted.values()), time.monotonic()
        if recorded > self.announced or now - self.announced_at > REANNOUNCE_PERIOD_S:
            self.announced, self.announced_at = recorded, now
            self.publishers[self.role["announces"]].publish(b"\x00\x01\x00\x00" + UINT64.pack(recorded))


def main() -> None:
    name, spec = sys.argv[1], json.loads(open(sys.argv[2]).read())
    rclpy.init()
    node = Node(f"ring_{name}")
    role = RingRole(node, spec["roles"][name], spec["steps"], spec["recorder_lag"])
    executor = EventsExecutor()
    executor.add_node(node)
    if role.role["finishes"]:
        role.start()
    deadline = time.monotonic() + 600
    while not role.done and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)


if __name__ == "__main__":
    main()
