"""Detector rates with their uncertainty: false alarms and misses as binomial counts, delays as a distribution.

- A rate k/n of independent runs gets the Clopper-Pearson (exact binomial) interval.
- A threshold for a requested false-alarm rate R on n fault-free calibration runs is their
  (a+1)-th largest sup of P after t_arm, a = floor(R n): at most a of the n runs exceed it (P > P_th).
  For runs drawn independently from one continuous distribution, the probability q that a fresh run
  exceeds that order statistic is Beta(a+1, n-a) distributed (mean (a+1)/(n+1)): `exceedance_interval`.
  With R n < 1 this is the sup (a = 0), and the expected fresh rate 1/(n+1) may be above R.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import betaincinv  # the Beta quantile (scipy.stats costs a second to import)

CONFIDENCE = 0.95
PERCENTILES = (5, 25, 50, 75, 95)


def clopper_pearson(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The two-sided exact interval of a binomial rate from k successes in n trials."""
    if not (0 <= k <= n) or n == 0:
        raise ValueError(f"clopper_pearson: need 0 <= k <= n and n > 0, got k = {k}, n = {n}")
    tail = (1.0 - confidence) / 2.0
    lo = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, tail))
    hi = 1.0 if k == n else float(betaincinv(k + 1, n - k, 1.0 - tail))
    return lo, hi


def rate(k: int, n: int, confidence: float = CONFIDENCE) -> dict:
    """k of n runs as a rate with its Clopper-Pearson interval (None where n = 0)."""
    if n == 0:
        return {"count": 0, "runs": 0, "rate": None, "ci_low": None, "ci_high": None, "confidence": confidence}
    lo, hi = clopper_pearson(int(k), int(n), confidence)
    return {"count": int(k), "runs": int(n), "rate": k / n, "ci_low": lo, "ci_high": hi, "confidence": confidence}


def format_rate(r: dict) -> str:
    """'3/1000 = 0.30 % [0.06, 0.87] %' (the interval at r['confidence'])."""
    if r["runs"] == 0:
        return "-"
    return (f"{r['count']}/{r['runs']} = {100 * r['rate']:.2f} % "
            f"[{100 * r['ci_low']:.2f}, {100 * r['ci_high']:.2f}] %")


def delay_distribution(delays, percentiles=PERCENTILES) -> dict:
    """Median and percentiles (linear interpolation) of the finite delays; None where there are none."""
    d = np.asarray(delays, float)
    d = d[np.isfinite(d)]
    out = {"count": int(d.size), "median": float(np.median(d)) if d.size else None}
    for p in percentiles:
        out[f"p{p:g}"] = float(np.percentile(d, p)) if d.size else None
    return out


def allowed_alarms(requested: float, n: int) -> int:
    """a = floor(R n) (a hair of slack so that 0.29 * 100 counts as 29)."""
    if not (0.0 <= requested < 1.0):
        raise ValueError(f"false-alarm rate: {requested!r} is not in [0, 1)")
    return min(int(math.floor(requested * n + 1e-9)), max(n - 1, 0))


def threshold_for_rate(sups, requested: float) -> tuple[float, int]:
    """The (a+1)-th largest finite sup, a = floor(R n), and a; R = 0 gives the sup."""
    s = np.sort(np.asarray(sups, float)[np.isfinite(sups)])[::-1]
    if s.size == 0:
        raise ValueError("no fault-free run reaches t_arm: nothing to set P_th from")
    a = allowed_alarms(requested, s.size)
    return float(s[a]), a


def exceedance_interval(a: int, n: int, confidence: float = CONFIDENCE) -> dict:
    """The fresh-draw false-alarm probability of the (a+1)-th largest of n sups: Beta(a+1, n-a)."""
    tail = (1.0 - confidence) / 2.0
    return {"allowed": int(a), "runs": int(n), "expected": (a + 1) / (n + 1),
            "ci_low": float(betaincinv(a + 1, n - a, tail)), "ci_high": float(betaincinv(a + 1, n - a, 1.0 - tail)),
            "confidence": confidence}


def leave_one_out_thresholds(sups, requested: float | None) -> np.ndarray:
    """For each run i, the threshold the rule sets from the other runs (the sup rule when None)."""
    s = np.asarray(sups, float)
    n = s.size
    if n < 2:
        return np.full(n, np.inf)
    a = 0 if requested is None else allowed_alarms(requested, n - 1)
    order = np.argsort(-s, kind="stable")
    ranked = s[order]
    rank = np.empty(n, int)
    rank[order] = np.arange(n)
    # without run i the (a+1)-th largest is ranked[a] if i ranks below it, else ranked[a + 1]
    return np.where(rank > a, ranked[a], ranked[min(a + 1, n - 1)])


def setting_rates(*, fault_free_sup, threshold: float, loo_alarm, detection_time, fault_time,
                  requested: float | None, confidence: float = CONFIDENCE) -> dict:
    """One detector setting's rates: false alarms of the fault-free runs (in the set, and leave-one-out as
    the estimate for fresh draws), misses and early alarms of the faulty runs, each with its interval,
    the delay distribution, and for a requested rate the threshold's fresh-draw exceedance interval."""
    sups = np.asarray(fault_free_sup, float)
    det, ft = np.asarray(detection_time, float), np.asarray(fault_time, float)
    delay = det - ft
    out = {"fault_free_alarms": rate(int((sups > threshold).sum()), sups.size, confidence),
           "leave_one_out": rate(int(np.sum(loo_alarm)), sups.size, confidence),
           "misses": rate(int(np.isnan(det).sum()), det.size, confidence),
           "early_alarms": rate(int((det < ft).sum()), det.size, confidence),
           "delay": delay_distribution(np.where(delay >= 0, delay, np.nan)),
           "requested_false_alarm_rate": requested}
    if requested is not None and sups.size:
        out["fresh_exceedance"] = exceedance_interval(allowed_alarms(requested, int(np.isfinite(sups).sum())),
                                                      int(np.isfinite(sups).sum()), confidence)
    return out


def grid_for_rates(sups, rates=(0.0, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5)) -> np.ndarray:
    """Thresholds at the fault-free sups' order statistics for a ladder of rates (the operating curve's
    low-rate end, which a geometric grid misses)."""
    finite = np.asarray(sups, float)
    finite = finite[np.isfinite(finite)]
    return np.unique([threshold_for_rate(finite, r)[0] for r in rates if finite.size])
