"""``offered_qos_profiles``: the YAML text rosbag2 (Jazzy, metadata v9) keeps per channel, written and
parsed."""

from __future__ import annotations

from typing import Any, Iterable, Mapping, Sequence

from ftc_core.graph.qos import DURATIONS, FOXY_INFINITE, INFINITE, POLICIES, QosProfile
from ftc_core.parameters.safe_yaml import load_bounded


def _duration_yaml(ns: int, indent: str) -> str:
    sec, nsec = divmod(ns, 1_000_000_000)
    return f"\n{indent}  sec: {sec}\n{indent}  nsec: {nsec}"


def offered_qos_yaml(profiles: Iterable[QosProfile] | QosProfile) -> str:
    """The ``offered_qos_profiles`` text rosbag2 (Jazzy, metadata v9) puts in channel metadata:
    ``YAML::Dump`` of a sequence of maps, policies as strings, no trailing newline; ``[]`` if empty.
    """
    if isinstance(profiles, QosProfile):
        profiles = [profiles]
    items = []
    for p in profiles:
        b = "false" if not p.avoid_ros_namespace_conventions else "true"
        items.append(
            f"- history: {p.history}\n  depth: {p.depth}\n  reliability: {p.reliability}\n"
            f"  durability: {p.durability}\n  deadline:{_duration_yaml(p.deadline, '  ')}\n"
            f"  lifespan:{_duration_yaml(p.lifespan, '  ')}\n  liveliness: {p.liveliness}\n"
            f"  liveliness_lease_duration:{_duration_yaml(p.liveliness_lease_duration, '  ')}\n"
            f"  avoid_ros_namespace_conventions: {b}")
    return "\n".join(items) if items else "[]"


def _policy(name: str, value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise ValueError(f"QoS {name}: unexpected value {value!r}")
    if isinstance(value, int):  # metadata <= v8
        return POLICIES[name].get(value, "unknown")
    return value if value in POLICIES[name].values() else "unknown"


def _duration_ns(value: Any) -> int:
    sec, nsec = int(value["sec"]), int(value["nsec"])
    if (sec, nsec) in FOXY_INFINITE:
        return INFINITE
    return min(sec * 1_000_000_000 + nsec, INFINITE)


def parse_offered_qos(text: str | Sequence[Mapping[str, Any]] | None) -> list[QosProfile]:
    """Inverse of :func:`offered_qos_yaml`; also reads the integer enums of metadata <= v8."""
    if not text:
        return []
    items = load_bounded(text) if isinstance(text, str) else text
    if items is None:
        return []
    if not isinstance(items, list):
        raise ValueError(f"offered_qos_profiles: expected a YAML list, got {type(items).__name__}")
    out = []
    for it in items:
        kw: dict[str, Any] = {n: _policy(n, it[n]) for n in POLICIES if n in it}
        kw.update({n: _duration_ns(it[n]) for n in DURATIONS if n in it})
        if "depth" in it:
            kw["depth"] = int(it["depth"])
        if "avoid_ros_namespace_conventions" in it:
            kw["avoid_ros_namespace_conventions"] = bool(it["avoid_ros_namespace_conventions"])
        out.append(QosProfile(**kw))
    return out

