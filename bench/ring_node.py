"""One hop of a bare rclpy ring (for bench/bench_graph.py): forward each JointState from `ring/hop<i>` to
`ring/hop<i+1 mod hops>`; hop 0 starts the ring and reports loops/s.

    python bench/ring_node.py INDEX HOPS LOOPS {plain|fast}
plain: rclpy message objects and the SingleThreadedExecutor (what a first rclpy node looks like);
fast: raw CDR and the EventsExecutor, as the ftc_ros nodes use them.
"""

from __future__ import annotations

import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

NAMES = [f"v{i}" for i in range(24)]     # the size of the observer's estimate vector


def main() -> None:
    index, hops, loops, style = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    rclpy.init()
    node = Node(f"ring_{index}")
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = node.create_publisher(JointState, f"ring/hop{(index + 1) % hops}", qos)
    state = {"count": 0, "start": None, "done": False}

    def forward(msg) -> None:
        if index == 0:
            state["count"] += 1
            if state["count"] == 100:
                state["start"] = time.perf_counter()
            if state["count"] == loops + 100:
                print(f"ring {hops} hops {style}: {loops / (time.perf_counter() - state['start']):.0f} loops/s",
                      flush=True)
                state["done"] = True
                return
        pub.publish(msg)

    node.create_subscription(JointState, f"ring/hop{index}", forward, qos, raw=style == "fast")
    if style == "fast":
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
    else:
        executor = SingleThreadedExecutor()
    executor.add_node(node)
    if index == 0:
        while pub.get_subscription_count() == 0:
            time.sleep(0.01)
        time.sleep(1.0)
        first = JointState(name=NAMES, position=[0.0] * len(NAMES))
        from rclpy.serialization import serialize_message
        pub.publish(serialize_message(first) if style == "fast" else first)
    deadline = time.monotonic() + 120
    while not state["done"] and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)


if __name__ == "__main__":
    main()
