"""The sampled-data loop (docs/scheme.md) in one process: the offline simulator.

At each t_k = k dt: the plant gives y_k; the observer's estimate at t_k is known; the diagnoser adds
e0_k and decides; the controller computes u_k with the law chosen at t_k; then plant, observer and the
controller's filters each take one RK4 step over [t_k, t_{k+1}] with their inputs held. The ROS nodes
run exactly these kernels (through the block classes), so a lockstep graph reproduces this loop to
round-off. The loop itself is compiled: one run goes through these kernels, a batch through their SIMD
lane form (lanes.py, the same equations), its groups of runs in parallel; both record and diagnose
through the same steps (lanes.record_step, lanes.diagnose_step).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from numba import njit, prange

from ftc_core.scheme.parameter_set import ParameterSet
from ftc_core.scheme.backstepping import BacksteppingController, control_command, filters_advance
from ftc_core.scheme.evaluation import Diagnoser
from ftc_core.scheme.guard import Bounds, Divergence, check_bound, within_bound, within_bounds
from ftc_core.scheme.lanes import Series, diagnose_step, record_step, run_lanes
from ftc_core.scheme.models import resolve_model
from ftc_core.scheme.observer import Observer, observer_estimate, observer_step, output_error
from ftc_core.scheme.plant import PlantRuns, Scenario, plant_measure, plant_step

# The series a full recording keeps (name -> width); calibration keeps none.
SERIES = ("t", "x", "y", "x0", "xhat", "dhat", "nn", "fault_nn", "weight_norms", "e0", "P", "P_raw", "flag",
          "raw_flag", "u")


class RunTooLarge(MemoryError):
    """A run refused before it starts: what it would hold does not fit in this machine's memory."""
    up_front = True


def available_memory() -> int:
    """Bytes this machine can still give (MemAvailable), or 2**63 where /proc/meminfo does not say."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            line = next(line for line in f if line.startswith("MemAvailable:"))
        return int(line.split()[1]) * 1024
    except (OSError, StopIteration, ValueError, IndexError):
        return 2 ** 63


def refuse_what_memory_cannot_hold(nbytes: int, what: str) -> None:
    """RunTooLarge naming the size, when `nbytes` is more than the memory available now."""
    free = available_memory()
    if nbytes > free:
        raise RunTooLarge(f"{what} needs {nbytes / 2**30:,.1f} GiB of memory, {free / 2**30:,.1f} GiB are "
                          f"available: shorten the run, record less or use fewer runs at once")


def recording_bytes(steps: int, batch: int, order: int, record: bool | tuple = True) -> int:
    """Bytes the series of `record` (all of SERIES when True) take for `steps` steps of `batch` runs."""
    if not record:
        return 0
    names = SERIES[1:] if record is True else record
    return steps * batch * sum(math.prod(_width(order).get(name, ())) * 8 for name in names)


def _width(n: int) -> dict[str, tuple[int, ...]]:
    """The shape of one step of one run of each series (a scalar where not named)."""
    return {"x": (n,), "xhat": (n + 1,), "dhat": (n + 1,), "nn": (n,), "weight_norms": (n + 1,)}


@dataclass
class SimResult:
    dt: float
    steps: int                               # steps taken (commands applied)
    fault_time: np.ndarray                   # (B,)
    detection_time: np.ndarray               # (B,), NaN where none
    raw_detection_time: np.ndarray
    threshold: np.ndarray
    raw_threshold: np.ndarray
    arm_time: float
    sup_P_after_arm: np.ndarray              # (B,) max of P over t >= arm_time (calibration)
    sup_P_raw_after_arm: np.ndarray
    diverged: bool = False
    diverged_at: float | None = None
    divergence: str = ""
    wall_s: float = 0.0
    series: dict[str, np.ndarray] = field(default_factory=dict)   # name -> (steps, B, ...) arrays

    def summary(self, run: int = 0) -> dict:
        """The JSON summary of one run (ftc-sim --summary-json); no NaN, nulls instead."""
        s = self.series
        recorded = "x" in s and len(s["t"]) > 0
        return summarize(
            dt=self.dt, steps=self.steps, arm_time=self.arm_time, fault_time=self.fault_time[run],
            detection_time=self.detection_time[run], threshold=self.threshold[run],
            raw_detection_time=self.raw_detection_time[run], raw_threshold=self.raw_threshold[run],
            sup_P_after_arm=self.sup_P_after_arm[run],
            t=s["t"] if recorded else None, x1=s["x"][:, run, 0] if recorded else None,
            u=s["u"][:, run] if recorded else None,
            diverged=self.diverged, diverged_at=self.diverged_at, divergence=self.divergence, wall_s=self.wall_s)


def summarize(*, dt, steps, arm_time, fault_time, detection_time, threshold, raw_detection_time, raw_threshold,
              sup_P_after_arm, t=None, x1=None, u=None, diverged=False, diverged_at=None, divergence="",
              wall_s=0.0) -> dict:
    """One run's summary from its detection results and (optionally) its recorded t, x1 and u.

    The offline simulator and the bag readers both report through this, so their keys and
    definitions agree: rms of x1 over the last 10 s, max |u| from arm_time on, u at t = 0;
    a false alarm is a detection before the fault, or without one.
    """
    detected = bool(np.isfinite(detection_time))
    faulty = bool(np.isfinite(fault_time))
    out = {
        "fault_time": float(fault_time) if faulty else None,
        "detection_time": float(detection_time) if detected else None,
        "detection_delay": (float(detection_time - fault_time)
                            if detected and faulty and detection_time >= fault_time else None),
        "threshold": float(threshold),
        "false_alarm": bool(detected and (not faulty or detection_time < fault_time)),
        "raw_detection_time": float(raw_detection_time) if np.isfinite(raw_detection_time) else None,
        "raw_threshold": float(raw_threshold),
        "arm_time": arm_time,
        "sup_P_after_arm": _finite_or_none(sup_P_after_arm),
        "rms_x1_last_10s": None,
        "max_abs_u_after_arm": None,
        "u0": None,
        "diverged": bool(diverged),
        "diverged_at": diverged_at,
        "divergence": divergence or None,
        "steps": int(steps),
        "dt": dt,
        "wall_s": round(float(wall_s), 3),
    }
    if t is not None and len(t) > 0:
        last = t >= t[-1] - 10.0 + 0.5 * dt
        armed = t >= arm_time
        out["rms_x1_last_10s"] = _finite_or_none(np.sqrt(np.mean(x1[last] ** 2)))
        out["rms_x1_window_s"] = float(min(10.0, len(t) * dt))   # less than 10 s: the whole run
        out["run_end"] = float(t[-1] + dt)
        out["max_abs_u_after_arm"] = _finite_or_none(np.max(np.abs(u[armed]))) if armed.any() else None
        out["u0"] = _finite_or_none(u[0])
    return out


def _finite_or_none(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


@njit(cache=True, error_model="numpy", parallel=True)
def _run_steps(k_begin, k_end, last, dt, ftc, bounds, plant, observer_constants, states, laws, filtered, window,
               detector, raw_window, raw_detector, pending, u_last, diverged_step, sups, record, series):
    """Steps k_begin..k_end-1 of every run not yet stopped, in place; a run stops at the step where the
    guard fails (diverged_step[b] = k) or at step `last`, in both cases before its blocks advance."""
    kernels, plant_constants, amplitude, frequency, phase, fault_time, x = plant   # prange takes no nested tuples
    B, n = x.shape
    r = observer_constants.centers.size
    size = states.shape[1]
    delay = pending.shape[1]
    for b in prange(B):
        if diverged_step[b] >= 0:
            continue
        plant_rates, plant_stage, disturbance = np.empty((4, n)), np.empty(n), np.empty(n)
        gains = np.empty((3, n + 1))
        rates, stage, basis, nn, norms = np.empty((4, size)), np.empty(size), np.empty((n + 1, r)), \
            np.empty(n + 1), np.empty(n + 1)
        filter_rates, filter_stage, inputs = np.empty((4, n)), np.empty(n), np.empty(n)
        s = states[b]
        for k in range(k_begin, k_end):
            t = k * dt
            y = plant_measure(t, x[b], kernels, plant_constants, amplitude[b], frequency, phase[b])
            observer_estimate(s, observer_constants, basis, nn, norms)
            e0 = output_error(s[0], s[1])
            P, P_raw, fault_flag, raw_fault_flag = diagnose_step(b, k, dt, e0, y - s[2], window, detector,
                                                                   raw_window, raw_detector, sups)
            faulty = fault_flag and ftc
            u = control_command(s[0], s[1:n + 2], s[n + 2:2 * n + 3], nn[:n], nn[n], faulty, k == 0, laws,
                                filtered[b], inputs)
            u_last[b] = u
            if record:       # one lane of (entry, lane) arrays
                record_step(series, k, b, 0, x[b], y, s.reshape((size, 1)), nn.reshape((n + 1, 1)),
                            norms.reshape((n + 1, 1)), e0, P, P_raw, fault_flag, raw_fault_flag, u)
            if not (within_bounds(x[b], bounds.plant_state) and within_bound(s, bounds.observer_state)
                    and abs(u) <= bounds.command):
                diverged_step[b] = k
                break
            if k == last:
                break
            applied = u
            if delay:
                applied = pending[b, k % delay]      # u_{k-d}, 0 for k < d
                pending[b, k % delay] = u
            plant_step(t, dt, x[b], applied, kernels, plant_constants, amplitude[b], frequency, phase[b], fault_time[b],
                       plant_rates, plant_stage, disturbance)
            observer_step(t, dt, s, y, applied, faulty, observer_constants, rates, stage, basis, nn, gains)
            filters_advance(dt, filtered[b], inputs, laws.inv_lambdas[1 if faulty else 0], filter_rates, filter_stage)


class _Loop:
    """The arrays of one compiled sampled-data loop over a batch: every block's state and constants,
    built by the block classes the nodes use (so the initial states are theirs)."""

    def __init__(self, params: ParameterSet, scenario: Scenario, ftc: bool, threshold, raw_threshold,
                 command_delay: int, series: dict, lanes: bool):
        plant_p, obs_p, diag_p, ctrl_p = (params[n] for n in ("plant_sim", "observer", "diagnoser", "controller"))
        B = scenario.batch
        model = resolve_model(plant_p["model"])(plant_p)
        self.x = np.array(scenario.initial_state, float)
        self.plant = PlantRuns(model.kernels, model.constants, *(
            np.ascontiguousarray(a, float)
            for a in (scenario.amplitude, scenario.frequency, scenario.phase, scenario.fault_time)), self.x)
        self.observer = Observer(obs_p, B)
        self.controller = BacksteppingController(ctrl_p, B)
        self.diagnoser = Diagnoser(diag_p, B, threshold, raw_threshold)
        self.dt, self.ftc = obs_p["dt"], bool(ftc)
        # the guard: the model's bound per plant state, state_bound on the observer, command_bound on u
        self.bounds = Bounds(model.state_bound, float(plant_p["state_bound"]), float(ctrl_p["command_bound"]))
        self.pending = np.zeros((B, command_delay))      # commands not yet applied
        self.u = np.zeros(B)
        self.diverged_step = np.full(B, -1, np.int64)
        self.sups = np.full((2, B), -np.inf)             # sup of P and of P_raw over t >= arm_time
        n = self.x.shape[1]
        empty = {"x": (0, B, n), "xhat": (0, B, n + 1), "dhat": (0, B, n + 1), "nn": (0, B, n),
                 "weight_norms": (0, B, n + 1)}
        self.series = Series(*(series[name] if name in series else np.zeros(empty.get(name, (0, B)), _dtype(name))
                               for name in SERIES[1:]))
        self.record = bool(series)
        self.steps = run_lanes if lanes else _run_steps

    def run(self, k_begin: int, k_end: int, last: int = -1) -> None:
        d = self.diagnoser
        self.steps(k_begin, k_end, last, self.dt, self.ftc, self.bounds, self.plant, self.observer.constants,
                   self.observer.state, self.controller.laws, self.controller.filter_state, d.evaluation.state,
                   d.detector.state, d.raw_evaluation.state, d.raw_detector.state, self.pending, self.u,
                   self.diverged_step, self.sups, self.record, self.series)

    def first_divergence(self) -> int | None:
        stopped = self.diverged_step[self.diverged_step >= 0]
        return int(stopped.min()) if stopped.size else None

    def guard_message(self, state_bound: float, command_bound: float, k: int) -> str | None:
        """The divergence guard's message at step k, where every run has stopped."""
        t = k * self.dt
        B, n = self.x.shape
        return (check_bound("plant state", [f"x{i}" for i in range(1, n + 1)], self.x.ravel(),
                            np.tile(self.bounds.plant_state, B), t, k)
                or check_bound("observer state", ["observer"], self.observer.state.ravel(), state_bound, t, k)
                or check_bound("command", ["u"], self.u, command_bound, t, k))


def _dtype(name: str):
    return bool if name in ("flag", "raw_flag") else float


def simulate(params: ParameterSet, *, duration: float | None = None, scenario: Scenario | None = None,
             batch: int = 1, ftc: bool | None = None, record: bool | tuple = True, threshold=None,
             raw_threshold=None, command_delay: int = 0, progress=None, lanes: bool | None = None) -> SimResult:
    """Run the loop for duration/dt steps. `scenario` sets the per-run draws (default: nominal, B = batch).
    `record`: every series of SERIES (True), none (False) or those named (and t).

    `command_delay` d: the plant and the observer get u_{k-d} (0 for k < d) instead of u_k, as a loop
    with d steps of latency would (realtime mode on a slow machine); the recorded u is the controller's.

    Divergence (any state non-finite or beyond state_bound, or |u| beyond command_bound) stops the run
    at that step and is reported in the result, never as NaN figures.

    `lanes`: the runs as SIMD lanes (scheme/lanes.py; within 1e-12 of the one-run kernels, not bit for
    bit) or one run at a time through the kernels the nodes use; default: lanes for a batch (B > 1).
    """
    plant_p, obs_p, diag_p, ctrl_p = (params[n] for n in ("plant_sim", "observer", "diagnoser", "controller"))
    model_class = resolve_model(plant_p["model"])
    if hasattr(model_class, "python_plant"):         # a plant stepped in Python (the MuJoCo robot): no compiled loop
        return model_class.simulate_python(params, duration=duration, scenario=scenario, batch=batch, ftc=ftc,
                                      record=record, threshold=threshold, raw_threshold=raw_threshold,
                                      command_delay=command_delay, progress=progress)
    dt = obs_p["dt"]
    duration = plant_p["duration"] if duration is None else duration
    steps = int(round(duration / dt))
    scenario = scenario or Scenario.nominal(plant_p, batch)
    B, n = scenario.initial_state.shape
    ftc = ctrl_p["ftc_enabled"] if ftc is None else ftc
    if command_delay < 0:
        raise ValueError(f"command_delay: {command_delay} must be >= 0")

    series: dict[str, np.ndarray] = {}
    if record:
        width = _width(n)
        names = SERIES[1:] if record is True else record
        refuse_what_memory_cannot_hold(recording_bytes(steps, B, n, record),
                                       f"recording {steps:,} steps of {B:,} run(s) ({duration:g} s at dt = {dt:g} s)")
        for name in names:
            series[name] = np.zeros((steps, B) + width.get(name, ()), _dtype(name))
        series["t"] = np.arange(steps) * dt
    lanes = B > 1 if lanes is None else lanes
    new_loop = partial(_Loop, params, scenario, ftc, threshold, raw_threshold, command_delay, series, lanes)
    loop = new_loop()
    loop.run(0, 0)                          # numba compiles or loads the loop here, outside wall_s
    start = time.perf_counter()
    chunk = 1000 if progress is not None else max(steps, 1)
    for k in range(0, steps, chunk):
        if progress is not None:
            progress(k, steps)
        loop.run(k, min(k + chunk, steps))
        if loop.first_divergence() is not None:
            break
    stop = loop.first_divergence()
    if stop is not None:
        # the runs are independent and deterministic: rerun all of them up to the first divergence, so
        # that every run's detection, sup P and recording end there, as when the loop stops the batch
        loop = new_loop()
        loop.run(0, stop + 1, last=stop)
    d = loop.diagnoser
    result = SimResult(dt, steps if stop is None else stop, scenario.fault_time.copy(), d.detector.detection_time,
                       d.raw_detector.detection_time, d.detector.threshold, d.raw_detector.threshold,
                       diag_p["arm_time"], loop.sups[0], loop.sups[1], series=series)
    if stop is not None:
        result.diverged, result.diverged_at = True, stop * dt
        result.divergence = loop.guard_message(plant_p["state_bound"], ctrl_p["command_bound"], stop)
        if record:
            # keep the diverging sample itself (it is what the guard saw), but nothing after it
            for name in series:
                series[name] = series[name][: stop + 1]
    result.wall_s = time.perf_counter() - start
    return result


def calibrate_threshold(params: ParameterSet, runs: int, *, seed: int, duration: float | None = None,
                        margin: float = 0.0, batch_size: int = 64, progress=None, **randomization) -> dict:
    """P_th as the sup of P over `runs` randomised fault-free runs after t_arm (docs/scheme.md), times (1 + margin).
    The runs keep law (30) and observer (9) throughout (FTC off): the file's own threshold, a placeholder
    while calibrating, must not switch them on a false alarm and so change P after it.
    ``progress(runs_done, runs)``, fractions within a batch included, if given."""
    rng = np.random.default_rng(seed)
    sups, raw_sups = [], []
    done = 0
    while done < runs:
        b = min(batch_size, runs - done)
        scenario = Scenario.randomized(params["plant_sim"], rng, b, fault=False, **randomization)
        within = None if progress is None else (lambda k, steps: progress(done + b * k / steps, runs))
        res = simulate(params, duration=duration, scenario=scenario, record=False, progress=within, ftc=False)
        if res.diverged:
            raise Divergence(f"calibration run diverged: {res.divergence}")
        sups.extend(res.sup_P_after_arm.tolist())
        raw_sups.extend(res.sup_P_raw_after_arm.tolist())
        done += b
        if progress is not None:
            progress(done, runs)
    return {
        "threshold": max(sups) * (1.0 + margin),
        "raw_threshold": max(raw_sups) * (1.0 + margin),
        "runs": runs, "seed": seed, "margin": margin,
        "sup_per_run": sups, "raw_sup_per_run": raw_sups,
    }
