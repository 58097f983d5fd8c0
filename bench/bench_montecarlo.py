"""Monte Carlo at scale: the figures of its targets, printed, not asserted.

    python bench/bench_montecarlo.py [--runs 1000] [--fresh-runs F] [--no-bags-only] [--bags-runs N] [--keep DIR]

1. Batched simulation (the runs of a batch on numba's threads, both cores): run-steps/s of wall time, and
   per second of CPU time (what the load of other jobs changes least), the SIMD lanes a batch runs
   against the one-run kernels over the same runs, and their ratio. Target 1e6 run-steps/s.
2. One 30 s run's bag: ``write_run_bag`` (a block of steps at a time) against the same messages through
   ``BagWriter.write`` one by one (the recorder's path), in the same run.
3. ``ftc-montecarlo --params config/practical.yaml --runs N --duration 30 --fault-time-range 15,25`` end to
   end, without bags and with bags (N fault-free + N faulty runs and, as the tool does by default, N fresh
   fault-free draws; targets for N = 1000: under 3 and under 10 minutes). The bags go to a temporary
   directory that is deleted afterwards (2000 bags of 30 s are about 18 GB).
The load average is printed before and after each part: on a machine shared with other work every
wall-clock figure is a fraction of the idle machine's.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ftc_core.graph import topics as T
from ftc_core.graph.cdr import serialize_clock, serialize_joint_state
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.analysis.runs import LOOP, RunData, parameters_text, write_run_bag
from ftc_core.recording.bag_writer import BagWriter
from ftc_core.scheme.plant import Scenario
from ftc_core.scheme.simulation import simulate

CONFIG = Path(__file__).resolve().parents[1] / "config" / "practical.yaml"


def load() -> str:
    return "load average {:.1f} {:.1f} {:.1f}".format(*os.getloadavg())


def batched(runs: int, duration: float) -> None:
    """The lane kernels (what a batch runs) against the one-run kernels over the same runs, alternated
    twice in this process, so that the ratio holds whatever the load."""
    params = load_parameter_file(CONFIG)
    scenario = Scenario.randomized(params["plant_sim"], np.random.default_rng(1), runs, fault=False)
    rates = {True: [], False: []}
    for lanes in (True, False):
        simulate(params, duration=0.01, scenario=scenario, record=False, lanes=lanes)    # numba's cache loaded
    for _ in range(2):
        for lanes in (True, False):
            wall, cpu = time.perf_counter(), time.process_time()
            result = simulate(params, duration=duration, scenario=scenario, record=False, lanes=lanes)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            steps = runs * result.steps
            rates[lanes].append((steps / wall, steps / cpu))
            print(f"batched simulation, {runs} runs of {duration:g} s, {'SIMD lanes' if lanes else 'one-run kernels'}: "
                  f"{steps / wall:,.0f} run-steps/s (target 1e6: {steps / wall / 1e6:.2f}x), {steps / cpu:,.0f} per "
                  f"CPU second ({load()})", flush=True)
    best = {k: (max(w for w, _ in v), max(c for _, c in v)) for k, v in rates.items()}
    print(f"lanes / one-run kernels, best of 2 each: {best[True][0] / best[False][0]:.2f} in wall time, "
          f"{best[True][1] / best[False][1]:.2f} per CPU second", flush=True)


def one_by_one(path: Path, run: RunData) -> None:
    """The run's messages through BagWriter.write, in the order write_run_bag writes them (no fault or
    detection message in between: a fault-free run)."""
    est = np.column_stack([run.x0, run.xhat, run.dhat, run.nn, run.fault_nn, run.e0, run.weight_norms])
    ev = np.column_stack([run.P, run.P_th, run.flag, run.P_raw, run.P_raw_th, run.raw_flag, run.e0,
                          run.window, run.armed]).astype(float)
    n = run.order
    with BagWriter(path, flush_interval=None, zstd_level=1) as w:
        for topic in T.GRAPH:
            if topic.name in (T.CLOCK, *LOOP):
                w.add_topic(topic.name, topic.type, [T.qos_for(topic.qos, True)])
        for k, ns in enumerate(run.stamp_ns.tolist()):
            w.write(T.CLOCK, serialize_clock(ns), ns)
            w.write(T.PLANT_STATE, serialize_joint_state(ns, T.state_names(n), run.x[k]), ns)
            w.write(T.MEASUREMENT, serialize_joint_state(ns, T.MEASUREMENT_NAMES, [run.y[k]]), ns)
            w.write(T.ESTIMATE, serialize_joint_state(ns, T.estimate_names(n), est[k]), ns)
            w.write(T.EVALUATION, serialize_joint_state(ns, T.EVALUATION_NAMES, ev[k]), ns)
            w.write(T.COMMAND, serialize_joint_state(ns, T.COMMAND_NAMES, (), effort=[run.u[k]]), ns)


def bag_writing(tmp: Path) -> None:
    params = load_parameter_file(CONFIG).with_overrides(duration=30.0)
    scenario = Scenario.randomized(params["plant_sim"], np.random.default_rng(2), 1, fault=False)
    run = RunData.from_sim(simulate(params, scenario=scenario), 0, params)
    text = parameters_text(params)
    write_run_bag(tmp / "warm.mcap", run, text)
    cpu = time.process_time()
    path = write_run_bag(tmp / "block.mcap", run, text)
    block = time.process_time() - cpu
    cpu = time.process_time()
    one_by_one(tmp / "one.mcap", run)
    single = time.process_time() - cpu
    messages = 6 * run.steps
    print(f"one 30 s run's bag ({messages:,} messages, {path.stat().st_size / 1e6:.1f} MB): write_run_bag "
          f"{block:.3f} s of CPU ({block / messages * 1e6:.2f} us a message), BagWriter.write one by one "
          f"{single:.2f} s ({single / messages * 1e6:.1f} us a message): {single / block:.0f}x ({load()})", flush=True)


def montecarlo(runs: int, out: Path | None, fresh_runs: int | None) -> None:
    command = [str(Path(sys.executable).with_name("ftc-montecarlo")), "--params", str(CONFIG), "--runs", str(runs),
               "--duration", "30", "--fault-time-range", "15,25", "--quiet"]
    command += ["--fresh-runs", str(fresh_runs)] if fresh_runs else []
    command += ["--out", str(out)] if out is not None else ["--no-bags"]
    before = load()
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - start
    used = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = used.ru_utime - children.ru_utime + used.ru_stime - children.ru_stime
    if proc.returncode != 0:
        print(f"ftc-montecarlo failed ({proc.returncode}): {proc.stderr.strip()}")
        return
    fresh = fresh_runs or runs
    simulated = (2 * runs + fresh) * 30_000 + 40_000     # N + N runs and the fresh draws of 30 s, the nominal run
    target = 600 if out is not None else 180
    size = sum(p.stat().st_size for p in out.glob("*/*.mcap")) / 1e9 if out is not None else 0.0
    print(f"ftc-montecarlo {runs} + {runs} runs of 30 s and {fresh} fresh draws, "
          + (f"with bags ({2 * runs} bags, {size:.1f} GB)" if out is not None else "without bags")
          + f": {wall:.1f} s, CPU {cpu:.0f} s ({simulated / wall:,.0f} run-steps/s end to end; target {target} s "
          f"for 1000 + 1000: {'met' if wall * 1000 / runs < target else 'not met'} at this rate); "
          f"before: {before}, after: {load()}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=1000, help="N of ftc-montecarlo (0: skip it)")
    ap.add_argument("--bags-runs", type=int, help="N of the run with bags (default: --runs)")
    ap.add_argument("--no-bags-only", action="store_true", help="ftc-montecarlo without bags only")
    ap.add_argument("--fresh-runs", type=int, help="ftc-montecarlo's --fresh-runs (default: N, as the tool)")
    ap.add_argument("--batch-runs", type=int, default=192, help="runs of the batched simulation (of 2 s)")
    ap.add_argument("--keep", type=Path, help="directory for the bags, kept (default: a temporary one, deleted)")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, {load()}", flush=True)
    batched(args.batch_runs, 2.0)
    with tempfile.TemporaryDirectory(prefix="bench_mc_") as tmp:
        bag_writing(Path(tmp))
    if args.runs > 0:
        montecarlo(args.runs, None, args.fresh_runs)
    if args.runs > 0 and not args.no_bags_only:
        out = args.keep or Path(tempfile.mkdtemp(prefix="bench_mc_bags_"))
        try:
            montecarlo(args.bags_runs or args.runs, out / "set", args.fresh_runs)
        finally:
            if args.keep is None:
                shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
