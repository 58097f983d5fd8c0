"""Sweeps of parameter-file constants: the points of a small YAML spec, and a Monte Carlo set at each.

A point's set: N randomised fault-free runs give P_th (the sup of P after t_arm, or for a requested
rate R their (a+1)-th largest sup, a = floor(R n): :mod:`ftc_core.analysis.rates`), then N randomised
faulty runs are simulated with that P_th (and the file's FTC setting), so their detections and any
divergence are the closed loop's. The draws of point i come from the seed and i alone, so a point gives
the same row in any process or on any machine. A diverging point is a row with its status.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from ftc_core.analysis import rates
from ftc_core.parameters.schema import ParameterError, parse_yaml
from ftc_core.scheme.parameter_set import ParameterSet
from ftc_core.scheme.plant import Scenario
from ftc_core.scheme.simulation import simulate

MODES = ("grid", "random")


@dataclass(frozen=True)
class MonteCarloSet:
    """What each point runs."""
    runs: int                                  # fault-free runs, and as many faulty ones
    seed: int
    duration: float | None = None              # None: the file's
    fault_time_range: tuple[float, float] | None = None
    false_alarm_rate: float | None = None      # None: P_th = sup
    batch_size: int = 64


def _split_key(key: str) -> tuple[str | None, str]:
    node, _, name = str(key).rpartition(".")
    return node or None, name


def apply_point(params: ParameterSet, point: dict) -> ParameterSet:
    """The file with the point's constants; a number for an array parameter sets every entry."""
    for key, value in point.items():
        node, name = _split_key(key)
        nodes = [node] if node else [n for n in params.nodes if name in params.nodes[n]]
        current = params[nodes[0]].get(name) if nodes and nodes[0] in params.nodes else None
        if isinstance(current, list) and isinstance(value, (int, float)):
            value = [float(value)] * len(current)
        params = params.with_overrides(node, **{name: value})
    return params


def parse_spec(text: str, source: str = "sweep file") -> tuple[str, list[dict]]:
    """(mode, points) from the spec: ``sweep: {mode: grid|random, draws: N, seed: S, constants: {KEY: ...}}``;
    grid: KEY: [values] (every combination); random: KEY: {low: a, high: b[, log: true]} (N uniform draws)."""
    doc = parse_yaml(text)
    spec = doc.get("sweep") if isinstance(doc, dict) else None
    if not isinstance(spec, dict):
        raise ParameterError(f"{source}: expected a top-level 'sweep:' mapping")
    unknown = set(spec) - {"mode", "draws", "seed", "constants"}
    if unknown:
        raise ParameterError(f"{source}: unknown key(s) under sweep: {', '.join(sorted(map(str, unknown)))}")
    mode = spec.get("mode", "grid")
    constants = spec.get("constants")
    if mode not in MODES:
        raise ParameterError(f"{source}: mode must be grid or random, got {mode!r}")
    if not isinstance(constants, dict) or not constants:
        raise ParameterError(f"{source}: 'constants' must map parameter names to values")
    if mode == "grid":
        for key, values in constants.items():
            if not isinstance(values, list) or not values:
                raise ParameterError(f"{source}: grid values of {key!r} must be a non-empty list")
        keys = list(constants)
        return mode, [dict(zip(keys, combo)) for combo in itertools.product(*(constants[k] for k in keys))]
    draws, seed = spec.get("draws"), spec.get("seed", 0)
    if not isinstance(draws, int) or draws < 1 or not isinstance(seed, int) or seed < 0:
        raise ParameterError(f"{source}: random mode needs draws (a positive integer) and seed >= 0")
    rng = np.random.default_rng(seed)
    columns = {}
    for key, r in constants.items():
        if not (isinstance(r, dict) and set(r) <= {"low", "high", "log"} and {"low", "high"} <= set(r)
                and all(isinstance(r[b], (int, float)) for b in ("low", "high")) and r["low"] <= r["high"]):
            raise ParameterError(f"{source}: random range of {key!r} must be {{low: a, high: b}} with a <= b")
        lo, hi = float(r["low"]), float(r["high"])
        if r.get("log"):
            if lo <= 0:
                raise ParameterError(f"{source}: a log range of {key!r} needs low > 0")
            columns[key] = np.exp(rng.uniform(math.log(lo), math.log(hi), draws))
        else:
            columns[key] = rng.uniform(lo, hi, draws)
    return mode, [{k: float(columns[k][i]) for k in constants} for i in range(draws)]


def validate_points(params: ParameterSet, points: list[dict]) -> None:
    """Every point through the schema before anything runs (one line naming the point)."""
    for i, point in enumerate(points):
        try:
            apply_point(params, point)
        except ParameterError as exc:
            raise ParameterError(f"point {i} ({_describe(point)}): {exc}") from None


def _describe(point: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in point.items())


def _simulate_runs(params, mc: MonteCarloSet, index: int, fault: bool, threshold=None):
    """The point's fault-free (or faulty) runs in batches: (sups, detection times, fault times, the
    first divergence's message or None)."""
    rng = np.random.default_rng([mc.seed, index, int(fault)])
    sups, detections, fault_times = [], [], []
    done = 0
    while done < mc.runs:
        b = min(mc.batch_size, mc.runs - done)
        scenario = Scenario.randomized(params["plant_sim"], rng, b, fault=fault,
                                       fault_time_range=mc.fault_time_range if fault else None)
        # fault-free runs with FTC off: their e0 is the fault-free observer's throughout, as P_th needs
        res = simulate(params, duration=mc.duration, scenario=scenario, record=False, threshold=threshold,
                       ftc=None if fault else False)
        if res.diverged:
            return None, None, None, (res.diverged_at, res.divergence)
        sups.extend(res.sup_P_after_arm)
        detections.extend(res.detection_time)
        fault_times.extend(res.fault_time)
        done += b
    return np.array(sups), np.array(detections), np.array(fault_times), None


def evaluate_point(params: ParameterSet, point: dict, index: int, mc: MonteCarloSet) -> dict:
    """One row of the sweep table (no timing in it: the same seeds give the same row anywhere)."""
    row = {"point": index, **{k: _cell(v) for k, v in point.items()}, **dict.fromkeys(COLUMNS),
           "status": "ok", "diverged_in": "", "divergence": ""}
    p = apply_point(params, point)
    sups, _, _, diverged = _simulate_runs(p, mc, index, fault=False)
    if diverged is None and not np.isfinite(sups).any():
        return {**row, "status": "no threshold (no run reaches t_arm)"}
    if diverged is None:
        threshold = float(np.max(sups)) if mc.false_alarm_rate is None else \
            rates.threshold_for_rate(sups, mc.false_alarm_rate)[0]
        loo = sups > rates.leave_one_out_thresholds(sups, mc.false_alarm_rate)
        row.update(threshold=threshold, **_prefixed("loo_false_alarm", "loo_false_alarms", rates.rate(int(loo.sum()), sups.size)))
        _, detection, fault_time, diverged = _simulate_runs(p, mc, index, fault=True, threshold=threshold)
        where = "faulty"
    else:
        where = "fault-free"
    if diverged is not None:
        return {**row, "status": "diverged", "diverged_in": where, "diverged_at": diverged[0],
                "divergence": diverged[1]}
    delay = detection - fault_time
    d = rates.delay_distribution(np.where(delay >= 0, delay, np.nan))
    row.update(**_prefixed("miss", "misses", rates.rate(int(np.isnan(detection).sum()), detection.size)),
               early_alarms=int((detection < fault_time).sum()), delay_median=d["median"], delay_p5=d["p5"],
               delay_p95=d["p95"], delay_max=float(np.nanmax(np.where(delay >= 0, delay, np.nan)))
               if d["count"] else None)
    return row


def _prefixed(prefix: str, count: str, r: dict) -> dict:
    return {count: r["count"], f"{prefix}_rate": r["rate"], f"{prefix}_ci_low": r["ci_low"],
            f"{prefix}_ci_high": r["ci_high"]}


def _cell(v):
    return repr(v) if isinstance(v, list) else v


COLUMNS = ("status", "diverged_in", "diverged_at", "divergence", "threshold", "loo_false_alarms",
           "loo_false_alarm_rate", "loo_false_alarm_ci_low", "loo_false_alarm_ci_high", "misses", "miss_rate",
           "miss_ci_low", "miss_ci_high", "early_alarms", "delay_median", "delay_p5", "delay_p95", "delay_max")


def table_columns(points: list[dict]) -> list[str]:
    keys = list(dict.fromkeys(k for p in points for k in p))
    return ["point", *keys, *COLUMNS]
