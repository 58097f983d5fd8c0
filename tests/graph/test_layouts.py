"""The PlotJuggler and Foxglove layouts in layouts/ against a real recording of the graph: every curve
and message path names a topic, field or entry that the recording has, so the layouts cannot drift
from the topics.

The series names follow each tool's conventions: PlotJuggler names a JointState entry by its `name`
(`/topic/<name>/position`), a DiagnosticStatus value by hardware id and status name
(`/diagnostics/<hardware_id>/<name>/level`) and any other field by its path (`/topic/data`);
Foxglove message paths index arrays (`/topic.position[2]`) and filter them
(`/diagnostics.status[:]{name=="observer"}.level`).
"""

from __future__ import annotations

import json
import re
from xml.etree import ElementTree

import pytest
from conftest import REPO

from ftc_core.graph import topics
from ftc_core.recording.codec import deserialize
from ftc_core.recording.reader import BagReader

LAYOUTS = REPO / "layouts"
PLOTJUGGLER = ("plotjuggler_recording.xml", "plotjuggler_live.xml")


@pytest.fixture(scope="module")
def bag(snapshot_run):
    """The bag of a short lockstep run through the graph (detects a fault)."""
    return snapshot_run[0] / "ftc"


@pytest.fixture(scope="module")
def recording(bag):
    """{topic: [decoded messages]} of that run."""
    reader = BagReader(bag)
    messages: dict[str, list] = {}
    for topic, _, data in reader.messages():
        messages.setdefault(topic, []).append(deserialize(reader.topics[topic][0], data))
    return messages


def _fields(prefix: str, msg) -> set[str]:
    """PlotJuggler's generic names of a message's scalar fields: /topic/field/subfield."""
    slots = getattr(type(msg), "__slots__", None)
    if slots is None:
        return {prefix}
    names: set[str] = set()
    for slot in slots:
        names |= _fields(f"{prefix}/{slot}", getattr(msg, slot))
    return names


def plotjuggler_series(messages: dict[str, list]) -> set[str]:
    """Every series PlotJuggler's ROS 2 parser makes of these messages."""
    series: set[str] = set()
    for topic, msgs in messages.items():
        for msg in msgs:
            if topic == topics.DIAGNOSTICS:
                for status in msg.status:
                    base = f"{topic}/{status.hardware_id}/{status.name}" if status.hardware_id \
                        else f"{topic}/{status.name}"
                    series |= {f"{base}/level", f"{base}/message"} | {f"{base}/{kv.key}" for kv in status.values}
            elif hasattr(msg, "name") and hasattr(msg, "effort"):    # JointState: entries by name
                for field in ("position", "velocity", "effort"):
                    values = getattr(msg, field)
                    series |= {f"{topic}/{name}/{field}" for name in msg.name[:len(values)]}
            else:
                series |= _fields(topic, msg)
    return series


def plotjuggler_curves(filename: str) -> list[str]:
    root = ElementTree.parse(LAYOUTS / filename).getroot()
    return [curve.get("name") for curve in root.iter("curve")]


_STEP = re.compile(r'\.(\w+)|\[(\d+|:)\]|\{(\w+)==("[^"]*"|[\d.]+)\}')


def foxglove_values(messages: dict[str, list], path: str) -> tuple[list, str | None]:
    """(the values `path` selects over every message of its topic, the JointState entry name it
    indexes, if it does). A path that does not parse to the end raises AssertionError."""
    topic = max((t for t in messages if path.startswith(t) and path[len(t):len(t) + 1] in (".", "")),
                key=len, default=None)
    assert topic is not None, f"{path}: no recorded topic"
    rest, steps = path[len(topic):], []
    while rest:
        match = _STEP.match(rest)
        assert match, f"{path}: cannot parse {rest!r}"
        steps.append(match.groups())
        rest = rest[match.end():]
    values, entry = [], None
    for msg in messages[topic]:
        current = [msg]
        for field, index, key, wanted in steps:
            if field:
                current = [getattr(obj, field) for obj in current if hasattr(obj, field)]
            elif index == ":":
                current = [item for obj in current for item in obj]
            elif index is not None:
                i = int(index)
                current = [obj[i] for obj in current if len(obj) > i]
                if hasattr(msg, "name") and len(msg.name) > i:
                    entry = msg.name[i]
            else:
                current = [obj for obj in current if str(getattr(obj, key, None)) == wanted.strip('"')]
        values += current
    return values, entry


def foxglove_paths(layout: dict) -> list[dict]:
    return [p for config in layout["configById"].values() for p in config.get("paths", [])]


@pytest.mark.parametrize("filename", PLOTJUGGLER)
def test_plotjuggler_curves_are_series_of_a_recording(recording, filename):
    series = plotjuggler_series(recording)
    curves = plotjuggler_curves(filename)
    assert len(curves) >= 12
    missing = [c for c in curves if c not in series]
    assert not missing, f"{filename}: no such series in the recording: {missing}"


def test_plotjuggler_layouts_show_the_same_panels():
    assert plotjuggler_curves(PLOTJUGGLER[0]) == plotjuggler_curves(PLOTJUGGLER[1])


def test_plotjuggler_live_layout_subscribes_to_every_topic_it_plots():
    root = ElementTree.parse(LAYOUTS / "plotjuggler_live.xml").getroot()
    subscribed = {t.get("name") for t in root.iter("topic")}
    plotted = {next(t for t in (x.name for x in topics.GRAPH) if c.startswith(t + "/"))
               for c in plotjuggler_curves("plotjuggler_live.xml")}
    assert plotted <= subscribed, plotted - subscribed


def test_foxglove_paths_select_recorded_values(recording):
    layout = json.loads((LAYOUTS / "foxglove.json").read_text())
    paths = foxglove_paths(layout)
    assert len(paths) >= 14
    for path in paths:
        values, entry = foxglove_values(recording, path["value"])
        assert values, f"{path['value']}: selects nothing in the recording"
        if entry is not None:      # an indexed JointState entry: the label says which one it is
            assert entry == path["label"], f"{path['value']} is {entry}, labelled {path['label']}"


def test_foxglove_layout_panels_exist_in_its_tree():
    layout = json.loads((LAYOUTS / "foxglove.json").read_text())

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])


def test_a_path_to_a_missing_entry_is_caught(recording):
    """The checks above can fail: a wrong index, a wrong status name and a wrong field are caught."""
    values, entry = foxglove_values(recording, "/ftc/observer/estimate.position[1]")
    assert entry == "xhat0" and values
    assert foxglove_values(recording, '/diagnostics.status[:]{name=="no_such_node"}.level')[0] == []
    with pytest.raises(AssertionError):
        foxglove_values(recording, "/ftc/no_such_topic.data")
    assert "/ftc/plant/state/x9/position" not in plotjuggler_series(recording)


def test_layout_figure_draws_every_curve_from_the_bag(bag, tmp_path):
    from ftc_core.analysis.layout_figure import draw, layout_panels, series_from_bag
    layout = LAYOUTS / PLOTJUGGLER[0]
    curves = {name for _, names in layout_panels(layout) for name, _ in names}
    series = series_from_bag(bag, curves)
    assert set(series) == curves
    t, flag = series["/ftc/fault_detected/data"]
    assert list(flag) == [0.0, 1.0] and 2.0 < t[1] < 3.5
    assert draw(bag, layout, tmp_path / "panels.png").stat().st_size > 10_000
