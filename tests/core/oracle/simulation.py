"""The offline sampled-data loop written with the numpy classes of this oracle, one Python step at a time."""

from __future__ import annotations

import time
from collections import deque

import numpy as np

from ftc_core.scheme.parameter_set import ParameterSet
from ftc_core.scheme.guard import check_bound
from ftc_core.scheme.simulation import SERIES, SimResult
from oracle.backstepping import BacksteppingController
from oracle.evaluation import Diagnoser
from oracle.observer import Observer
from oracle.plant import Plant, Scenario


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
