"""Parameters as ROS tools see them: descriptors (description, range, read-only), integers for
doubles, run-time changes checked then applied, and docs/parameters.md generated from the schema.

The graph tests start a real diagnoser (and recorder) process in a domain of its own and call its
parameter services through rclpy clients of the test's `Probe`. Needs the colcon workspace.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import CONFIG, REPO
from rosgraph import domain_id, executable, ros_env, start, stop

from ftc_core.cli import parameter_docs as docs
from ftc_core.parameters.constraints import constraints
from ftc_core.parameters.schema import NODES, SCHEMA, ParameterError, check_value, parse_yaml
from ftc_core.scheme.parameter_set import node_params, parse_parameters
from ftc_core.parameters.tools import PLAYER, TOOLS

rclpy = pytest.importorskip("rclpy")
from probe import Probe
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import DescribeParameters, GetParameters
from rclpy.parameter import Parameter

from ftc_common.node import LOOKAHEAD
from ftc_common.parameters import descriptor, doubles_from_integers, given_value

DOMAINS = (90, 101)         # shared with test_hardening (ids are claimed with a lock)
PRACTICAL = (CONFIG / "practical.yaml").read_text()


def every_entry():
    for node in NODES:
        for param in node_params(node):
            yield node, param
    for tool, params in TOOLS.items():
        for param in params:
            yield tool, param


# --- the schema's constraints as a descriptor says them ------------------------------------------

@pytest.mark.parametrize("node, param", list(every_entry()), ids=lambda x: x if isinstance(x, str) else x.name)
def test_a_range_holds_exactly_what_the_schema_accepts(node, param):
    """Its closed ends are accepted by the schema's check and the next value out is refused; an open
    bound is never in a range."""
    allowed = constraints(param, node)
    if param.positive:
        assert "> 0" in allowed.words
        with pytest.raises(ParameterError):
            check_value(param, 0.0 if param.type == "double" else [0.0], 3)
    if allowed.range is None:
        assert param.type not in ("double", "integer") or (param.min is None and param.max is None)
        return
    for end, outward in zip(allowed.range, (-math.inf, math.inf)):
        if math.isinf(end) or abs(end) >= 2 ** 63 - 1:
            continue
        check_value(param, end, 3)
        beyond = end + (1 if outward > 0 else -1) if param.type == "integer" else math.nextafter(end, outward)
        with pytest.raises(ParameterError):
            check_value(param, beyond, 3)


def test_descriptors_carry_range_read_only_and_words():
    diagnoser = {p.name: p for p in node_params("diagnoser")}
    dt = descriptor(diagnoser["dt"], "diagnoser")
    assert dt.read_only and dt.type == ParameterType.PARAMETER_DOUBLE
    assert [(r.from_value, r.to_value) for r in dt.floating_point_range] == [(1e-9, 0.1)]
    threshold = descriptor(diagnoser["threshold"], "diagnoser")
    assert not threshold.read_only and not threshold.floating_point_range
    assert threshold.additional_constraints == "> 0" and threshold.description == diagnoser["threshold"].description
    order = descriptor(diagnoser["order"], "diagnoser")
    assert [(r.from_value, r.to_value, r.step) for r in order.integer_range] == [(1, 10, 1)]
    kappa = descriptor(next(p for p in node_params("observer") if p.name == "kappa"), "observer")
    assert not kappa.floating_point_range and kappa.additional_constraints == \
        "every entry > 0; n + 1 entries (n = order)"


def test_the_player_lead_bound_is_the_nodes_lookahead():
    lead = next(p for p in PLAYER if p.name == "lead")
    assert (lead.min, lead.max) == (1, LOOKAHEAD - 1)


# --- integers for doubles: files strict, typed values taken as doubles ----------------------------

def test_a_file_writes_a_double_as_a_double_and_a_typed_integer_is_one():
    with pytest.raises(ParameterError, match="'diagnoser.window': expected a double, got the integer 1"):
        parse_parameters(parse_yaml(PRACTICAL.replace("    window: 1.0\n", "    window: 1\n")))
    params = parse_parameters(parse_yaml(PRACTICAL)).with_overrides(node="diagnoser", threshold=1)
    assert params["diagnoser"]["threshold"] == 1.0 and isinstance(params["diagnoser"]["threshold"], float)


def test_integers_become_the_doubles_they_are_declared_as():
    set_by_hand = [Parameter("threshold", value=1), Parameter("window", value=2.5),
                   Parameter("order", value=4), Parameter("loop_nodes", value=["diagnoser"])]
    converted = {p.name: p for p in doubles_from_integers("diagnoser", set_by_hand)}
    assert converted["threshold"].type_ == Parameter.Type.DOUBLE and converted["threshold"].value == 1.0
    assert converted["window"].value == 2.5
    assert converted["order"].type_ == Parameter.Type.INTEGER and converted["order"].value == 4
    kappa = next(p for p in node_params("observer") if p.name == "kappa")
    (as_array,) = doubles_from_integers("observer", [Parameter("kappa", value=[1, 2, 3, 4])])
    assert as_array.type_ == Parameter.Type.DOUBLE_ARRAY and list(as_array.value) == [1.0, 2.0, 3.0, 4.0]
    assert given_value(kappa, Parameter("kappa", value=[1, 2, 3, 4])) == [1.0, 2.0, 3.0, 4.0]
    assert given_value(kappa, Parameter("kappa", value="1, 2")) == "1, 2"       # left for the check to refuse


# --- the generated documentation ----------------------------------------------------------------

def test_docs_parameters_md_is_current():
    committed = (REPO / "docs" / "parameters.md").read_text()
    assert docs.COMMAND in committed.splitlines()[1]
    assert committed == docs.render(), f"docs/parameters.md is stale: run {docs.COMMAND}"


def test_docs_name_every_key_of_every_section():
    text = docs.render()
    sections = text.split("\n## ")[1:]
    tables = {s.splitlines()[0].split(" ")[0].strip("`()"): s for s in sections}
    for section, params in [*SCHEMA.items(), *TOOLS.items()]:
        body = tables["Shared" if section == "/**" else section]
        for param in params:
            assert f"| `{param.name}` |" in body, (section, param.name)


def test_the_docs_command_prints_the_file():
    out = subprocess.run([sys.executable, "-m", "ftc_core.cli.parameter_docs"], capture_output=True, text=True,
                         check=True, timeout=60).stdout
    assert out == docs.render()


# --- a real node over DDS -----------------------------------------------------------------------

@pytest.fixture
def domain(monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")   # read by rclpy.init of the probe
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    return domain_id(*DOMAINS)


def describe(probe: Probe, node: str, *names: str) -> dict:
    response = probe._call(node, "describe_parameters", DescribeParameters,
                           DescribeParameters.Request(names=list(names)))
    return {d.name: d for d in response.descriptors}


def get(probe: Probe, node: str, name: str):
    """(type, value) as the GetParameters service answers them."""
    (value,) = probe._call(node, "get_parameters", GetParameters, GetParameters.Request(names=[name])).values
    if value.type == ParameterType.PARAMETER_DOUBLE:
        return value.type, value.double_value
    if value.type == ParameterType.PARAMETER_INTEGER:
        return value.type, value.integer_value
    return value.type, None


def started(role: str, tmp_path: Path, env: dict, *args: str):
    exe = executable("ftc_bag" if role == "recorder" else f"ftc_{role}", f"{role}_node")
    return start([exe, "--ros-args", *args], env, log=tmp_path / f"{role}.log")


def test_the_diagnoser_describes_takes_integers_and_applies_checked_changes(tmp_path, domain):
    # an integer for a double at start-up (with no file: a file's diagnoser section outranks -p)
    proc = started("diagnoser", tmp_path, ros_env(domain), "-p", "threshold:=1")
    probe = Probe(domain)
    try:
        probe.watch_diagnostics()
        d = describe(probe, "diagnoser", "threshold", "dt", "order", "arm_time", "max_window", "window")
        spec = {p.name: p for p in node_params("diagnoser")}
        assert d["threshold"].description == spec["threshold"].description
        assert not d["threshold"].read_only and d["threshold"].additional_constraints == "> 0"
        assert d["threshold"].type == ParameterType.PARAMETER_DOUBLE
        assert [(r.from_value, r.to_value) for r in d["dt"].floating_point_range] == [(1e-9, 0.1)]
        assert d["dt"].read_only and d["max_window"].read_only
        assert [(r.from_value, r.to_value) for r in d["order"].integer_range] == [(1, 10)]
        assert [(r.from_value, r.to_value) for r in d["arm_time"].floating_point_range] == [(0.0, math.inf)]
        assert "<= max_window" in d["window"].additional_constraints
        assert get(probe, "diagnoser", "threshold") == (ParameterType.PARAMETER_DOUBLE, 1.0)

        (result,) = probe.set_parameters("diagnoser", threshold=2)            # an INTEGER at run time
        assert result.successful, result.reason
        assert get(probe, "diagnoser", "threshold") == (ParameterType.PARAMETER_DOUBLE, 2.0)

        for name, value, reason in [("threshold", -1.0, "parameter 'threshold': must be > 0, got -1.0"),
                                    ("window", 20, "parameter 'window': 20.0 exceeds max_window 10.0"),
                                    ("dt", 0.002, "read-only")]:
            (result,) = probe.set_parameters("diagnoser", **{name: value})
            assert not result.successful and reason in result.reason, (name, result.reason)
        assert get(probe, "diagnoser", "threshold") == (ParameterType.PARAMETER_DOUBLE, 2.0)
        assert get(probe, "diagnoser", "window") == (ParameterType.PARAMETER_DOUBLE, 1.0)

        (result,) = probe.set_parameters("diagnoser", window=3)               # valid, integer: applied
        assert result.successful, result.reason
        status = probe.wait(lambda: [s for s in probe.status("diagnoser") if s[2].get("window") == "3.0"],
                            15, "the diagnostics with window 3.0", [proc])
        assert status[-1][2]["P_th"] == "2.0"
        assert proc.poll() is None
    finally:
        probe.close()
        stop(proc)


def test_the_recorder_describes_its_parameters_and_takes_an_integer_for_a_double(tmp_path, domain):
    proc = started("recorder", tmp_path, ros_env(domain), "-p", f"output:={tmp_path / 'bag.mcap'}",
                   "-p", "discovery_period:=1")
    probe = Probe(domain)
    try:
        d = describe(probe, "recorder", "discovery_period", "compression", "end_time")
        assert all(x.read_only for x in d.values())
        assert d["discovery_period"].type == ParameterType.PARAMETER_DOUBLE
        assert d["discovery_period"].additional_constraints == "> 0"
        assert d["compression"].additional_constraints.startswith("one of: zstd, lz4, none")
        assert get(probe, "recorder", "discovery_period") == (ParameterType.PARAMETER_DOUBLE, 1.0)
        (result,) = probe.set_parameters("recorder", discovery_period=0.5)
        assert not result.successful and "read-only" in result.reason
    finally:
        probe.close()
        stop(proc)


def test_a_bad_tool_value_stops_it_with_the_schema_bound(tmp_path, domain):
    proc = subprocess.run([str(executable("ftc_bag", "recorder_node")), "--ros-args", "-p",
                           f"output:={tmp_path / 'bag.mcap'}", "-p", "discovery_period:=0"],
                          env=ros_env(domain), capture_output=True, text=True, timeout=30, check=False)
    assert proc.returncode == 2 and "discovery_period: must be > 0, got 0.0" in proc.stderr, proc.stderr
    assert proc.stderr.strip().count("\n") == 0, proc.stderr
