"""The sampled-data loop of readings.md in one process: the offline simulator.

At each t_k = k dt: the plant gives y_k; the observer's estimate at t_k is known; the diagnoser adds
e0_k and decides; the controller computes u_k with the law chosen at t_k; then plant, observer and the
controller's filters each take one RK4 step over [t_k, t_{k+1}] with their inputs held. The ROS nodes
run exactly these calls, so a lockstep graph reproduces this loop to round-off.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ftc_core.parameters.schema import ParameterSet
from ftc_core.scheme.backstepping import BacksteppingController
from ftc_core.scheme.evaluation import Diagnoser
from ftc_core.scheme.guard import Divergence, check_bound
from ftc_core.scheme.observer import Observer
from ftc_core.scheme.plant import Plant, Scenario

# The series a full recording keeps (name -> width); calibration keeps none.
SERIES = ("t", "x", "y", "x0", "xhat", "dhat", "nn", "fault_nn", "weight_norms", "e0", "P", "P_raw", "flag",
          "raw_flag", "u")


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
        out["max_abs_u_after_arm"] = _finite_or_none(np.max(np.abs(u[armed]))) if armed.any() else None
        out["u0"] = _finite_or_none(u[0])
    return out


def _finite_or_none(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def simulate(params: ParameterSet, *, duration: float | None = None, scenario: Scenario | None = None,
             batch: int = 1, ftc: bool | None = None, record: bool = True, threshold=None, raw_threshold=None,
             command_delay: int = 0, progress=None) -> SimResult:
    """Run the loop for duration/dt steps. `scenario` sets the per-run draws (default: nominal, B = batch).

    `command_delay` d: the plant and the observer get u_{k-d} (0 for k < d) instead of u_k, as a loop
    with d steps of latency would (realtime mode on a slow machine); the recorded u is the controller's.

    Divergence (any state non-finite or beyond state_bound, or |u| beyond command_bound) stops the run
    at that step and is reported in the result, never as NaN figures.
    """
    plant_p, obs_p, diag_p, ctrl_p = (params[n] for n in ("plant_sim", "observer", "diagnoser", "controller"))
    dt = obs_p["dt"]
    duration = plant_p["duration"] if duration is None else duration
    steps = int(round(duration / dt))
    scenario = scenario or Scenario.nominal(plant_p, batch)
    B = scenario.batch
    ftc = ctrl_p["ftc_enabled"] if ftc is None else ftc

    plant = Plant(plant_p, dt, scenario)
    observer = Observer(obs_p, B)
    diagnoser = Diagnoser(diag_p, B, threshold, raw_threshold)
    controller = BacksteppingController(ctrl_p, B)
    n = observer.n
    bound, u_bound = plant_p["state_bound"], ctrl_p["command_bound"]
    state_names = [f"x{i}" for i in range(1, n + 1)]
    arm_time = diag_p["arm_time"]
    sup_P = np.full(B, -np.inf)
    sup_P_raw = np.full(B, -np.inf)

    series: dict[str, np.ndarray] = {}
    if record:
        width = {"x": (n,), "xhat": (n + 1,), "dhat": (n + 1,), "nn": (n,), "weight_norms": (n + 1,)}
        for name in SERIES[1:]:
            dtype = bool if name in ("flag", "raw_flag") else float
            series[name] = np.zeros((steps, B) + width.get(name, ()), dtype)
        series["t"] = np.arange(steps) * dt

    result = SimResult(dt, 0, scenario.fault_time.copy(), diagnoser.detector.detection_time,
                       diagnoser.raw_detector.detection_time, diagnoser.detector.threshold,
                       diagnoser.raw_detector.threshold, arm_time, sup_P, sup_P_raw, series=series)
    if command_delay < 0:
        raise ValueError(f"command_delay: {command_delay} must be >= 0")
    pending = deque(np.zeros(B) for _ in range(command_delay))     # commands not yet applied
    start = time.perf_counter()
    for k in range(steps):
        t = k * dt
        y = plant.measure(t)
        est = observer.estimate()
        P, P_raw, flag, raw_flag = diagnoser.update(t, est.e0, y - est.xhat[:, 1])
        if t >= arm_time:
            np.maximum(sup_P, P, out=sup_P)
            np.maximum(sup_P_raw, P_raw, out=sup_P_raw)
        faulty = flag & ftc
        u = controller.command(est, faulty)
        message = (check_bound("plant state", state_names, plant.x.ravel(), bound, t, k)
                   or check_bound("observer state", ["observer"], observer.state.ravel(), bound, t, k)
                   or check_bound("command", ["u"], u, u_bound, t, k))
        if record:
            for name, value in (("x", plant.x), ("y", y), ("x0", est.x0), ("xhat", est.xhat), ("dhat", est.dhat),
                                ("nn", est.nn), ("fault_nn", est.fault_nn), ("weight_norms", est.weight_norms),
                                ("e0", est.e0), ("P", P), ("P_raw", P_raw), ("flag", flag),
                                ("raw_flag", raw_flag), ("u", u)):
                series[name][k] = value
        if message:
            result.diverged, result.diverged_at, result.divergence = True, t, message
            break
        applied = u
        if command_delay:
            pending.append(u)
            applied = pending.popleft()
        plant.step(t, applied)
        observer.step(t, y, applied, faulty)
        controller.advance()
        result.steps = k + 1
        if progress is not None and k % 1000 == 0:
            progress(k, steps)
    result.wall_s = time.perf_counter() - start
    if record and result.diverged:
        # keep the diverging sample itself (it is what the guard saw), but nothing after it
        series["t"] = series["t"][: result.steps + 1]
        for name in SERIES[1:]:
            series[name] = series[name][: result.steps + 1]
    return result


def calibrate_threshold(params: ParameterSet, runs: int, *, seed: int, duration: float | None = None,
                        margin: float = 0.0, batch_size: int = 50, **randomization) -> dict:
    """P_th as the sup of P over `runs` randomised fault-free runs after t_arm (readings.md), times (1 + margin)."""
    rng = np.random.default_rng(seed)
    sups, raw_sups = [], []
    done = 0
    while done < runs:
        b = min(batch_size, runs - done)
        scenario = Scenario.randomized(params["plant_sim"], rng, b, fault=False, **randomization)
        res = simulate(params, duration=duration, scenario=scenario, record=False)
        if res.diverged:
            raise Divergence(f"calibration run diverged: {res.divergence}")
        sups.extend(res.sup_P_after_arm.tolist())
        raw_sups.extend(res.sup_P_raw_after_arm.tolist())
        done += b
    return {
        "threshold": max(sups) * (1.0 + margin),
        "raw_threshold": max(raw_sups) * (1.0 + margin),
        "runs": runs, "seed": seed, "margin": margin,
        "sup_per_run": sups, "raw_sup_per_run": raw_sups,
    }
