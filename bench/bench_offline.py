"""Offline simulator speed: steps/s of one run and run-steps/s of batches (not a test; prints figures).

    python bench/bench_offline.py [--duration 40] [--batch-duration 2]

Targets from issue 11: >= 200,000 steps/s for one run of the practical 40 s scenario (dt = 1e-3) and
>= 1e6 run-steps/s batched on 2 cores. Context: the numpy implementation the compiled kernels replaced ran
about 3,300 steps/s for one run (some 600 small numpy calls per step) and about 1.8e5 run-steps/s batched.
Start-up (numba compiling the kernels, or loading them from its cache) is timed separately: the first
simulate() call of this process, on a 10-step run.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numba
import numpy as np

from ftc_core.parameters.schema import load_parameter_file
from ftc_core.scheme.plant import Scenario
from ftc_core.scheme.simulation import simulate

CONFIG = Path(__file__).resolve().parents[1] / "config" / "practical.yaml"


def timed(**kwargs) -> tuple[float, object]:
    start = time.perf_counter()
    result = simulate(**kwargs)
    return time.perf_counter() - start, result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--batch-duration", type=float, default=2.0)
    args = ap.parse_args()
    params = load_parameter_file(CONFIG)
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; numpy {np.__version__}, "
          f"numba {numba.__version__} ({numba.config.NUMBA_NUM_THREADS} threads)")
    wall, _ = timed(params=params, duration=0.01)
    print(f"start-up (first call: compile, or load from the cache {numba.config.CACHE_DIR}): {wall:.2f} s")

    for record in (True, False):
        wall, single = timed(params=params, duration=args.duration, record=record)
        rate = single.steps / wall
        print(f"one run, {args.duration:g} s at dt = 1e-3, {'recording every series' if record else 'no recording'}: "
              f"{single.steps} steps in {wall:.3f} s = {rate:,.0f} steps/s "
              f"(target 200,000: {rate / 2e5:.2f}x; numpy was ~3,300)")
        if record:
            print(f"  detection at {single.detection_time[0]:.3f} s")

    best = 0.0
    for batch in (10, 50, 200, 1000):
        scenario = Scenario.randomized(params["plant_sim"], np.random.default_rng(batch), batch, fault=False)
        wall, result = timed(params=params, duration=args.batch_duration, scenario=scenario, record=False)
        run_steps = batch * result.steps / wall
        best = max(best, run_steps)
        print(f"batch of {batch:5d} runs: {result.steps / wall:9,.0f} steps/s, {run_steps:12,.0f} run-steps/s")
    print(f"best batched: {best:,.0f} run-steps/s (target 1e6: {best / 1e6:.2f}x; numpy was ~1.8e5)")


if __name__ == "__main__":
    main()
