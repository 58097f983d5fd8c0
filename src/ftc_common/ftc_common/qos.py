"""rclpy QoS profiles from the ROS-free descriptions in ftc_core (one definition for nodes and bags)."""

from __future__ import annotations

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from ftc_core.graph.qos import INFINITE
from ftc_core.graph.qos import QosProfile as BagQos
from ftc_core.graph.topics import qos_for

_HISTORY = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL,
            "system_default": HistoryPolicy.SYSTEM_DEFAULT}
_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT,
                "system_default": ReliabilityPolicy.SYSTEM_DEFAULT}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL,
               "system_default": DurabilityPolicy.SYSTEM_DEFAULT}
_LIVELINESS = {"automatic": LivelinessPolicy.AUTOMATIC, "manual_by_topic": LivelinessPolicy.MANUAL_BY_TOPIC,
               "system_default": LivelinessPolicy.SYSTEM_DEFAULT}


def _duration(ns: int) -> Duration:
    return Duration(nanoseconds=0) if ns >= INFINITE else Duration(nanoseconds=ns)


def to_rclpy(q: BagQos) -> QoSProfile:
    """An rclpy QoSProfile equal to the description (infinite durations stay unset)."""
    profile = QoSProfile(history=_HISTORY[q.history], depth=q.depth, reliability=_RELIABILITY[q.reliability],
                         durability=_DURABILITY[q.durability], liveliness=_LIVELINESS[q.liveliness])
    if q.deadline < INFINITE:
        profile.deadline = _duration(q.deadline)
    if q.lifespan < INFINITE:
        profile.lifespan = _duration(q.lifespan)
    if q.liveliness_lease_duration < INFINITE:
        profile.liveliness_lease_duration = _duration(q.liveliness_lease_duration)
    return profile


def _name(value, table) -> str:
    for key, enum in table.items():
        if enum == value:
            return key
    return "unknown"


_DDS_INFINITE_NS = 0x7FFFFFFF * 1_000_000_000    # what the graph reports for an unset duration (Fast DDS)


def _ns(duration) -> int:
    ns = duration.nanoseconds
    return INFINITE if ns == 0 or ns >= _DDS_INFINITE_NS else ns


def from_rclpy(profile: QoSProfile) -> BagQos:
    """The description of an rclpy profile (as reported by get_publishers_info_by_topic), for bag metadata."""
    return BagQos(history=_name(profile.history, _HISTORY), depth=profile.depth,
                  reliability=_name(profile.reliability, _RELIABILITY),
                  durability=_name(profile.durability, _DURABILITY),
                  deadline=_ns(profile.deadline), lifespan=_ns(profile.lifespan),
                  liveliness=_name(profile.liveliness, _LIVELINESS),
                  liveliness_lease_duration=_ns(profile.liveliness_lease_duration),
                  avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def graph_qos(kind: str, lockstep: bool) -> QoSProfile:
    """The rclpy profile of one kind of graph topic ('loop', 'latched', 'clock', 'diagnostics')."""
    return to_rclpy(qos_for(kind, lockstep))
