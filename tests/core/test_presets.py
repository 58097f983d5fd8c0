"""The two presets do what docs/presets.md says: `practical` reproduces the paper's claims, `paper` is
flagged by the design check and stopped cleanly by the divergence guard."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from conftest import CONFIG, console_script

from ftc_core.scheme.design_search import design_report
from ftc_core.scheme.plant import Scenario
from ftc_core.scheme.simulation import calibrate_threshold, simulate

FRESH_SEED = 20261212        # differs from the seed that calibrated the shipped threshold (1)


def fault_free_and_faulty(params):
    """Two runs in one batch: fault-free and faulty (at the file's fault time), FTC on, the file's duration."""
    scenario = Scenario.nominal(params["plant_sim"], batch=2)
    scenario.fault_time[0] = np.inf
    return simulate(params, scenario=scenario)


@pytest.fixture(scope="module")
def with_ftc(practical):
    return fault_free_and_faulty(practical)


@pytest.fixture(scope="module")
def without_ftc(practical):
    return simulate(practical, ftc=False)


@pytest.fixture(scope="module")
def fresh_fault_free(practical):
    rng = np.random.default_rng(FRESH_SEED)
    return simulate(practical, scenario=Scenario.randomized(practical["plant_sim"], rng, 4, fault=False), record=False)


def test_practical_no_false_alarm(with_ftc, fresh_fault_free):
    assert not with_ftc.diverged and not fresh_fault_free.diverged
    assert np.isnan(with_ftc.detection_time[0])
    assert np.isnan(fresh_fault_free.detection_time).all(), fresh_fault_free.sup_P_after_arm


def test_practical_detects_the_fault_quickly(with_ftc):
    summary = with_ftc.summary(1)
    assert summary["fault_time"] == 20.0
    assert summary["detection_time"] is not None and not summary["false_alarm"]
    assert 20.0 <= summary["detection_time"] <= 21.5


def test_practical_ftc_recovers(with_ftc, without_ftc):
    rms_ftc = with_ftc.summary(1)["rms_x1_last_10s"]
    rms_no_ftc = without_ftc.summary()["rms_x1_last_10s"]
    assert not without_ftc.diverged
    assert rms_ftc < 0.2 * rms_no_ftc, (rms_ftc, rms_no_ftc)
    # without FTC the link stays offset but bounded (docs/presets.md: about 0.48 rad)
    assert 0.3 < rms_no_ftc < 0.7


def test_practical_bounded_command_after_arming(with_ftc, without_ftc):
    for result, run in ((with_ftc, 0), (with_ftc, 1), (without_ftc, 0)):
        assert result.summary(run)["max_abs_u_after_arm"] < 10.0


def test_practical_switches_in_the_detection_step(with_ftc):
    s = with_ftc.series
    k = int(np.flatnonzero(s["flag"][:, 1])[0])
    assert s["t"][k] == with_ftc.detection_time[1]
    # the fault network is adapted only from the step after detection (weights start at 0 at t_d)
    assert np.all(s["weight_norms"][: k + 1, 1, -1] == 0.0)
    assert s["weight_norms"][k + 1, 1, -1] > 0.0
    assert np.all(s["weight_norms"][:, 0, -1] == 0.0)        # the fault-free run never switches


def test_comparison_detector_is_fooled_by_noise(with_ftc):
    # the raw residual y - xhat1 carries the 0.5-amplitude noise: P_raw is far above P
    s = with_ftc.series
    armed = s["t"] >= 5.0
    assert np.median(s["P_raw"][armed, 0]) > 50 * np.median(s["P"][armed, 0])


def test_paper_preset_is_flagged_by_the_design_check(paper):
    report = design_report(paper)
    assert not report.ok
    failing = {c.key for c in report.failures}
    assert {"observer_hurwitz", "lemma_2_3", "lambda_1", "dsc_lambda", "gains"} <= failing
    assert report.largest_gain > 1e8


def test_paper_preset_is_stopped_by_the_guard(paper):
    result = simulate(paper, duration=1.0)
    assert result.diverged
    assert "diverged at t = " in result.divergence and "command u" in result.divergence
    summary = result.summary()
    json.dumps(summary, allow_nan=False)
    assert summary["diverged"] is True and summary["diverged_at"] == 0.0


def test_ftc_sim_paper_exits_3_with_a_clear_reason(tmp_path):
    out = tmp_path / "s.json"
    proc = subprocess.run([console_script("ftc-sim"), "--params", str(CONFIG / "paper.yaml"), "--summary-json",
                           str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "stopped: diverged at t = 0 s" in proc.stderr
    assert "FAIL  observer_hurwitz" in proc.stdout
    assert "nan" not in (proc.stdout + out.read_text()).lower()
    assert json.loads(out.read_text())["diverged"] is True


def test_ftc_sim_summary_json(tmp_path):
    out = tmp_path / "s.json"
    proc = subprocess.run([console_script("ftc-sim"), "--params", str(CONFIG / "practical.yaml"), "--duration", "8",
                           "--quiet", "--summary-json", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(out.read_text())
    for key in ("fault_time", "detection_time", "threshold", "false_alarm", "rms_x1_last_10s",
                "max_abs_u_after_arm", "u0", "diverged", "diverged_at", "steps", "wall_s"):
        assert key in summary
    assert summary["steps"] == 8000 and summary["detection_time"] is None and summary["false_alarm"] is False
    assert "no detection" in proc.stdout


def test_ftc_calibrate_threshold_is_the_sup(tmp_path):
    out = tmp_path / "cal.json"
    proc = subprocess.run([console_script("ftc-calibrate"), "--params", str(CONFIG / "practical.yaml"), "--runs", "3",
                           "--duration", "6", "--seed", "5", "--json", str(out)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    cal = json.loads(out.read_text())
    assert len(cal["sup_per_run"]) == 3
    assert cal["threshold"] == max(cal["sup_per_run"])
    assert f"threshold: {cal['threshold']:.6g}" in proc.stdout


def test_practical_loop_tolerates_about_5_ms_of_command_latency(practical):
    """How late a command may be applied (a realtime loop's latency) before the practical preset's loop
    degrades: README, realtime mode. Fault-free, 6 s."""
    def run(dt, delay):
        params = practical.with_overrides(dt=dt)
        scenario = Scenario.nominal(params["plant_sim"], 1, fault=False)
        return simulate(params, duration=6.0, scenario=scenario, command_delay=delay)

    for delay in (0, 5):                                    # at dt = 1 ms: 5 ms late is still fine
        result = run(0.001, delay)
        after = result.series["t"] >= 3.0
        assert not result.diverged and np.abs(result.series["u"][after]).max() < 10.0, delay
        assert np.isnan(result.detection_time[0]), delay                     # no alarm
    late = run(0.001, 12)                                   # 12 ms: the loop is lost, and the guard says so
    assert late.diverged and "command u = " in late.divergence
    assert not run(0.005, 1).diverged and run(0.005, 2).diverged   # dt = 5 ms: one step of latency, not two


# --- config/flexible_joint.yaml: the same claims for the flexible-joint robot (n = 4, docs/presets.md) ---
FLEXIBLE_DETECTION_BY = 25.0     # the fault at 20 s; detected about 3.4 s later
FLEXIBLE_FTC_RATIO = 0.4         # rms x1 over 30-40 s with FTC / without (about 0.16)

@pytest.fixture(scope="module")
def flexible():
    from ftc_core.scheme.parameter_set import load_parameter_file
    return load_parameter_file(CONFIG / "flexible_joint.yaml")


@pytest.fixture(scope="module")
def flexible_with_ftc(flexible):
    return fault_free_and_faulty(flexible)


@pytest.fixture(scope="module")
def flexible_without_ftc(flexible):
    return simulate(flexible, ftc=False)


def test_flexible_joint_no_false_alarm_on_fresh_draws(flexible, flexible_with_ftc):
    rng = np.random.default_rng(FRESH_SEED)
    fresh = simulate(flexible, scenario=Scenario.randomized(flexible["plant_sim"], rng, 8, fault=False), record=False)
    assert not fresh.diverged and not flexible_with_ftc.diverged
    assert np.isnan(flexible_with_ftc.detection_time[0])
    assert np.isnan(fresh.detection_time).all(), fresh.sup_P_after_arm


def test_flexible_joint_detects_its_actuator_fault(flexible_with_ftc):
    summary = flexible_with_ftc.summary(1)
    assert summary["fault_time"] == 20.0 and not summary["false_alarm"]
    assert summary["detection_time"] is not None and 20.0 <= summary["detection_time"] <= FLEXIBLE_DETECTION_BY


def test_flexible_joint_ftc_recovers(flexible_with_ftc, flexible_without_ftc):
    rms_ftc = flexible_with_ftc.summary(1)["rms_x1_last_10s"]
    rms_no_ftc = flexible_without_ftc.summary()["rms_x1_last_10s"]
    assert not flexible_without_ftc.diverged
    assert rms_ftc < FLEXIBLE_FTC_RATIO * rms_no_ftc, (rms_ftc, rms_no_ftc)


def test_calibration_does_not_depend_on_the_files_threshold(flexible):
    """A placeholder threshold far below P raises a false alarm in every run; had it switched the
    flexible joint to law (51), P would grow after it (about 0.02 -> 0.1 by 15 s, seen). Calibration keeps
    law (30) throughout, so the sups are the same whatever the file's threshold."""
    def sups(threshold):
        params = flexible.with_overrides(threshold=threshold)
        return calibrate_threshold(params, 2, seed=3, duration=15.0)["sup_per_run"]

    assert sups(1e-9) == sups(flexible["diagnoser"]["threshold"])
