"""The inputs a run's nodes refused, read back from the /diagnostics a bag holds (no ROS): each node
reports `rejected <topic>:<reason>` = count, a count that only grows, so a node's largest is its total.

A run whose inputs were refused for their stamps (`stamp`, `old`, `future`, `duplicate`: a foreign
/clock writer's time, or a foreign writer's steps) may have stepped on other inputs than its own: its
summary says so rather than reporting the figures as if nothing happened."""

from __future__ import annotations

from ftc_core.graph import topics

#: The reasons of a refusal for the time a message claims (ftc_common.node).
STAMP_REASONS = ("stamp", "old", "future", "duplicate")
_PREFIX = "rejected "


def rejected_inputs(reader) -> dict[str, dict[str, int]]:
    """{node: {'<topic>:<reason>': count}} of a BagReader's /diagnostics (empty without the topic)."""
    from ftc_core.recording.codec import deserialize

    if topics.DIAGNOSTICS not in reader.topics:
        return {}
    found: dict[str, dict[str, int]] = {}
    for _, _, data in reader.messages([topics.DIAGNOSTICS]):
        try:
            statuses = deserialize("diagnostic_msgs/msg/DiagnosticArray", data).status
        except Exception:  # noqa: BLE001 - a message that does not decode says nothing of rejections
            continue
        for status in statuses:
            for kv in status.values:
                if kv.key.startswith(_PREFIX):
                    try:
                        count = int(kv.value)
                    except ValueError:
                        continue
                    node = found.setdefault(status.name, {})
                    key = kv.key[len(_PREFIX):]
                    node[key] = max(node.get(key, 0), count)
    return found


def refused_for_stamps(rejected: dict[str, dict[str, int]]) -> dict[str, dict[str, int]]:
    """The part of `rejected` refused for the time the messages claimed."""
    stamps = {node: {k: n for k, n in found.items() if k.rsplit(":", 1)[-1] in STAMP_REASONS}
              for node, found in rejected.items()}
    return {node: found for node, found in stamps.items() if found}


def describe(refused: dict[str, dict[str, int]]) -> str:
    return ("inputs refused for their stamps (a foreign writer or /clock? the figures may not be this run's "
            "own): " + "; ".join(f"{node} {', '.join(f'{k} = {n}' for k, n in sorted(found.items()))}"
                                 for node, found in sorted(refused.items())))
