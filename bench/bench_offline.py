"""Offline simulator speed: steps/s of one run and run-steps/s of batches (not a test; prints figures).

    python bench/bench_offline.py [--duration 40] [--batch-duration 2] [--montecarlo-runs 1000] [--no-bags-only]

Targets: >= 200,000 steps/s for one run of the practical 40 s scenario (dt = 1e-3) and
>= 1e6 run-steps/s batched on 2 cores. Context: the numpy implementation the compiled kernels replaced ran
about 3,300 steps/s for one run (some 600 small numpy calls per step) and about 1.8e5 run-steps/s batched.
Start-up (numba compiling the kernels, or loading them from its cache) is timed separately: the first
simulate() call of this process, on a 10-step run.

Then both cores through numba's prange over the runs of one batch against two processes with one
numba thread each, a batch each (same runs, same total); then ftc-montecarlo end to end with N fault-free
+ N faulty 30 s runs of the practical preset (and N fresh draws), without bags and with bags (target:
N = 1000 in under 3 and under 10 minutes). --montecarlo-runs 0 skips that part.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numba
import numpy as np

from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.scheme.plant import Scenario
from ftc_core.scheme.simulation import simulate

CONFIG = Path(__file__).resolve().parents[1] / "config" / "practical.yaml"


def timed(**kwargs) -> tuple[float, object]:
    start = time.perf_counter()
    result = simulate(**kwargs)
    return time.perf_counter() - start, result


def _batch_run_steps(batch: int, seed: int, duration: float) -> int:
    params = load_parameter_file(CONFIG)
    scenario = Scenario.randomized(params["plant_sim"], np.random.default_rng(seed), batch, fault=False)
    return batch * simulate(params, duration=duration, scenario=scenario, record=False).steps


def threads_against_processes(batch: int, duration: float) -> None:
    """2 x `batch` runs: one batch of 2 batch on numba's threads, or 2 processes (1 thread each) of `batch`."""
    start = time.perf_counter()
    steps = _batch_run_steps(2 * batch, 1, duration)
    threads = steps / (time.perf_counter() - start)
    os.environ["NUMBA_NUM_THREADS"] = "1"              # read by the worker processes as they start
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        list(pool.map(_batch_run_steps, [1, 1], [0, 0], [0.01, 0.01]))     # start-up and cache load
        start = time.perf_counter()
        steps = sum(pool.map(_batch_run_steps, [batch, batch], [1, 2], [duration, duration]))
        processes = steps / (time.perf_counter() - start)
    del os.environ["NUMBA_NUM_THREADS"]
    print(f"both cores, {2 * batch} runs of {duration:g} s: numba threads (prange) {threads:,.0f} run-steps/s, "
          f"2 processes x 1 thread {processes:,.0f} run-steps/s (threads / processes = {threads / processes:.2f})")


def montecarlo(runs: int, bags: bool) -> None:
    with tempfile.TemporaryDirectory(prefix="bench_mc_") as tmp:
        command = [str(Path(sys.executable).with_name("ftc-montecarlo")), "--params", str(CONFIG), "--runs", str(runs),
                   "--duration", "30", "--fault-time-range", "15,25", "--quiet"]
        command += ["--out", tmp] if bags else ["--no-bags"]
        start = time.perf_counter()
        proc = subprocess.run(command, capture_output=True, text=True)
        wall = time.perf_counter() - start
    if proc.returncode != 0:
        print(f"ftc-montecarlo failed ({proc.returncode}): {proc.stderr.strip()}")
        return
    simulated = 3 * runs * 30_000 + 40_000               # N + N + N fresh runs of 30 s, and the nominal run
    target = 600 if bags else 180
    print(f"ftc-montecarlo {runs} + {runs} runs of 30 s (+ {runs} fresh), {'with' if bags else 'without'} bags: "
          f"{wall:.1f} s ({simulated / wall:,.0f} run-steps/s end to end; target {target} s for 1000: "
          f"{'met' if wall * 1000 / runs < target else 'not met'} at this rate)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--batch-duration", type=float, default=2.0)
    ap.add_argument("--montecarlo-runs", type=int, default=1000, help="N of the ftc-montecarlo part (0: skip it)")
    ap.add_argument("--no-bags-only", action="store_true", help="ftc-montecarlo without bags only")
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
    threads_against_processes(50, args.batch_duration)
    if args.montecarlo_runs > 0:
        montecarlo(args.montecarlo_runs, bags=False)
        if not args.no_bags_only:
            montecarlo(args.montecarlo_runs, bags=True)


if __name__ == "__main__":
    main()
