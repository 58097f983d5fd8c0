"""Offline tuning (ftc_core.analysis.tuning, ftc-tune), Monte Carlo bags (ftc-montecarlo) and the report
(ftc-report), on bags made here by the offline simulator and by a short graph run."""

from __future__ import annotations

import json
import math
import subprocess
import warnings

import numpy as np
import pytest
from conftest import CONFIG, console_script
from rosgraph import domain_id

from ftc_core.analysis import observer_replay, tuning
from ftc_core.analysis.montecarlo import draws
from ftc_core.graph import topics as T
from ftc_core.graph.cdr import serialize_joint_state
from ftc_core.parameters.schema import parse_yaml
from ftc_core.scheme.parameter_set import load_parameter_file, parse_parameters
from ftc_core.analysis.runs import RunData, load_run, parameters_text, write_run_bag
from ftc_core.recording.bag_writer import BagWriter
from ftc_core.scheme.plant import Scenario
from ftc_core.scheme.simulation import simulate

# Short runs: the start-up transient of P is over by 3.5 s (armed there), faults in [4, 4.5] s.
RUNS, SEED, FAULTS = 5, 7, (4.0, 4.5)


def short(**diagnoser):
    params = load_parameter_file(CONFIG / "practical.yaml").with_overrides(duration=6.0)
    return params.with_overrides(node="diagnoser", arm_time=3.5, **diagnoser)


def run_cli(name, *args, timeout=300):
    return subprocess.run([console_script(name), *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def montecarlo(tmp_path_factory):
    """ftc-montecarlo of RUNS fault-free and RUNS faulty short runs, with --tune."""
    tmp = tmp_path_factory.mktemp("mc")
    params_file = tmp / "short.yaml"
    params_file.write_text(parameters_text(short()))
    out = tmp / "set"
    proc = run_cli("ftc-montecarlo", "--params", params_file, "--runs", RUNS, "--seed", SEED, "--fault-time-range",
                   "4,4.5", "--out", out, "--fresh-runs", 3, "--tune", "--windows", "0.25,1", "--quiet")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out, params_file, proc


@pytest.fixture(scope="module")
def bag_runs(montecarlo):
    out = montecarlo[0]
    return tuning.load_runs(tuning.bag_paths([out]))


def test_montecarlo_bags_comparison_and_tuning(montecarlo, bag_runs):
    out, _, proc = montecarlo
    assert len(list((out / "fault_free").glob("*.mcap"))) == RUNS == len(list((out / "faulty").glob("*.mcap")))
    assert sum(r.faulty for r in bag_runs) == RUNS and all(not r.ftc for r in bag_runs)
    assert all(FAULTS[0] <= r.fault_time <= FAULTS[1] for r in bag_runs if r.faulty)
    doc = json.loads((out / "montecarlo.json").read_text())
    assert [(r["detector"], r["threshold_from"]) for r in doc["comparison"]] == [
        ("e0", "nominal run alone"), ("e0", f"{RUNS} fault-free runs"),
        ("raw", "nominal run alone"), ("raw", f"{RUNS} fault-free runs")]
    assert "P_th at T = 1 s from the nominal run alone vs from the set" in proc.stdout
    # the set's threshold is the tuner's at the file's window
    settings = tuning.sweep(bag_runs, [1.0], raw=True)
    assert doc["comparison"][1]["threshold"] == settings[0].threshold
    assert doc["comparison"][3]["threshold"] == settings[1].threshold
    chosen = json.loads((out / "tuning" / "tuning.json").read_text())["chosen"]["window"]
    for name in ("diagnoser.yaml", "tuning.json", f"tune_P_T{chosen:g}.png", "tune_delay_vs_window.png",
                 "tune_tradeoff.png", "tune_operating_curve.png"):
        assert (out / "tuning" / name).stat().st_size > 0, name


def test_fast_reader_equals_load_run(bag_runs):
    for r in bag_runs[:1] + bag_runs[-1:]:
        full = load_run(r.path)
        ref = tuning.TuningRun.from_run(full)
        for name in ("t", "e0", "raw_residual", "y", "u", "flag"):
            np.testing.assert_array_equal(getattr(r, name), getattr(ref, name), err_msg=name)
        for name in ("dt", "fault_time", "arm_time", "recorded_window", "recorded_threshold", "ftc", "truncated"):
            assert getattr(r, name) == getattr(ref, name), name
        assert r.params.nodes == full.params.nodes


def naive_P(e0: np.ndarray, dt: float, window: float) -> np.ndarray:
    """(40) over the trailing window by the trapezoid rule, from cumulative sums (independent of TrailingRMS)."""
    n = int(round(window / dt))
    area = np.concatenate([[0.0], np.cumsum(0.5 * dt * (e0[1:] ** 2 + e0[:-1] ** 2))])
    k = np.arange(e0.size)
    lo = np.maximum(k - n, 0)
    covered = np.maximum(np.minimum(k, n), 1) * dt
    P = np.sqrt((area[k] - area[lo]) / covered)
    P[0] = abs(e0[0])
    return P


def test_threshold_is_the_sup_it_claims(bag_runs):
    settings = tuning.sweep(bag_runs, [0.25, 1.0], margin=0.0)
    free = [r for r in bag_runs if not r.faulty]
    for s in settings:
        assert s.threshold == s.sup == max(s.fault_free_sup)
        assert s.sup_run == free[int(np.argmax(s.fault_free_sup))].path
        naive = [naive_P(r.e0, r.dt, s.window)[r.t >= r.arm_time].max() for r in free]
        np.testing.assert_allclose(s.fault_free_sup, naive, rtol=1e-9)
    # at the recorded window the recomputed P is the recorded one, bit for bit
    recorded = [load_run(r.path) for r in free]
    assert settings[1].threshold == max(run.P[run.t >= run.arm_time].max() for run in recorded)
    assert settings[1].fault_free_alarms == 0
    with_margin = tuning.sweep(bag_runs, [1.0], margin=0.1)[0]
    assert with_margin.threshold == settings[1].sup * 1.1


def test_delays_match_closed_loop_runs_with_that_threshold(montecarlo, bag_runs):
    """Re-run the faulty scenarios in closed loop (FTC on) with the tuned T and P_th: same detections."""
    params_file = montecarlo[1]
    setting = tuning.choose(tuning.sweep(bag_runs, [0.25]), 0.25)
    params = load_parameter_file(params_file).with_overrides(ftc_enabled=True).with_overrides(
        node="diagnoser", window=0.25, threshold=setting.threshold)
    scenario = Scenario.randomized(params["plant_sim"], draws(SEED, True), RUNS, fault=True, fault_time_range=FAULTS)
    result = simulate(params, scenario=scenario, record=False)
    np.testing.assert_allclose(result.fault_time, setting.fault_time, rtol=0, atol=1e-9)   # the bag keeps ns
    np.testing.assert_array_equal(result.detection_time, setting.detection_time)
    assert setting.misses == 0 and np.isfinite(setting.delay).any()
    delay = setting.delay[np.isfinite(setting.delay)]
    assert setting.delay_stats() == (delay.min(), np.median(delay), delay.max())


def constant_run(name: str, value: float, *, fault_time: float = math.inf, after: float | None = None,
                 dt: float = 0.01, duration: float = 4.0) -> tuning.TuningRun:
    t = np.arange(int(round(duration / dt))) * dt
    e0 = np.full(t.size, value)
    if after is not None:
        e0[t >= fault_time] = after
    zero = np.zeros(t.size)
    return tuning.TuningRun(path=name, t=t, dt=dt, e0=e0, raw_residual=e0, y=zero, u=zero, flag=zero > 0,
                            fault_time=fault_time, arm_time=1.0)


def test_leave_one_out_on_a_constructed_case():
    assert tuning.leave_one_out([1.0, 2.0, 3.0, 5.0]).tolist() == [False, False, False, True]
    assert not tuning.leave_one_out([1.0, 2.0, 3.0, 5.0], margin=0.7).any()    # 3 * 1.7 > 5
    assert not tuning.leave_one_out([1.0, 5.0, 5.0]).any()                      # a tie: each is the others' max
    assert not tuning.leave_one_out([4.0]).any()
    # through the sweep: constant e0 gives P = |e0|; one faulty run steps from 3 to 10 at t = 2 s
    runs = [constant_run(f"free{i}", v) for i, v in enumerate([1.0, 2.0, 3.0, 5.0])]
    runs.append(constant_run("faulty", 3.0, fault_time=2.0, after=10.0))
    (s,) = tuning.sweep(runs, [1.0])
    np.testing.assert_allclose(s.fault_free_sup, [1.0, 2.0, 3.0, 5.0], rtol=1e-12)
    assert s.threshold == s.sup == max(s.fault_free_sup) and s.sup_run == "free3"
    assert s.loo_false_alarms == 1 and s.fault_free_alarms == 0 and s.misses == 0 and s.early == 0
    # P^2 = (9 (T - x) + 100 x) / T crosses 25 at x = 16/91 T (to within a step of the trapezoid rule)
    assert s.delay[0] == pytest.approx(16 / 91, abs=0.011)
    (m,) = tuning.sweep(runs, [1.0], margin=0.7)
    assert m.loo_false_alarms == 0 and m.threshold == pytest.approx(8.5)
    # 10 > 8.5: still detected, later
    assert m.delay[0] > s.delay[0]
    # the trade-off points count fault-free runs above each threshold
    for p in s.tradeoff:
        assert p["false_alarms"] == sum(v > p["threshold"] for v in s.fault_free_sup) + (p["threshold"] < 3.0)


@pytest.fixture(scope="module")
def ftc_bag(tmp_path_factory):
    """A short run that detects and switches to FTC (so the replay must follow the recorded decision)."""
    params = short(threshold=0.0026)
    result = simulate(params.with_overrides(node="plant_sim", fault_time=4.0))
    run = RunData.from_sim(result, 0, params.with_overrides(node="plant_sim", fault_time=4.0))
    assert 4.0 < run.detection_time < 6.0
    return write_run_bag(tmp_path_factory.mktemp("ftc") / "ftc.mcap", run), run


def test_reobserve_with_the_recorded_constants_reproduces_e0(ftc_bag, bag_runs):
    path, run = ftc_bag
    tr = tuning.load_tuning_run(path)
    assert tr.ftc and tr.switch_time == run.detection_time
    assert np.max(np.abs(observer_replay.reobserve(tr, tr.params) - run.e0)) < 1e-9
    replayed = observer_replay.reobserved(bag_runs[:2] + bag_runs[-2:], bag_runs[0].params)   # a batch of four
    for a, b in zip(replayed, bag_runs[:2] + bag_runs[-2:]):
        assert np.max(np.abs(a.e0 - b.e0)) < 1e-9 and np.max(np.abs(a.raw_residual - b.raw_residual)) < 1e-9
    other = observer_replay.reobserve(tr, tr.params.with_overrides(gamma0=0.8))
    assert np.all(np.isfinite(other)) and np.max(np.abs(other - run.e0)) > 1e-4


def test_tune_cli_reobserve_table_json_snippet(montecarlo, tmp_path):
    out = montecarlo[0]
    plain = run_cli("ftc-tune", out, "--windows", "0.5,1", "--out", tmp_path / "a", "--no-plots", "--quiet")
    again = run_cli("ftc-tune", out, "--windows", "0.5,1", "--out", tmp_path / "b", "--no-plots", "--quiet",
                    "--reobserve", "--choose", "0.5")
    for proc in (plain, again):
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert "delay min / median / max" in proc.stdout and "diagnoser:" in proc.stdout
    a = json.loads((tmp_path / "a" / "tuning.json").read_text())
    b = json.loads((tmp_path / "b" / "tuning.json").read_text())
    for sa, sb in zip(a["settings"], b["settings"]):
        assert sb["threshold"] == pytest.approx(sa["threshold"], rel=1e-9)
        assert sb["detection_time"] == sa["detection_time"]
    assert b["chosen"]["window"] == 0.5
    snippet = (tmp_path / "b" / "diagnoser.yaml").read_text()
    diag = parse_parameters(parse_yaml(snippet))["diagnoser"]
    assert diag["window"] == 0.5 and diag["threshold"] == b["chosen"]["threshold"] and diag["arm_time"] == 3.5
    other = run_cli("ftc-tune", out, "--windows", "1", "--out", tmp_path / "c", "--no-plots", "--quiet",
                    "--reobserve", "--set", "gamma0=0.8")
    assert other.returncode == 0, other.stderr
    assert "gamma0=0.8" in other.stdout


def test_truncated_bag_is_read_and_reported(tmp_path, bag_runs):
    free = next(r for r in bag_runs if not r.faulty)
    full = write_run_bag(tmp_path / "full.mcap", load_run(free.path), chunk_size=1 << 15)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    with pytest.warns(UserWarning, match="unfinished"):
        part = tuning.load_tuning_run(cut)
    assert part.truncated and 100 < part.steps < free.steps
    np.testing.assert_array_equal(part.e0, free.e0[:part.steps])
    others = [r.path for r in bag_runs if r.path != free.path]
    refused = run_cli("ftc-tune", cut, *others, "--windows", "1", "--out", tmp_path / "r", "--no-plots", "--quiet")
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1, refused.stderr
    assert refused.stderr.startswith(f"ftc-tune: error: {cut}: incomplete run, {part.steps:,} of") and \
        "no completion mark" in refused.stderr
    assert not (tmp_path / "r" / "tuning.json").exists()
    proc = run_cli("ftc-tune", cut, *others, "--windows", "1", "--out", tmp_path / "t", "--no-plots", "--quiet",
                   "--allow-incomplete")
    assert proc.returncode == 0, proc.stderr
    assert f"ftc-tune: warning: {cut}: unfinished MCAP file" in proc.stderr
    assert f"ftc-tune: warning: {cut}: incomplete run" in proc.stderr
    assert "truncated bags" in proc.stdout and str(cut) in proc.stdout


def test_missing_topic_is_a_one_line_error(tmp_path):
    path = tmp_path / "partial.mcap"
    with BagWriter(path) as w:
        w.add_topic(T.MEASUREMENT, T.JOINT_STATE, [T.qos_for("loop", True)])
        w.write(T.MEASUREMENT, serialize_joint_state(0, ["y"], [0.0]), 0)
    proc = run_cli("ftc-tune", path, "--out", tmp_path / "t", "--quiet")
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "'/ftc/observer/estimate'" in proc.stderr and str(path) in proc.stderr


def test_graph_run_bag(tmp_path):
    """A short run of the node graph: read as load_run reads it, the replay reproduces its e0 across the
    FTC switch, and the offline P with the recorded threshold detects at the recorded step."""
    params = load_parameter_file(CONFIG / "practical.yaml").with_overrides(duration=3.0).with_overrides(
        node="plant_sim", fault_time=2.0).with_overrides(node="diagnoser", arm_time=1.9, threshold=0.005)
    params_file = tmp_path / "graph.yaml"
    params_file.write_text(parameters_text(params))
    proc = run_cli("ftc-launch", "--params", params_file, "--duration", 3, "--out", tmp_path / "run",
                   "--domain-id", domain_id(40, 59), "--quiet", "--no-figures", timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    bag = tmp_path / "run" / "ftc"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run = tuning.load_tuning_run(bag)
    full = load_run(bag)
    np.testing.assert_array_equal(run.e0, full.e0)
    np.testing.assert_array_equal(run.u, full.u)
    assert run.ftc and 2.0 < run.recorded_detection < 3.0 and run.fault_time == 2.0
    assert np.max(np.abs(observer_replay.reobserve(run, run.params) - run.e0)) < 1e-9
    detected = tuning.detection_times([run], run.recorded_window, run.recorded_threshold)[0, 0]
    assert detected == run.recorded_detection


def test_report_writes_every_figure(tmp_path):
    params_file = tmp_path / "short.yaml"
    params_file.write_text(parameters_text(short(threshold=0.0026).with_overrides(node="plant_sim", fault_time=4.0)))
    proc = run_cli("ftc-report", tmp_path / "run", "--simulate", "--params", params_file,
                   "--paper-params", CONFIG / "paper.yaml")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = tmp_path / "run" / "report"
    names = ["fig01-04_states_ftc.png", "fig05-08_states_no_ftc.png", "fig09_evaluation.png", "fig10_weights.png",
             "fig11_fault_weights.png", "fig12_control.png", "fig13-15_comparison_inputs.png",
             "fig16_comparison_detector.png"]
    for name in names:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    text = (out / "report.md").read_text()
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert f"t = {summary['detection_time']:.3f} s" in text and "| threshold P_th | 0.04 |" in text
    assert all(f"({name})" in text for name in names)
    assert "not Hurwitz" in text
    numbers = json.loads((out / "report.json").read_text())
    assert numbers["ftc"]["detection_time"] == summary["detection_time"]
