"""How the events executor is driven (not a test; prints figures measured in this one run): a 3-node ring
in one process passing raw CDR, spun by a Python loop of spin_once (one callback per call, as
ftc_common.process does) and by spin_until_future_complete on a future that never completes (the
executor's own loop, 10 ms at a time, as it did before). CPU per loop is the process's
(time.process_time), so the figures hold on a shared machine better than the loops/s beside them.
Then the Python memory (tracemalloc) each way of spinning keeps per call of an idle executor: what made
every process's resident set grow at a steady rate when spin_until_future_complete was called 100 times
a second.

    python bench/executor_ring.py [--loops 20000]
"""

from __future__ import annotations

import argparse
import struct
import sys
import time
import tracemalloc
from pathlib import Path

import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import UInt64

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "graph"))
from rosgraph import domain_id  # noqa: E402

HOPS = 3
MESSAGE = b"\x00\x01\x00\x00" + struct.pack("<Q", 1)     # a std_msgs/UInt64 in CDR


def ring(style: str, loops: int) -> tuple[float, float]:
    """(loops/s, CPU seconds per loop) of one ring driven in `style` ('spin_once' or 'future')."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id(72, 81))
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    nodes = [Node(f"hop{i}", context=context) for i in range(HOPS)]
    publishers = [node.create_publisher(UInt64, f"ring/hop{i}", qos) for i, node in enumerate(nodes)]
    count = [0]

    def forward(i: int):
        def callback(_data: bytes) -> None:
            count[0] += i == 0
            if count[0] < loops:
                publishers[(i + 1) % HOPS].publish(MESSAGE)
        return callback

    for i, node in enumerate(nodes):
        node.create_subscription(UInt64, f"ring/hop{(i - 1) % HOPS}", forward(i), qos, raw=True)
    executor = EventsExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    for _ in range(10):                          # matching
        executor.spin_once(timeout_sec=0.05)
    never = Future()
    start, cpu = time.perf_counter(), time.process_time()
    publishers[0].publish(MESSAGE)
    while count[0] < loops and time.perf_counter() - start < 60:
        if style == "spin_once":
            executor.spin_once(timeout_sec=0.1)
        else:
            executor.spin_until_future_complete(never, timeout_sec=0.01)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    executor.shutdown()
    rclpy.shutdown(context=context)
    return count[0] / wall, cpu / max(count[0], 1)


def kept_per_call(calls: int) -> dict[str, float]:
    """Bytes of Python memory still allocated after `calls` calls of each way of spinning an idle executor
    (one node, no traffic, no timers), per call."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id(72, 81))
    node = Node("idle", context=context)
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    never = Future()
    ways = {"spin_once(timeout_sec=0)": lambda: executor.spin_once(timeout_sec=0.0),
            "spin_until_future_complete(never, timeout_sec=0)":
                lambda: executor.spin_until_future_complete(never, timeout_sec=0.0)}
    kept = {}
    for name, spin in ways.items():
        for _ in range(100):                      # first calls: caches filled
            spin()
        tracemalloc.start()
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(calls):
            spin()
        kept[name] = (tracemalloc.get_traced_memory()[0] - before) / calls
        tracemalloc.stop()
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=context)
    return kept


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--loops", type=int, default=20000)
    ap.add_argument("--calls", type=int, default=20000, help="calls of each way of spinning, memory kept")
    args = ap.parse_args()
    for _ in range(2):                            # alternated, so that a change of load hits both
        for style in ("spin_once", "future"):
            rate, cpu = ring(style, args.loops)
            print(f"{style:9s}: {rate:7.0f} loops/s, {cpu * 1e6:5.1f} us CPU per loop "
                  f"({cpu * 1e6 / HOPS:4.1f} us per callback)")
    for name, size in kept_per_call(args.calls).items():
        print(f"{name}: {size:5.1f} bytes of Python memory kept per call ({args.calls} calls, idle executor)")


if __name__ == "__main__":
    main()
