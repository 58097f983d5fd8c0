"""The sampled-data loop of scheme/simulation.py for a plant stepped in Python (a model with a
`python_plant`, such as the MuJoCo robot): the same blocks in the same order as the lockstep nodes.

At t_k: y_k from the plant; the observer's estimate at t_k; the diagnoser's P_k and decision; the
controller's u_k with the law of that decision, then its filters (16); the observer's step with y_k,
u_k and the decision held; the plant's step with u_k (u_{k-d} for both with a command delay d). The plant gets u_k times `command_scale` (the
robot adapter's scale), as the graph delivers it. Slower than the compiled loop (Python per step and
per run), the result is the same SimResult.
"""

from __future__ import annotations

import time

import numpy as np

from ftc_core.scheme.parameter_set import ParameterSet
from ftc_core.scheme.backstepping import BacksteppingController
from ftc_core.scheme.evaluation import Diagnoser
from ftc_core.scheme.guard import check_bound
from ftc_core.scheme.observer import Observer
from ftc_core.scheme.plant import Scenario


def simulate_python_plant(params: ParameterSet, model_class, *, duration: float | None = None,
                          scenario: Scenario | None = None, batch: int = 1, ftc: bool | None = None,
                          record: bool | tuple = True, threshold=None, raw_threshold=None, command_delay: int = 0,
                          progress=None, command_scale: float = 1.0, **_ignored):
    from ftc_core.scheme.simulation import SERIES, SimResult   # simulation dispatches here

    if command_delay < 0:
        raise ValueError(f"command_delay: {command_delay} must be >= 0")
    plant_p, obs_p, diag_p, ctrl_p = (params[n] for n in ("plant_sim", "observer", "diagnoser", "controller"))
    dt = obs_p["dt"]
    duration = plant_p["duration"] if duration is None else duration
    steps = int(round(duration / dt))
    scenario = scenario or Scenario.nominal(plant_p, batch)
    B, n = scenario.initial_state.shape
    ftc = ctrl_p["ftc_enabled"] if ftc is None else bool(ftc)
    plant = model_class.python_plant(plant_p, dt, scenario)
    observer = Observer(obs_p, B)
    controller = BacksteppingController(ctrl_p, B)
    diagnoser = Diagnoser(diag_p, B, threshold, raw_threshold)
    arm_time = diag_p["arm_time"]
    pending = [np.zeros(B)] * command_delay            # u_{k-d}: the commands not yet applied
    names = SERIES[1:] if record is True else (tuple(record) if record else ())
    series: dict[str, list] = {name: [] for name in names}
    sups = np.full((2, B), -np.inf)
    stop = None
    divergence = ""
    start = time.perf_counter()
    for k in range(steps):
        if progress is not None and k % 1000 == 0:
            progress(k, steps)
        t = k * dt
        y = plant.measure(t)
        est = observer.estimate()
        P, P_raw, flag, raw_flag = diagnoser.update(t, est.e0, y - est.xhat[:, 1])
        if t >= arm_time:
            np.maximum(sups[0], P, out=sups[0])
            np.maximum(sups[1], P_raw, out=sups[1])
        faulty = flag & ftc
        u = controller.command(est, faulty)
        values = {"x": plant.x.copy(), "y": y, "x0": est.x0, "xhat": est.xhat, "dhat": est.dhat, "nn": est.nn,
                  "fault_nn": est.fault_nn, "weight_norms": est.weight_norms, "e0": est.e0, "P": P,
                  "P_raw": P_raw, "flag": flag, "raw_flag": raw_flag, "u": u}
        for name in names:
            series[name].append(np.array(values[name], copy=True))
        divergence = (check_bound("plant state", list(plant.model.names) * B, plant.x.ravel(),
                                  np.tile(plant.model.state_bound, B), t, k)
                      or check_bound("observer state", ["observer"], observer.state.ravel(), plant_p["state_bound"], t, k)
                      or check_bound("command", ["u"], u, ctrl_p["command_bound"], t, k))
        if divergence:
            stop = k
            break
        controller.advance()
        if command_delay:
            pending.append(u)
            u = pending.pop(0)
        observer.step(t, y, u, faulty)
        plant.step(t, u * command_scale)
    kept = steps if stop is None else stop + 1
    out = {name: np.array(rows) for name, rows in series.items()}
    if names:
        out["t"] = np.arange(kept) * dt
    result = SimResult(dt, steps if stop is None else stop, scenario.fault_time.copy(),
                       diagnoser.detector.detection_time, diagnoser.raw_detector.detection_time,
                       diagnoser.detector.threshold, diagnoser.raw_detector.threshold, arm_time, sups[0], sups[1],
                       series=out)
    if stop is not None:
        result.diverged, result.diverged_at, result.divergence = True, stop * dt, divergence
    result.wall_s = time.perf_counter() - start
    return result
