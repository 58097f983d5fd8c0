"""The scheme on a plant it does not know: the MuJoCo one-link robot (docs/robot.md).

1. The engines agree: mjcf/one_link.xml in MuJoCo against the compiled (52) without its artificial terms,
   10 s open loop at dt = 1 ms, the largest |x1| difference.
2. config/mujoco_robot.yaml (mjcf/one_link_other.xml: other friction, armature and motor than (52)):
   P_th calibrated as the sup of P after arm_time over --runs randomised fault-free MuJoCo runs; then
   --runs fresh fault-free runs (false alarms), --runs faulty runs with the fault time drawn in 15..25 s
   (detections, delays) with FTC and the same runs without FTC (rms x1 over the last 10 s).

    python bench/bench_robot.py --runs 16 [--margin 0.2]          # about 10 min on 2 quiet cores
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ftc_core.scheme.parameter_set import load_parameter_file, parse_parameters
from ftc_core.plants.mujoco_link import MujocoOneLinkPlant
from ftc_core.scheme.plant import Plant, Scenario
from ftc_core.scheme.simulation import calibrate_threshold, simulate

CONFIG = Path(__file__).resolve().parents[1] / "config" / "mujoco_robot.yaml"


def engines_agree(dt: float = 1e-3, duration: float = 10.0) -> float:
    off = {"noise_amplitude": 0.0, "disturbance_amplitude": [0.0, 0.0, 0.0], "fault_enabled": False}
    plants = []
    for model in ("ftc_core.plants.physical_one_link:PhysicalOneLink", "mujoco_one_link"):
        p = parse_parameters({"plant_sim": {"ros__parameters": {"model": model, **off}}})["plant_sim"]
        plants.append((Plant if model != "mujoco_one_link" else MujocoOneLinkPlant)(p, dt, Scenario.nominal(p)))
    worst = 0.0
    for k in range(int(round(duration / dt))):
        u = np.array([1.0 + 2.0 * np.sin(1.3 * k * dt)])
        for plant in plants:
            plant.step(k * dt, u)
        worst = max(worst, abs(plants[0].x[0, 0] - plants[1].x[0, 0]))
    return worst


def rms_last_10s(result) -> np.ndarray:
    t, x1 = result.series["t"], result.series["x"][:, :, 0]
    last = t >= t[-1] - 10.0 + 0.5 * result.dt
    return np.sqrt(np.mean(x1[last] ** 2, axis=0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=16)
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--margin", type=float, default=0.0, help="P_th = sup * (1 + margin), as ftc-calibrate --margin")
    args = ap.parse_args()
    load = open("/proc/loadavg").read().split()[:3]
    print(f"load average at start: {' '.join(load)}")
    started = time.perf_counter()
    print(f"engines: max |x1 MuJoCo - x1 built-in| over 10 s open loop at dt = 1 ms: {engines_agree():.3g}")

    params = load_parameter_file(CONFIG).with_overrides(duration=args.duration)
    N = args.runs
    calibration = calibrate_threshold(params, N, seed=1, batch_size=N, margin=args.margin)
    P_th, raw_th = calibration["threshold"], calibration["raw_threshold"]
    print(f"P_th = sup P after arm_time over {N} fault-free MuJoCo runs (seed 1)"
          f"{f' x (1 + {args.margin:g})' if args.margin else ''}: {P_th:.6g} (comparison detector: {raw_th:.6g})")

    rng = np.random.default_rng(2)
    plant_p = params["plant_sim"]
    fresh = Scenario.randomized(plant_p, rng, N, fault=False)
    res = simulate(params, scenario=fresh, record=False, threshold=P_th, raw_threshold=raw_th, ftc=False)
    false_alarms = int(np.isfinite(res.detection_time).sum())
    margin = float(np.max(res.sup_P_after_arm) / P_th)
    print(f"fresh fault-free runs (seed 2): {false_alarms} false alarm(s) of {N}; "
          f"largest sup P / P_th = {margin:.3f}")

    faulty = Scenario.randomized(plant_p, np.random.default_rng(3), N, fault=True, fault_time_range=(15.0, 25.0))
    rows = {}
    for ftc in (True, False):
        r = simulate(params, scenario=faulty, record=("x",), threshold=P_th, raw_threshold=raw_th, ftc=ftc)
        delay = r.detection_time - r.fault_time
        rows[ftc] = (r, delay, rms_last_10s(r))
    r, delay, rms_ftc = rows[True]
    detected = np.isfinite(delay) & (delay >= 0)
    early = np.isfinite(delay) & (delay < 0)
    rms_none = rows[False][2]
    print(f"faulty runs (seed 3, fault time in 15..25 s): detected {int(detected.sum())} of {N}, "
          f"{int(early.sum())} before the fault; delay median {np.median(delay[detected]):.3f} s, "
          f"max {np.max(delay[detected]):.3f} s" if detected.any() else f"faulty runs: none detected of {N}")
    print(f"rms x1 over the last 10 s: FTC mean {rms_ftc.mean():.4f} (max {rms_ftc.max():.4f}); "
          f"no FTC mean {rms_none.mean():.4f} (max {rms_none.max():.4f}); FTC lower in "
          f"{int((rms_ftc < rms_none).sum())} of {N} runs")
    print(f"diverged: FTC {rows[True][0].diverged}, no FTC {rows[False][0].diverged}")
    print(f"wall {time.perf_counter() - started:.0f} s; load average at the end: "
          f"{' '.join(open('/proc/loadavg').read().split()[:3])}")


if __name__ == "__main__":
    main()
