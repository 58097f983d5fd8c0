"""Who wrote a recording's loop topics: the recorder lists, in the bag's ``ftc_ros_writers`` record, every
node it saw writing each loop topic during the run. A node other than the topic's one expected writer
(another graph's, or any other program's) may have sent messages that the loop took as its own: rclpy
cannot tell the writer of a message, so a reader of the bag is told at the level of the run."""

from __future__ import annotations

from collections.abc import Mapping

from ftc_core.graph import topics

WRITERS_RECORD = "ftc_ros_writers"


def foreign_writers(metadata: Mapping[str, Mapping[str, str]], loop_nodes) -> dict[str, list[str]]:
    """Loop topic -> the writers besides its expected one (topics.expected_writer), from a bag's
    metadata records; empty when there were none or the bag has no such record (an older recorder)."""
    record = metadata.get(WRITERS_RECORD, {})
    foreign = {}
    for topic, names in record.items():
        if topic not in topics.LOOP_TOPICS:
            continue
        others = sorted(set(names.split()) - {f"/{topics.expected_writer(topic, loop_nodes)}"})
        if others:
            foreign[topic] = others
    return foreign


def describe(path, foreign: Mapping[str, list[str]]) -> str:
    return (f"{path}: loop topics written by other nodes besides their one writer during the run "
            f"(their messages may have been used): "
            + "; ".join(f"{topic}: {', '.join(names)}" for topic, names in sorted(foreign.items())))
