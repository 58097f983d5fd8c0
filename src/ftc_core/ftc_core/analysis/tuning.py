"""Offline tuning of the detector (40) from recorded runs: window T, threshold P_th, arming time.

Definitions (docs/scheme.md, the threshold):
- a run is *faulty* when its recorded ground truth (/ftc/plant/fault) rises within the recording;
- P_th of a setting = sup of P over the fault-free runs at t >= t_arm, times (1 + margin); or, for a
  requested false-alarm rate R, their (a+1)-th largest sup, a = floor(R n) (:mod:`ftc_core.analysis.rates`);
- a run *detects* at the first t >= t_arm with P > P_th; before the fault time that is a false alarm,
  no detection in a faulty run is a miss;
- leave-one-out: for each fault-free run i, P_th from the other fault-free runs by the same rule; run i
  counts when its own sup exceeds it (an estimate of the false-alarm rate on fresh draws).

P is recomputed from the recorded e0 (or the raw residual y - xhat_1 of the comparison detector), every
run and every window in one batch (:mod:`ftc_core.analysis.running_maxima`), or from the observer rerun
with other constants (:mod:`ftc_core.analysis.observer_replay`); detections later than the recorded run's
own FTC switch are not exact for the closed loop and are counted in ``Setting.past_switch``.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ftc_core.analysis import rates
from ftc_core.analysis.running_maxima import Progress, running_maxima
from ftc_core.graph import topics as T
from ftc_core.parameters.schema import NODES, SCHEMA
from ftc_core.scheme.parameter_set import ParameterSet
from ftc_core.recording.alignment import align_steps
from ftc_core.recording.reader import BagReader
from ftc_core.analysis.runs import (
    METADATA_RECORD,
    RunData,
    recorded_arm_time,
    recorded_parameters,
)
from ftc_core.recording.foreign_writers import describe as describe_foreign_writers
from ftc_core.recording.foreign_writers import foreign_writers

__all__ = ["TuningRun", "Setting", "bag_paths", "load_tuning_run", "load_runs", "sweep", "detection_times",
           "leave_one_out", "choose", "diagnoser_snippet"]

#: The topics tuning reads (the plant's true state is not needed).
NEEDED = (T.MEASUREMENT, T.ESTIMATE, T.EVALUATION, T.COMMAND)


@dataclass
class TuningRun:
    """What tuning needs of one recorded run, K steps on the grid t_k = k dt."""
    path: str
    t: np.ndarray                  # (K,)
    dt: float
    e0: np.ndarray                 # (K,) filtered output error of (11)
    raw_residual: np.ndarray       # (K,) y - xhat_1, the comparison detector's input
    y: np.ndarray                  # (K,)
    u: np.ndarray                  # (K,)
    flag: np.ndarray               # (K,) bool, the recorded decision (the observer mode in a replay)
    fault_time: float = math.inf   # ground truth; inf: none
    arm_time: float = math.inf
    recorded_window: float = math.nan
    recorded_threshold: float = math.nan
    recorded_detection: float = math.nan
    ftc: bool = False              # the recorded run switched to (44)/(51) at its detection
    params: ParameterSet | None = None
    truncated: bool = False
    incomplete: str = ""           # why the recording does not hold the whole run ('' when it does)

    @property
    def steps(self) -> int:
        return len(self.t)

    @property
    def faulty(self) -> bool:
        """The fault is active within the recording (a fault after its end: fault-free data)."""
        return bool(self.steps and self.fault_time <= self.t[-1])

    @property
    def switch_time(self) -> float:
        """When the recorded run left the fault-free observer (inf: never)."""
        return self.recorded_detection if self.ftc and math.isfinite(self.recorded_detection) else math.inf

    @classmethod
    def from_run(cls, run: RunData) -> "TuningRun":
        ftc = bool(run.params["observer"]["ftc_enabled"]) if run.params is not None else False
        return cls(path=run.path, t=run.t, dt=run.dt, e0=run.e0, raw_residual=run.y - run.xhat[:, 1], y=run.y,
                   u=run.u, flag=run.flag, fault_time=run.fault_time, arm_time=run.arm_time,
                   recorded_window=float(run.window[0]) if run.steps else math.nan,
                   recorded_threshold=float(run.P_th[-1]) if run.steps else math.nan,
                   recorded_detection=run.detection_time, ftc=ftc, params=run.params, truncated=run.truncated,
                   incomplete=run.incomplete)


# ---------------------------------------------------------------------------------------------
# Reading


def bag_paths(paths: Iterable[str | Path]) -> list[Path]:
    """Bags from the command line: a .mcap file, a bag directory (one .mcap), or a directory of
    bags (every .mcap below it, sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir() and not (p / "metadata.yaml").exists() and len(list(p.glob("*.mcap"))) != 1:
            found = sorted(p.rglob("*.mcap"))
            if not found:
                raise FileNotFoundError(f"no bags (.mcap) under {p}")
            out.extend(found)
        elif p.exists():
            out.append(p)
        else:
            raise FileNotFoundError(f"no recording at {p}")
    return out


_PARAMETERS: dict[str, ParameterSet | None] = {}


def _parameters(reader: BagReader) -> ParameterSet | None:
    """The run's parameters from its metadata, parsed once per distinct text (a Monte Carlo set shares one)."""
    key = repr(sorted(reader.metadata.get(METADATA_RECORD, {}).items()))
    if key not in _PARAMETERS:
        _PARAMETERS[key] = recorded_parameters(reader)
    return _PARAMETERS[key]


def load_tuning_run(path: str | Path, allow_incomplete: bool = True) -> TuningRun:
    """Read what tuning needs from a bag (the same values as :func:`ftc_core.analysis.runs.load_run`,
    the same alignment: :func:`ftc_core.recording.alignment.align_steps`, without the plant state).

    An unfinished file (recorder killed) is read up to its last complete chunk, with a warning
    naming it (``truncated``); a missing loop topic raises :class:`TopicNotFoundError` (one line);
    steps missing on some topic are dropped with a warning. An incomplete recording: as in
    :func:`ftc_core.analysis.runs.load_run` (IncompleteRunError, or a warning with ``allow_incomplete``).
    """
    reader = BagReader(path)
    file = reader.path
    params = _parameters(reader)
    steps = align_steps(reader, NEEDED, params["observer"]["dt"] if params is not None else None)
    incomplete = reader.check_complete(allow_incomplete)    # after the read, which checked the chunks
    foreign = foreign_writers(reader.metadata, params["observer"]["loop_nodes"] if params is not None else NODES)
    if foreign:
        warnings.warn(describe_foreign_writers(file, foreign), stacklevel=2)
    n = (len(steps.names[T.ESTIMATE]) - 6) // 4
    if params is not None and params["observer"]["order"] != n:
        raise ValueError(f"{file}: the estimate has order {n}, the parameters {params['observer']['order']}")
    est = steps.entries(T.ESTIMATE, ["x0", "xhat1", "e0"])
    ev = steps.entries(T.EVALUATION, ["P_th", "fault", "window", "armed"])
    y = steps.entries(T.MEASUREMENT, T.MEASUREMENT_NAMES)[:, 0]
    t, dt = steps.t, steps.dt
    flag, armed = ev[:, 1] > 0.5, ev[:, 3] > 0.5
    if t.size > 1 and math.isfinite(dt) and (np.abs(np.diff(t) - dt) > 0.5 * dt).any():
        warnings.warn(f"{file}: the recorded steps are not consecutive (a realtime run that skipped some): P is "
                      "recomputed over the recorded samples as if they were", stacklevel=2)
    return TuningRun(path=str(file), t=t, dt=dt, e0=est[:, 2], raw_residual=y - est[:, 1], y=y,
                     u=steps.entries(T.COMMAND, T.COMMAND_NAMES)[:, 0], flag=flag, fault_time=steps.fault_time,
                     arm_time=recorded_arm_time(params, t, armed), recorded_window=float(ev[0, 2]),
                     recorded_threshold=float(ev[-1, 0]),
                     recorded_detection=float(t[int(np.argmax(flag))]) if flag.any() else math.nan,
                     ftc=bool(params["observer"]["ftc_enabled"]) if params is not None else False,
                     params=params, truncated=reader.truncated, incomplete=incomplete)


def load_runs(paths: Iterable[str | Path], progress: Progress = None, allow_incomplete: bool = True
              ) -> list[TuningRun]:
    paths = list(paths)
    runs = []
    for i, p in enumerate(paths):
        runs.append(load_tuning_run(p, allow_incomplete))
        if progress is not None:
            progress(i + 1, len(paths))
    return runs


# ---------------------------------------------------------------------------------------------
# The sweep


def _common_dt(runs: Sequence[TuningRun]) -> float:
    dts = {r.dt for r in runs}
    if len(dts) != 1 or not all(math.isfinite(d) for d in dts):
        raise ValueError(f"the runs do not share one dt ({', '.join(f'{d:g}' for d in sorted(dts))}): "
                         "tune them separately")
    return dts.pop()


def leave_one_out(sups: np.ndarray, margin: float = 0.0, false_alarm_rate: float | None = None) -> np.ndarray:
    """For each fault-free run i: its sup exceeds the threshold the rule sets from the other runs (their
    sup, or their quantile for a requested rate) times (1 + margin)."""
    sups = np.asarray(sups, float)
    return sups > rates.leave_one_out_thresholds(sups, false_alarm_rate) * (1.0 + margin)


def _finite(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


@dataclass
class Setting:
    """One detector setting (residual, window) and how the fault-free runs' threshold does on the runs."""
    detector: str                  # 'e0' (the filtered detector) or 'raw' (y - xhat_1, comparison)
    window: float
    threshold: float               # sup (or the requested rate's quantile) * (1 + margin)
    sup: float                     # sup of P over the fault-free runs after t_arm
    sup_run: str                   # the fault-free run that sets it
    margin: float
    arm_time: float | None         # None: each run's own
    fault_free: list[str]
    faulty: list[str]
    fault_free_sup: np.ndarray     # (F0,)
    fault_time: np.ndarray         # (F1,)
    detection_time: np.ndarray     # (F1,) NaN: none
    loo_alarm: np.ndarray          # (F0,) bool
    past_switch: int               # detections after the recorded FTC switch (not exact)
    tradeoff: list[dict] = field(default_factory=list)
    false_alarm_rate: float | None = None   # requested; None: the sup rule

    @property
    def delay(self) -> np.ndarray:
        """Detection delays of the faulty runs detected at or after their fault (NaN otherwise)."""
        d = self.detection_time - self.fault_time
        return np.where(d >= 0, d, np.nan)

    @property
    def misses(self) -> int:
        return int(np.isnan(self.detection_time).sum())

    @property
    def early(self) -> int:
        """Faulty runs alarming before their fault."""
        return int((self.detection_time < self.fault_time).sum())

    @property
    def fault_free_alarms(self) -> int:
        return int((self.fault_free_sup > self.threshold).sum())

    @property
    def false_alarms(self) -> int:
        return self.fault_free_alarms + self.early

    @property
    def loo_false_alarms(self) -> int:
        return int(self.loo_alarm.sum())

    def delay_stats(self) -> tuple[float, float, float]:
        d = self.delay[np.isfinite(self.delay)]
        return (float(d.min()), float(np.median(d)), float(d.max())) if d.size else (math.nan,) * 3

    def to_dict(self) -> dict:
        lo, med, hi = self.delay_stats()
        return {
            "detector": self.detector, "window": self.window, "threshold": self.threshold, "sup": _finite(self.sup),
            "sup_run": self.sup_run, "margin": self.margin, "arm_time": self.arm_time,
            "fault_free_runs": len(self.fault_free), "faulty_runs": len(self.faulty),
            "delay_min": _finite(lo), "delay_median": _finite(med), "delay_max": _finite(hi),
            "misses": self.misses, "early_alarms": self.early, "fault_free_alarms": self.fault_free_alarms,
            "false_alarms": self.false_alarms, "loo_false_alarms": self.loo_false_alarms,
            "loo_runs": [p for p, a in zip(self.fault_free, self.loo_alarm) if a],
            "past_switch": self.past_switch,
            "fault_free_sup": [_finite(v) for v in self.fault_free_sup],
            "detection_time": [_finite(v) for v in self.detection_time],
            "delay": [_finite(v) for v in self.delay],
            "tradeoff": self.tradeoff,
            "rates": self.rates(),
        }

    def rates(self) -> dict:
        return rates.setting_rates(fault_free_sup=self.fault_free_sup, threshold=self.threshold,
                                   loo_alarm=self.loo_alarm, detection_time=self.detection_time,
                                   fault_time=self.fault_time, requested=self.false_alarm_rate)


def _tradeoff(thresholds: np.ndarray, sups: np.ndarray, det_t: np.ndarray, fault_time: np.ndarray) -> list[dict]:
    """Per threshold: false alarms (fault-free runs above it + faulty runs alarming before their
    fault), their fraction of all runs, the fault-free runs' alarm rate with its interval, and the
    delays over the faulty runs (median and percentiles)."""
    total = sups.size + fault_time.size
    out = []
    for j, th in enumerate(thresholds):
        early = det_t[:, j] < fault_time
        delay = det_t[:, j] - fault_time
        delay = delay[np.isfinite(delay) & (delay >= 0)]
        alarms = int((sups > th).sum() + early.sum())
        spread = rates.delay_distribution(delay)
        out.append({"threshold": float(th), "false_alarms": alarms,
                    "false_alarm_rate": alarms / total if total else 0.0,
                    "fault_free": rates.rate(int((sups > th).sum()), sups.size),
                    "misses": int(np.isnan(det_t[:, j]).sum()),
                    "delay_median": _finite(np.median(delay)) if delay.size else None,
                    "delay_p5": spread["p5"], "delay_p95": spread["p95"],
                    "delay_max": _finite(delay.max()) if delay.size else None})
    return out


def recorded_max_window(runs: Sequence[TuningRun]) -> float:
    """The diagnoser's max_window of the recordings (the default where a bag has no parameters)."""
    default = next(p.default for p in SCHEMA["diagnoser"] if p.name == "max_window")
    return max(r.params["diagnoser"]["max_window"] if r.params is not None else default for r in runs)


def sweep(runs: Sequence[TuningRun], windows, *, arm_time: float | None = None, margin: float = 0.0,
          raw: bool = False, tradeoff_points: int = 25, progress: Progress = None,
          false_alarm_rate: float | None = None) -> list[Setting]:
    """Every window (and with ``raw`` the comparison detector too): P_th from the fault-free runs (their
    sup, or for ``false_alarm_rate`` R their (a+1)-th largest sup, a = floor(R n)), the detections of
    the faulty runs, leave-one-out and the trade-off curve. ``arm_time`` None: each run's recorded one."""
    dt = _common_dt(runs)
    windows = np.unique(np.asarray(windows, float))
    effective = np.rint(windows / dt) * dt                          # TrailingRMS's whole segments
    arms = [r.arm_time if arm_time is None else arm_time for r in runs]
    arm_steps = [int(np.searchsorted(r.t, a, side="left")) for r, a in zip(runs, arms)]   # t >= t_arm
    free = [i for i, r in enumerate(runs) if not r.faulty]
    faulty = [i for i, r in enumerate(runs) if r.faulty]
    if not free:
        raise ValueError("no fault-free run: P_th is the sup over fault-free runs (record some without the fault)")
    detectors = [("e0", [r.e0 for r in runs])] + ([("raw", [r.raw_residual for r in runs])] if raw else [])
    signals = [s for _, sig in detectors for s in sig]
    maxima = running_maxima(signals, dt, windows, arm_steps * len(detectors), max_window=recorded_max_window(runs),
                            progress=progress)
    sup_all = maxima.sup()
    W, R = windows.size, len(runs)
    fault_time = np.array([runs[i].fault_time for i in faulty])
    common_arm = arms[0] if len(set(arms)) == 1 else None
    settings = []
    for d, (name, _) in enumerate(detectors):
        for w in range(W):
            column = lambda i: (d * R + i) * W + w                 # noqa: E731
            sups = sup_all[[column(i) for i in free]]
            if not np.isfinite(sups).any():
                raise ValueError("no fault-free run reaches t_arm: nothing to set P_th from")
            top = int(np.nanargmax(sups))
            base = float(sups[top]) if false_alarm_rate is None else rates.threshold_for_rate(sups, false_alarm_rate)[0]
            threshold = base * (1.0 + margin)
            finite = sups[np.isfinite(sups)]
            grid = np.unique(np.concatenate([np.geomspace(0.5 * finite.min(), 2.0 * finite.max(), tradeoff_points),
                                             rates.grid_for_rates(finite), [threshold]]))
            det_t = np.full((len(faulty), grid.size), np.nan)
            for row, i in enumerate(faulty):
                steps = maxima.first_steps(column(i), grid)
                det_t[row, steps >= 0] = runs[i].t[steps[steps >= 0]]
            chosen = int(np.searchsorted(grid, threshold))
            detection = det_t[:, chosen]
            switch = np.array([runs[i].switch_time for i in faulty])
            settings.append(Setting(
                detector=name, window=float(effective[w]), threshold=threshold, sup=float(sups[top]),
                sup_run=runs[free[top]].path, margin=margin, arm_time=common_arm,
                fault_free=[runs[i].path for i in free], faulty=[runs[i].path for i in faulty],
                fault_free_sup=sups, fault_time=fault_time, detection_time=detection,
                loo_alarm=leave_one_out(sups, margin, false_alarm_rate), past_switch=int((detection > switch).sum()),
                tradeoff=_tradeoff(grid, sups, det_t, fault_time), false_alarm_rate=false_alarm_rate))
    return settings


def detection_times(runs: Sequence[TuningRun], window: float, thresholds, *, arm_time: float | None = None,
                    raw: bool = False) -> np.ndarray:
    """(runs, thresholds): the first t >= t_arm with P > threshold in each run (NaN: none)."""
    thresholds = np.atleast_1d(np.asarray(thresholds, float))
    arm_steps = [int(np.searchsorted(r.t, r.arm_time if arm_time is None else arm_time)) for r in runs]
    signals = [r.raw_residual if raw else r.e0 for r in runs]
    maxima = running_maxima(signals, _common_dt(runs), [window], arm_steps, max_window=recorded_max_window(runs))
    out = np.full((len(runs), thresholds.size), np.nan)
    for i, r in enumerate(runs):
        steps = maxima.first_steps(i, thresholds)
        out[i, steps >= 0] = r.t[steps[steps >= 0]]
    return out


def choose(settings: Sequence[Setting], window: float | None = None) -> Setting:
    """The filtered detector's setting with ``window``; by default the one with the fewest
    leave-one-out false alarms, then misses, then the shortest median and maximum delay."""
    own = [s for s in settings if s.detector == "e0"]
    if window is not None:
        match = [s for s in own if abs(s.window - window) < 1e-9]
        if not match:
            raise ValueError(f"window {window:g} s is not in the sweep ({', '.join(f'{s.window:g}' for s in own)})")
        return match[0]

    def key(s: Setting):
        _, med, hi = s.delay_stats()
        return (s.false_alarms, s.loo_false_alarms, s.misses, med if math.isfinite(med) else math.inf,
                hi if math.isfinite(hi) else math.inf, s.window)
    return min(own, key=key)


def _yaml_float(v: float) -> str:
    """A float as a ROS 2 parameter file needs it (always a '.', repr precision)."""
    text = repr(float(v))
    if "e" in text and "." not in text:
        text = text.replace("e", ".0e")
    return text if ("." in text or "e" in text or "inf" in text or "nan" in text) else text + ".0"


def diagnoser_snippet(setting: Setting, raw: Setting | None = None, *, comment: str = "") -> str:
    """The diagnoser section for a parameter file, with the chosen window, threshold and arm time."""
    lines = [f"# {comment}"] if comment else []
    lines += ["diagnoser:", "  ros__parameters:", f"    window: {_yaml_float(setting.window)}"]
    if setting.window > 10.0:
        lines.append(f"    max_window: {_yaml_float(setting.window)}")
    lines.append(f"    threshold: {_yaml_float(setting.threshold)}")
    if raw is not None:
        lines.append(f"    raw_threshold: {_yaml_float(raw.threshold)}")
    if setting.arm_time is not None:
        lines.append(f"    arm_time: {_yaml_float(setting.arm_time)}")
    return "\n".join(lines) + "\n"


def threshold_rule(false_alarm_rate: float | None, fault_free: int, margin: float) -> str:
    """How P_th is set, in words (the table's note and the snippet's comment)."""
    rule = "sup of P after t_arm over the fault-free runs" if false_alarm_rate is None else (
        f"the (a+1)-th largest sup of P after t_arm over the {fault_free} fault-free runs, "
        f"a = floor({false_alarm_rate:g} x {fault_free}) = {rates.allowed_alarms(false_alarm_rate, fault_free)}")
    return rule + (f" x (1 + {margin:g})" if margin else "")


@dataclass
class Tuned:
    """A tuning of a set of runs: every setting tried, the one chosen and its diagnoser section."""
    settings: list[Setting]
    chosen: Setting
    rule: str                # threshold_rule
    snippet: str             # diagnoser_snippet of the chosen setting (its raw detector's threshold too)
    wall_s: float            # the sweep's wall time


def tune_runs(runs: Sequence[TuningRun], windows, *, arm_time: float | None, margin: float, raw: bool,
              window: float | None = None, false_alarm_rate: float | None = None, progress: Progress = None) -> Tuned:
    """Sweep the windows, choose a setting (`window`, else the best) and write its diagnoser section."""
    start = time.perf_counter()
    settings = sweep(runs, windows, arm_time=arm_time, margin=margin, raw=raw, progress=progress,
                     false_alarm_rate=false_alarm_rate)
    wall = time.perf_counter() - start
    chosen = choose(settings, window)
    rule = threshold_rule(false_alarm_rate, sum(not r.faulty for r in runs), margin)
    raw_match = next((s for s in settings if s.detector == "raw" and s.window == chosen.window), None)
    snippet = diagnoser_snippet(chosen, raw_match, comment=f"ftc-tune: T = {chosen.window:g} s, P_th = {rule}")
    return Tuned(list(settings), chosen, rule, snippet, wall)
