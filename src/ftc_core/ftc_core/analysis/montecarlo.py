"""A Monte Carlo set of the offline simulator: N fault-free and N faulty randomised runs, kept for the
tuner and (optionally) written as bags, and the comparison of P_th from the nominal run alone with P_th
from the set (ftc-montecarlo, docs/tuning.md).

Each run draws its noise and disturbance phases (uniform) and amplitudes (nominal x U[0.5, 1.5]), its
initial state (nominal +- 0.2) and, if faulty, its fault time.
"""

from __future__ import annotations

import math
from concurrent.futures import Future
from pathlib import Path
from typing import Callable

import numpy as np

from ftc_core.analysis import rates, tuning
from ftc_core.analysis.runs import RunData, parameters_text, write_run_bag
from ftc_core.analysis.tuning import TuningRun
from ftc_core.scheme.guard import Divergence
from ftc_core.scheme.plant import Scenario
from ftc_core.scheme.simulation import recording_bytes, refuse_what_memory_cannot_hold, simulate

#: progress(done, total) of a set, in runs (fractions of a run within a batch)
Progress = Callable[[float, int], None] | None


def draws(seed: int, fault: bool) -> np.random.Generator:
    """The random stream of the fault-free (or faulty) runs of a seed."""
    return np.random.default_rng([seed, int(fault)])


#: The series the tuner takes of a run (t besides); a run written as a bag records all of them.
TUNING_SERIES = ("e0", "y", "xhat", "u", "flag")


def tuning_run(result, i: int, params) -> TuningRun:
    """Run i of a batch as ``TuningRun.from_run(RunData.from_sim(result, i, params))`` has it, from the
    TUNING_SERIES alone (the batch's t shared)."""
    s = result.series
    y = s["y"][:, i].copy()
    steps = len(s["t"])
    return tuning.TuningRun(
        path="", t=s["t"], dt=float(result.dt), e0=s["e0"][:, i].copy(), raw_residual=y - s["xhat"][:, i, 1], y=y,
        u=s["u"][:, i].copy(), flag=s["flag"][:, i].astype(bool), fault_time=float(result.fault_time[i]),
        arm_time=float(result.arm_time), recorded_window=float(params["diagnoser"]["window"]) if steps else math.nan,
        recorded_threshold=float(result.threshold[i]) if steps else math.nan,
        recorded_detection=float(result.detection_time[i]), ftc=bool(params["observer"]["ftc_enabled"]),
        params=params)


def run_steps(params) -> int:
    """The steps of one run of the set."""
    return int(round(params["plant_sim"]["duration"] / params["observer"]["dt"]))


def set_memory(params, *, runs: int, batch_size: int, bags: bool, fresh_runs: int) -> int:
    """Bytes a set holds at its largest: the tuning series of its 2 x `runs` runs, kept to the end (each with
    its own t when it is written as a bag), one batch's recording (with `bags` every series, and up to two
    more batches on their way to disk) and the sup P of the fresh draws."""
    steps = run_steps(params)
    per_run = steps * (8 * (len(TUNING_SERIES) - 1 + (1 if bags else 0)) + 1)   # e0, y, u, y - xhat1 (, t), flag
    batch = min(batch_size, runs)
    recording = (3 if bags else 1) * recording_bytes(steps, batch, params["plant_sim"]["order"],
                                                     True if bags else TUNING_SERIES)
    return 2 * runs * per_run + recording + 2 * fresh_runs * 32          # fresh: two lists of Python floats


def refuse_a_set_memory_cannot_hold(params, *, runs: int, batch_size: int, bags: bool, fresh_runs: int) -> None:
    """RunTooLarge (a MemoryError: one line, exit 2) before anything runs or is made, when the set would need
    more memory than the machine has available (MemAvailable of /proc/meminfo)."""
    steps = run_steps(params)
    refuse_what_memory_cannot_hold(
        set_memory(params, runs=runs, batch_size=batch_size, bags=bags, fresh_runs=fresh_runs),
        f"{runs:,} fault-free + {runs:,} faulty runs of {steps:,} steps (batches of {min(batch_size, runs):,}"
        f"{', written as bags' if bags else ''})")


def simulate_set(params, *, runs: int, fault: bool, rng, fault_time_range, batch_size: int, out: Path | None,
                 pool, progress: Progress = None) -> list[TuningRun]:
    """`runs` randomised runs in batches; each kept for tuning and (with `out`) written as a bag (by `pool`,
    an executor, while the next batch runs, or here). Divergence when a run diverges."""
    bar = progress or (lambda done, total: None)
    kind = "faulty" if fault else "fault_free"
    collected: list[TuningRun] = []
    pending: list[Future] = []
    if out is not None:
        (out / kind).mkdir(parents=True, exist_ok=True)
    text = parameters_text(params)             # each bag's copy of the parameter file
    done = 0
    while done < runs:
        b = min(batch_size, runs - done)
        scenario = Scenario.randomized(params["plant_sim"], rng, b, fault=fault,
                                       fault_time_range=fault_time_range if fault else None)
        result = simulate(params, scenario=scenario, batch=b, record=True if out is not None else TUNING_SERIES,
                          progress=lambda k, steps: bar(done + b * k / steps, runs))
        bar(done + b, runs)
        if result.diverged:
            raise Divergence(f"a {kind} run diverged: {result.divergence}")
        previous, pending = pending, []
        for i in range(b):
            if out is None:
                collected.append(tuning_run(result, i, params))
                continue
            run = RunData.from_sim(result, i, params)
            run.path = str(out / kind / f"run_{done + i:04d}.mcap")
            if pool is not None:
                pending.append(pool.submit(write_run_bag, run.path, run, text))
            else:
                write_run_bag(run.path, run, text)
            collected.append(tuning.TuningRun.from_run(run))
        for f in previous:                     # at most two batches in memory or on their way to disk
            f.result()
        done += b
    for f in pending:
        f.result()
    return collected


def threshold_comparison(sets: dict, runs: list, nominal, fresh: dict, window: float, margin: float) -> list[dict]:
    """P_th at the file's window from the nominal run alone and from the set, per detector: its false alarms
    on the fresh draws and in the set, and its detection delays."""
    settings = tuning.sweep(runs, [window], margin=margin, raw=True)
    rows = []
    for detector, name, nominal_sup, fresh_sup in (
            ("e0", "filtered detector (e0)", nominal.sup_P_after_arm[0], fresh["sup_per_run"]),
            ("raw", "comparison detector (y - xhat1)", nominal.sup_P_raw_after_arm[0], fresh["raw_sup_per_run"])):
        setting = next(s for s in settings if s.detector == detector)
        fresh_sup = np.asarray(fresh_sup)
        thresholds = (("nominal run alone", nominal_sup * (1 + margin)),
                      (f"{len(sets['fault_free'])} fault-free runs", setting.threshold))
        detections = tuning.detection_times(sets["faulty"], window, [t for _, t in thresholds], raw=detector == "raw")
        for (label, threshold), det in zip(thresholds, detections.T):
            fault_time = np.array([r.fault_time for r in sets["faulty"]])
            delay = det - fault_time
            ok = np.isfinite(delay) & (delay >= 0)
            rows.append({
                "detector": detector, "name": name, "threshold_from": label, "threshold": float(threshold),
                "fresh_false_alarms": int((fresh_sup > threshold).sum()), "fresh_runs": int(fresh_sup.size),
                "fresh_false_alarm_rate": rates.rate(int((fresh_sup > threshold).sum()), int(fresh_sup.size)),
                "set_false_alarms": int((setting.fault_free_sup > threshold).sum() + (det < fault_time).sum()),
                "set_runs": len(runs),
                "delay_median": float(np.median(delay[ok])) if ok.any() else None,
                "delay_max": float(delay[ok].max()) if ok.any() else None,
                "misses": int(np.isnan(det).sum()), "faulty_runs": int(det.size)})
    return rows
