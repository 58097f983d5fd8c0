"""ftc_core.analysis.runs (bag <-> arrays, summary, compare) and ftc_core.analysis.figures, on real simulator data."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import CONFIG

from ftc_core.analysis.tuning import load_tuning_run
from ftc_core.graph import topics as T
from ftc_core.graph.cdr import serialize_clock, serialize_joint_state
from ftc_core.parameters.schema import parse_yaml
from ftc_core.scheme.parameter_set import parse_parameters
from ftc_core.recording.codec import serialize
from ftc_core.recording.reader import BagReader, TopicNotFoundError
from ftc_core.analysis.runs import (
    RunData,
    compare,
    load_run,
    parameters_text,
    summary,
    write_run_bag,
)
from ftc_core.recording.bag_writer import BagWriter
from ftc_core.scheme.simulation import simulate

# A short scenario that detects: the fault at 2 s, armed at 1.9 s (after the start-up transient of
# P), thresholds low enough for the 3.5 s run (detection at 2.808 s, comparison alarm at 3.247 s).
SCENARIO = {"/**": {"duration": 3.5}, "plant_sim": {"fault_time": 2.0},
            "diagnoser": {"arm_time": 1.9, "threshold": 0.005, "raw_threshold": 0.5}}
STEP_ARRAYS = ("t", "stamp_ns", "x", "y", "x0", "xhat", "dhat", "nn", "fault_nn", "e0", "weight_norms",
               "P", "P_th", "flag", "P_raw", "P_raw_th", "raw_flag", "u", "window", "armed")


@pytest.fixture(scope="module")
def scenario():
    """(parameter file text, ParameterSet) of the short scenario."""
    doc = parse_yaml((CONFIG / "practical.yaml").read_text())
    for section, values in SCENARIO.items():
        doc[section]["ros__parameters"].update(values)
    text = yaml.safe_dump(doc, sort_keys=False)
    return text, parse_parameters(parse_yaml(text), text)


@pytest.fixture(scope="module")
def sim(scenario):
    return simulate(scenario[1])


@pytest.fixture(scope="module")
def run(sim, scenario):
    return RunData.from_sim(sim, params=scenario[1])


@pytest.fixture(scope="module")
def run_no_ftc(scenario):
    return RunData.from_sim(simulate(scenario[1], ftc=False), params=scenario[1])


def write_by_hand(path: Path, run: RunData, params_text: str | None, *, omit=(), short: dict | None = None,
                  chunk_size: int = 1 << 19) -> Path:
    """A recording written straight with BagWriter, independently of runs.write_run_bag: the topics,
    types and entry names of ftc_core.graph.topics, stamps = t, the parameters in the ftc_ros record.
    ``omit``: topics not written; ``short``: {topic: steps} written only for the first steps."""
    short = short or {}
    n = run.order
    meta = {"ftc_ros": {"parameters": params_text}} if params_text else None
    with BagWriter(path, metadata=meta, chunk_size=chunk_size, flush_interval=None) as w:
        for topic in T.GRAPH:
            if topic.name not in omit and topic.name not in (T.DIAGNOSTICS, T.OBSERVER_MODE, T.CONTROLLER_LAW):
                w.add_topic(topic.name, topic.type, [T.qos_for(topic.qos, True)])
        t_ns = [int(round(t * 1e9)) for t in run.t]
        if T.PLANT_FAULT not in omit:
            w.write(T.PLANT_FAULT, serialize(T.BOOL, {"data": False}), t_ns[0])
        for k, ns in enumerate(t_ns):
            if T.PLANT_FAULT not in omit and run.t[k] == run.fault_time:
                w.write(T.PLANT_FAULT, serialize(T.BOOL, {"data": True}), ns)
            est = ([run.x0[k]] + list(run.xhat[k]) + list(run.dhat[k]) + list(run.nn[k])
                   + [run.fault_nn[k], run.e0[k]] + list(run.weight_norms[k]))
            ev = [run.P[k], run.P_th[k], float(run.flag[k]), run.P_raw[k], run.P_raw_th[k],
                  float(run.raw_flag[k]), run.e0[k], run.window[k], float(run.t[k] >= run.arm_time)]
            messages = {
                T.CLOCK: serialize_clock(ns),
                T.PLANT_STATE: serialize_joint_state(ns, T.state_names(n), run.x[k]),
                T.MEASUREMENT: serialize_joint_state(ns, ["y"], [run.y[k]]),
                T.ESTIMATE: serialize_joint_state(ns, T.estimate_names(n), est),
                T.EVALUATION: serialize_joint_state(ns, list(T.EVALUATION_NAMES), ev),
                T.COMMAND: serialize("sensor_msgs/msg/JointState", {
                    "header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}},
                    "name": ["u"], "effort": [run.u[k]]}),
            }
            for topic, data in messages.items():
                if topic not in omit and k < short.get(topic, len(t_ns)):
                    w.write(topic, data, ns)
    return w.mcap_path


def assert_same(a: RunData, b: RunData) -> None:
    for name in STEP_ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for name in ("fault_time", "detection_time", "raw_detection_time", "arm_time", "dt"):
        assert getattr(a, name) == getattr(b, name) or (math.isnan(getattr(a, name))
                                                        and math.isnan(getattr(b, name))), name


# --- RunData.from_sim and summary -----------------------------------------------------------------

def test_from_sim_matches_series_and_summary(sim, run):
    s = sim.series
    assert run.steps == sim.steps == 3500 and run.order == 3
    np.testing.assert_array_equal(run.xhat, s["xhat"][:, 0])
    np.testing.assert_array_equal(run.u, s["u"][:, 0])
    assert run.fault_time == 2.0 and run.arm_time == 1.9
    assert run.detection_time == pytest.approx(2.808) and run.detection_time == run.t[np.argmax(run.flag)]
    assert math.isfinite(run.raw_detection_time)
    assert summary(run, wall_s=sim.wall_s) == sim.summary()


def test_parameters_text_round_trip(scenario):
    params = scenario[1]
    for p in (params, params.with_overrides(node="observer", state_bound=1e5),
              params.with_overrides(threshold=1e-7, dt=5e-4)):
        text = parameters_text(p)
        assert parse_parameters(parse_yaml(text)).nodes == p.nodes


# --- bags -----------------------------------------------------------------------------------------

def test_load_run_of_a_recorded_bag_equals_the_simulation(tmp_path, sim, run, scenario):
    path = write_by_hand(tmp_path / "run", run, scenario[0])       # a bag directory
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = load_run(path)
    assert_same(run, back)
    diff = compare(run, back)
    assert diff["max"] == 0.0 and diff["same_steps"] and diff["detection_agrees"] and diff["raw_detection_agrees"]
    assert back.params is not None and back.params.nodes == scenario[1].nodes
    assert not back.truncated and back.path.endswith("run_0.mcap")
    expected = sim.summary()
    got = summary(back)
    assert {k: v for k, v in got.items() if k != "wall_s"} == {k: v for k, v in expected.items() if k != "wall_s"}


def test_write_run_bag_round_trip(tmp_path, sim, run, scenario):
    path = write_run_bag(tmp_path / "run.mcap", run)               # parameters_text(run.params)
    reader = BagReader(path)
    n = run.order
    assert reader.topics[T.COMMAND][0] == T.JOINT_STATE and reader.topics[T.PLANT_FAULT][0] == T.BOOL
    assert reader.topics[T.PLANT_FAULT][1][0].durability == "transient_local"
    assert reader.counts[T.ESTIMATE] == run.steps and reader.counts[T.FAULT_DETECTED] == 2
    _, names, _, _, effort = reader.joint_states(T.COMMAND)
    assert names == ["u"] and np.array_equal(effort[:, 0], run.u)
    assert reader.joint_states(T.ESTIMATE)[1] == T.estimate_names(n)
    assert reader.joint_states(T.EVALUATION)[1] == list(T.EVALUATION_NAMES)
    back = load_run(path)
    assert_same(run, back)
    assert compare(run, back)["max"] == 0.0
    assert back.params.nodes == scenario[1].nodes
    assert summary(back, wall_s=sim.wall_s) == sim.summary()
    # and the hand-written bag reads the same as write_run_bag's
    assert_same(back, load_run(write_by_hand(tmp_path / "hand.mcap", run, scenario[0])))


def test_truncated_bag_warns_and_keeps_the_complete_steps(tmp_path, run, scenario):
    full = write_run_bag(tmp_path / "full.mcap", run, scenario[0], chunk_size=1 << 15)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])                         # mid-file, as after a SIGKILL
    with pytest.warns(UserWarning, match="unfinished"):
        part = load_run(cut)
    assert part.truncated and 100 < part.steps < run.steps
    assert compare(run, part)["max"] == 0.0 and compare(run, part)["common_steps"] == part.steps
    head = run.select(slice(0, part.steps))
    for name in STEP_ARRAYS:
        np.testing.assert_array_equal(getattr(head, name), getattr(part, name), err_msg=name)
    assert part.params.nodes == scenario[1].nodes
    assert part.fault_time == (2.0 if part.t[-1] >= 2.0 else math.inf)


def test_steps_on_only_some_topics_are_dropped_with_a_warning(tmp_path, run, scenario):
    path = write_by_hand(tmp_path / "short.mcap", run, scenario[0], short={T.COMMAND: run.steps - 25})
    with pytest.warns(UserWarning, match=r"dropped 25 steps .* kept the 3475 .*/ftc/controller/command 3475\)"):
        back = load_run(path)
    assert back.steps == run.steps - 25
    assert_same(run.select(slice(0, run.steps - 25)), back)
    diff = compare(run, back)
    assert diff["max"] == 0.0 and diff["common_steps"] == back.steps and not diff["same_steps"]
    # the tuner's reader aligns the same way (the same warning, the same steps)
    with pytest.warns(UserWarning, match=r"dropped 25 steps .* kept the 3475 .*/ftc/controller/command 3475\)"):
        tuned = load_tuning_run(path)
    np.testing.assert_array_equal(tuned.t, back.t)
    np.testing.assert_array_equal(tuned.e0, back.e0)
    np.testing.assert_array_equal(tuned.u, back.u)


def test_missing_command_topic_is_a_one_line_error(tmp_path, run, scenario):
    path = write_by_hand(tmp_path / "nocmd.mcap", run, scenario[0], omit=(T.COMMAND,))
    with pytest.raises(TopicNotFoundError) as info:
        load_run(path)
    message = str(info.value)
    assert "\n" not in message and "'/ftc/controller/command'" in message and str(path) in message


def test_missing_fault_topic_warns_and_means_no_fault(tmp_path, run, scenario):
    path = write_by_hand(tmp_path / "nofault.mcap", run, scenario[0], omit=(T.PLANT_FAULT,))
    with pytest.warns(UserWarning, match="/ftc/plant/fault"):
        back = load_run(path)
    assert back.fault_time == math.inf and summary(back)["false_alarm"]


def test_compare_reports_differences(run):
    other = run.select(slice(None))
    other.u = run.u + 1e-3
    other.flag = np.concatenate([[False], run.flag[:-1]])
    diff = compare(run, other)
    assert diff["u"] == pytest.approx(1e-3) and diff["x"] == 0.0 and diff["max"] == diff["u"]
    assert not diff["detection_agrees"]
    assert diff["detection_stamp_b"] - diff["detection_stamp_a"] == 1_000_000


# --- figures --------------------------------------------------------------------------------------

def test_write_figures(tmp_path, run, run_no_ftc):
    from ftc_core.analysis.figures import write_figures
    paths = write_figures(tmp_path / "figs", run, run_no_ftc)
    names = [p.name for p in paths]
    assert names == ["fig01-04_states_ftc.png", "fig05-08_states_no_ftc.png", "fig09_evaluation.png",
                     "fig10_weights.png", "fig11_fault_weights.png", "fig12_control.png",
                     "fig16_comparison_detector.png"]
    for p in paths:
        assert p.stat().st_size > 10_000 and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(write_figures(tmp_path / "only", run)) == 6


def test_envelope_keeps_the_extremes():
    from ftc_core.analysis.figures import envelope
    t = np.arange(40_000) * 1e-3
    y = np.sin(500 * t) + 0.01 * t
    y[12_345] = 7.0
    y[30_000:30_010] = np.nan
    te, ye = envelope(t, y)
    assert te.size <= 4000 and np.all(np.diff(te) >= 0)
    assert np.nanmax(ye) == 7.0 and np.nanmin(ye) == np.nanmin(y)
    assert envelope(t[:5000], y[:5000])[0].size == 5000
