"""config/diagnostic_aggregator.yaml against the /diagnostics of a real run: every status name the nodes
publish is taken by exactly one analyzer, as the standard aggregator's GenericAnalyzer matches names
(regex: whole name; expected, name: equal; startswith; contains), and each analyzer takes one."""

from __future__ import annotations

import re

import pytest
import yaml
from conftest import CONFIG

from ftc_core.graph import topics
from ftc_core.recording.codec import deserialize
from ftc_core.recording.reader import BagReader

MATCH_KEYS = ("regex", "expected", "name", "startswith", "contains")
GENERIC_KEYS = {"type", "path", "timeout", "num_items", "discard_stale", "remove_prefix",
                "find_and_remove_prefix", *MATCH_KEYS}


def generic_analyzers(tree: dict, path: str = "") -> dict[str, dict]:
    """{'/ftc_ros/Loop/Observer': its parameters} of every GenericAnalyzer under a group's analyzers."""
    found = {}
    for key, spec in tree.items():
        if not isinstance(spec, dict):
            continue
        here = f"{path}/{spec['path']}"
        if spec["type"] == "diagnostic_aggregator/AnalyzerGroup":
            found.update(generic_analyzers(spec["analyzers"], here))
        else:
            assert spec["type"] == "diagnostic_aggregator/GenericAnalyzer", key
            assert set(spec) <= GENERIC_KEYS, f"{key}: unknown keys {set(spec) - GENERIC_KEYS}"
            found[here] = spec
    return found


def matches(spec: dict, name: str) -> bool:
    return (any(re.fullmatch(r, name) for r in spec.get("regex", []))
            or name in spec.get("expected", []) or name in spec.get("name", [])
            or any(name.startswith(s) for s in spec.get("startswith", []))
            or any(s in name for s in spec.get("contains", [])))


@pytest.fixture(scope="module")
def analyzers():
    doc = yaml.safe_load((CONFIG / "diagnostic_aggregator.yaml").read_text())
    params = doc["analyzers"]["ros__parameters"]
    return generic_analyzers(params, f"/{params['path']}")


@pytest.fixture(scope="module")
def status_names(snapshot_run):
    """The status names on /diagnostics of a short run with the recorder and the snapshot node."""
    reader = BagReader(snapshot_run[0] / "ftc")
    return {status.name for _, _, data in reader.messages([topics.DIAGNOSTICS])
            for status in deserialize(topics.topic(topics.DIAGNOSTICS).type, data).status}


def test_every_published_status_has_exactly_one_analyzer(analyzers, status_names):
    assert status_names >= {"plant_sim", "observer", "diagnoser", "controller", "recorder", "snapshot"}
    for name in status_names:
        taken_by = [path for path, spec in analyzers.items() if matches(spec, name)]
        assert len(taken_by) == 1, f"status {name!r} is taken by {taken_by}"


def test_every_analyzer_takes_a_node(analyzers, status_names):
    from ftc_bag.player_node import NODE_NAME as PLAYER  # the player is not in that run
    names = status_names | {PLAYER}
    for path, spec in analyzers.items():
        assert any(spec.get(key) for key in MATCH_KEYS), f"{path}: no way of matching"
        assert any(matches(spec, name) for name in names), f"{path} takes none of {sorted(names)}"


def test_a_status_of_another_name_would_be_caught(analyzers):
    """The check can fail: a renamed node is taken by no analyzer."""
    assert not any(matches(spec, "plant") for spec in analyzers.values())
    assert not any(matches(spec, "ns/observer") for spec in analyzers.values())
