"""A stand-in for `ros2 topic echo TOPIC --once` (Jazzy), for machines without the ROS 2 CLI.

It does what the CLI does by default: finds the topic's type on the graph, starts from the
sensor_data profile, asks for reliable only if every publisher offers it and for transient_local only
if every publisher offers it (so a late subscriber gets a latched sample), and prints the first
message as YAML followed by `---`.

    python tests/graph/topic_echo.py TOPIC [--timeout S]
"""

from __future__ import annotations

import argparse
import copy
import importlib
import sys
import time

import rclpy
import yaml
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy, qos_profile_sensor_data


def as_plain(value):
    """A message as nested dicts in field order, the way the CLI prints it."""
    if hasattr(value, "get_fields_and_field_types"):
        return {name: as_plain(getattr(value, name)) for name in value.get_fields_and_field_types()}
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        return [as_plain(v) for v in value]
    return value


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("topic")
    ap.add_argument("--timeout", type=float, default=10.0)
    args = ap.parse_args()
    rclpy.init()
    node = rclpy.create_node("topic_echo_stand_in")
    deadline = time.monotonic() + args.timeout
    publishers = []
    while not publishers and time.monotonic() < deadline:        # wait for discovery
        publishers = node.get_publishers_info_by_topic(args.topic)
        time.sleep(0.05)
    if not publishers:
        print(f"no publisher of {args.topic}", file=sys.stderr)
        return 1
    package, _, name = publishers[0].topic_type.partition("/msg/")
    msg_type = getattr(importlib.import_module(f"{package}.msg"), name)
    qos = copy.copy(qos_profile_sensor_data)
    if all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers):
        qos.reliability = ReliabilityPolicy.RELIABLE
    if all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers):
        qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
    got = []
    node.create_subscription(msg_type, args.topic, got.append, qos)
    while not got and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    if not got:
        print(f"nothing on {args.topic} within {args.timeout:g} s", file=sys.stderr)
        return 1
    print(yaml.safe_dump(as_plain(got[0]), sort_keys=False, default_flow_style=False).rstrip())
    print("---", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
