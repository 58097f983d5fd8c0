"""Offline simulator speed: steps/s of one run and run-steps/s of batches (not a test; prints figures).

    python bench/bench_offline.py [--duration 40]
Targets from the issue: >= 10,000 steps/s for one run (40 s at dt = 1e-3 in under 4 s) and
>= 1e6 run-steps/s batched. Both are measured here in the same process.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from ftc_core.parameters.schema import load_parameter_file
from ftc_core.scheme.plant import Scenario
from ftc_core.scheme.simulation import simulate

CONFIG = Path(__file__).resolve().parents[1] / "config" / "practical.yaml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--batch-duration", type=float, default=2.0)
    args = ap.parse_args()
    params = load_parameter_file(CONFIG)
    print(f"machine: {os.cpu_count()} cores; numpy {np.__version__}")

    start = time.perf_counter()
    single = simulate(params, duration=args.duration)
    wall = time.perf_counter() - start
    rate = single.steps / wall
    print(f"one run, {args.duration:g} s at dt = 1e-3: {single.steps} steps in {wall:.2f} s = {rate:,.0f} steps/s "
          f"(target 10,000: {rate / 1e4:.2f}x)")
    start = time.perf_counter()
    simulate(params, duration=args.duration, record=False)
    wall = time.perf_counter() - start
    print(f"one run without recording the series: {single.steps / wall:,.0f} steps/s")

    best = 0.0
    for batch in (10, 50, 200, 1000):
        scenario = Scenario.randomized(params["plant_sim"], np.random.default_rng(batch), batch, fault=False)
        start = time.perf_counter()
        result = simulate(params, duration=args.batch_duration, scenario=scenario, record=False)
        wall = time.perf_counter() - start
        run_steps = batch * result.steps / wall
        best = max(best, run_steps)
        print(f"batch of {batch:5d} runs: {result.steps / wall:7,.0f} steps/s, {run_steps:12,.0f} run-steps/s")
    print(f"best batched: {best:,.0f} run-steps/s (target 1e6: {best / 1e6:.2f}x)")


if __name__ == "__main__":
    main()
