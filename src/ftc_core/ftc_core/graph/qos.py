"""The QoS profiles of the graph's topics, as plain data (no rclpy): what a publisher offers and what
a bag records in ``offered_qos_profiles``. ftc_common.qos turns them into rclpy profiles."""

from __future__ import annotations

from dataclasses import dataclass

#: RMW_DURATION_INFINITE = {sec: 9223372036, nsec: 854775807}, i.e. INT64_MAX nanoseconds.
INFINITE = 2**63 - 1
# Foxy-era "infinite" values of Fast DDS / Connext; rosbag2 reads them as infinite too.
FOXY_INFINITE = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF)}

# rmw enum values (rmw/types.h) <-> the strings of rmw_qos_*_to_str, as rosbag2 >= v9 stores them.
POLICIES: dict[str, dict[int, str]] = {
    "history": {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"},
    "reliability": {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown",
                    4: "best_available"},
    "durability": {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown",
                   4: "best_available"},
    "liveliness": {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown",
                   5: "best_available"},
}
DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


@dataclass(frozen=True)
class QosProfile:
    """A publisher's offered QoS, as rosbag2 records it. Durations in ns; INFINITE is what the
    ROS graph reports for "unspecified" deadline/lifespan/lease and what a recorded bag contains."""

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline: int = INFINITE
    lifespan: int = INFINITE
    liveliness: str = "automatic"
    liveliness_lease_duration: int = INFINITE
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for name, values in POLICIES.items():
            if getattr(self, name) not in values.values():
                raise ValueError(f"QoS {name}={getattr(self, name)!r}: expected one of "
                                 f"{sorted(values.values())}")
        for name in DURATIONS:
            if not 0 <= getattr(self, name) <= INFINITE:
                raise ValueError(f"QoS {name}={getattr(self, name)!r}: expected 0..INFINITE ns")
        if self.depth < 0:
            raise ValueError(f"QoS depth={self.depth}: expected >= 0")



#: Loop topics: reliable, keep_last 1000 (deep enough that lockstep never drops), volatile.
LOOP_QOS = QosProfile(depth=1000)
#: Latched status (/ftc/fault_detected, /ftc/plant/fault): reliable + transient_local, depth 1.
LATCHED_QOS = QosProfile(depth=1, durability="transient_local")
#: What the /clock publisher offers: reliable keep_last 10 (compatible with any subscriber) ...
CLOCK_QOS = QosProfile(depth=10)
#: ... while rclpy's TimeSource subscribes best effort, depth 1.
CLOCK_SUBSCRIPTION_QOS = QosProfile(depth=1, reliability="best_effort")
#: /diagnostics: reliable keep_last 100, volatile.
DIAGNOSTICS_QOS = QosProfile(depth=100)

