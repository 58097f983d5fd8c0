"""Rates with their uncertainty (ftc_core.analysis.rates) and the tuner's threshold for a requested
false-alarm rate, on known binomial cases and hand-made runs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_tuning import constant_run

from ftc_core.analysis import rates, tuning
from ftc_core.cli.tune import tune


def binomial_cdf(k: int, n: int, p: float) -> float:
    return sum(math.comb(n, i) * p ** i * (1 - p) ** (n - i) for i in range(k + 1))


def bisect(f, lo=0.0, hi=1.0, steps=200) -> float:
    """The root of f, increasing on [lo, hi]."""
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


@pytest.mark.parametrize("k, n", [(0, 20), (3, 50), (7, 10), (20, 20), (1, 1000)])
def test_clopper_pearson_against_the_binomial_cdf(k, n):
    # the bounds solve P(X >= k; p_lo) = 0.025 and P(X <= k; p_hi) = 0.025
    lo_exact = 0.0 if k == 0 else bisect(lambda p: (1 - binomial_cdf(k - 1, n, p)) - 0.025)
    hi_exact = 1.0 if k == n else bisect(lambda p: 0.025 - binomial_cdf(k, n, p))
    lo, hi = rates.clopper_pearson(k, n, 0.95)
    assert lo == pytest.approx(lo_exact, abs=1e-9) and hi == pytest.approx(hi_exact, abs=1e-9)
    assert lo <= k / n <= hi


def test_clopper_pearson_textbook_case():
    # 0 of n: the upper bound is 1 - 0.025^(1/n) in closed form
    assert rates.clopper_pearson(0, 100)[1] == pytest.approx(1 - 0.025 ** (1 / 100), rel=1e-12)
    with pytest.raises(ValueError):
        rates.clopper_pearson(3, 2)


def test_delay_distribution_ignores_non_finite():
    d = rates.delay_distribution([0.4, np.nan, 0.1, 0.2, 0.3, np.inf])
    assert d["count"] == 4 and d["median"] == pytest.approx(0.25)
    assert d["p5"] == pytest.approx(0.1 + 0.05 * 3 * 0.1) and d["p95"] == pytest.approx(0.4 - 0.05 * 3 * 0.1)
    assert rates.delay_distribution([])["median"] is None


def test_threshold_for_rate_is_the_quantile_it_claims():
    sups = np.arange(1.0, 11.0)[::-1].copy()            # 10 .. 1, in no particular order after a shuffle
    np.random.default_rng(3).shuffle(sups)
    assert rates.threshold_for_rate(sups, 0.0) == (10.0, 0)
    assert rates.threshold_for_rate(sups, 0.05) == (10.0, 0)       # 0.5 runs: the sup
    assert rates.threshold_for_rate(sups, 0.2) == (8.0, 2)         # 9 and 10 above it
    assert rates.threshold_for_rate(sups, 0.29) == (8.0, 2)
    assert rates.threshold_for_rate(sups, 0.3) == (7.0, 3)
    with pytest.raises(ValueError):
        rates.threshold_for_rate(sups, 1.0)
    e = rates.exceedance_interval(2, 10)
    assert e["expected"] == pytest.approx(3 / 11) and e["ci_low"] < 3 / 11 < e["ci_high"]


def test_leave_one_out_thresholds_equal_the_brute_force():
    sups = np.random.default_rng(5).lognormal(size=37)
    for requested in (None, 0.0, 0.05, 0.1, 0.3):
        fast = rates.leave_one_out_thresholds(sups, requested)
        slow = [rates.threshold_for_rate(np.delete(sups, i), requested or 0.0)[0] for i in range(sups.size)]
        np.testing.assert_array_equal(fast, slow)


def hand_made_runs():
    """Ten fault-free runs with P = 1 .. 10 and two faulty runs stepping at t = 2 s from 0.5 to 8.5 and 12."""
    runs = [constant_run(f"free{v:g}", v) for v in np.arange(1.0, 11.0)]
    runs.append(constant_run("faulty_low", 0.5, fault_time=2.0, after=8.5))
    runs.append(constant_run("faulty_high", 0.5, fault_time=2.0, after=12.0))
    return runs


def test_sweep_with_a_requested_rate_on_hand_made_runs():
    (sup,) = tuning.sweep(hand_made_runs(), [1.0])
    (s,) = tuning.sweep(hand_made_runs(), [1.0], false_alarm_rate=0.2)
    assert sup.threshold == pytest.approx(10.0) and sup.misses == 1          # 8.5 < 10: missed
    assert s.threshold == pytest.approx(8.0) and s.fault_free_alarms == 2 and s.misses == 0
    assert s.false_alarm_rate == 0.2
    # leave-one-out with the same rule: without run i, a = floor(0.2 * 9) = 1, the 2nd largest of the others
    assert s.loo_alarm.tolist() == [False] * 8 + [True, True]
    r = s.rates()
    assert r["fault_free_alarms"]["count"] == 2 and r["fault_free_alarms"]["runs"] == 10
    assert (r["fault_free_alarms"]["ci_low"], r["fault_free_alarms"]["ci_high"]) == rates.clopper_pearson(2, 10)
    assert r["misses"]["count"] == 0 and r["delay"]["count"] == 2
    assert r["fresh_exceedance"]["allowed"] == 2 and r["fresh_exceedance"]["expected"] == pytest.approx(3 / 11)
    # the faster fault (12) crosses 8 sooner than the slower one (8.5)
    assert s.delay[1] < s.delay[0]


def test_tune_writes_rates_and_the_operating_curve(tmp_path):
    lines = []
    doc = tune(hand_made_runs(), windows=[0.5, 1.0], arm_time=None, margin=0.0, raw=False, choose=None, out=tmp_path,
               json_path=None, plots=True, quiet=True, source="hand-made", false_alarm_rate=0.2,
               stream=type("S", (), {"write": lambda self, s: lines.append(s), "flush": lambda self: None})())
    text = "".join(lines)
    assert "a = floor(0.2 x 10) = 2" in text and "LOO false-alarm rate [95 % CI]" in text
    assert doc["false_alarm_rate"] == 0.2
    assert json.loads((tmp_path / "tuning.json").read_text())["settings"][0]["rates"]["fault_free_alarms"]["count"] == 2
    assert "threshold: 8.0" in (tmp_path / "diagnoser.yaml").read_text()
    assert (tmp_path / "tune_operating_curve.png").stat().st_size > 0


def test_calibrate_cli_threshold_for_a_requested_rate(tmp_path):
    import subprocess

    from conftest import CONFIG, console_script
    out = tmp_path / "cal.json"
    base = [console_script("ftc-calibrate"), "--params", str(CONFIG / "practical.yaml"), "--runs", "6",
            "--duration", "6", "--batch-size", "6", "--json", str(out), "--quiet"]
    proc = subprocess.run(base + ["--false-alarm-rate", "0.34"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    cal = json.loads(out.read_text())
    sups = sorted(cal["sup_per_run"], reverse=True)
    assert cal["threshold"] == sups[2] and cal["fresh_exceedance"]["allowed"] == 2     # floor(0.34 * 6) = 2
    assert "ranked 3 from the top of 6" in proc.stdout
    proc = subprocess.run(base[:5] + ["--duration", "4"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "before the detector is armed" in proc.stderr
