"""Realtime soak of the whole graph (not a test; prints figures): is the memory of each process flat
once warmed up, or does it grow for as long as the run lasts?

The recorder and the four loop nodes are started as ftc-launch starts them, in realtime mode (the
plant on the wall clock at dt = 5 ms, 200 Hz, the rate a 2-core machine keeps up with), and the
resident set size (VmRSS) of each process is sampled from /proc every --period seconds. A leak grows
at a steady rate for the whole run; warm-up (allocator arenas, DDS history buffers filling to their
depth, numba's first calls) grows at the start and stops. So the run is cut in thirds and the growth
rate of each process is printed for each third, in MB per minute: a leak shows the same rate in the
last third as in the second, warm-up a rate near zero there.

    python bench/bench_realtime_soak.py [--duration 300] [--dt 0.005] [--period 10] [--keep DIR] [--domain ID]

Printed: RSS per process at every sample (one line each), then the table of growth per third.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "graph"))
import numpy as np  # noqa: E402
from rosgraph import domain_id, executable, ros_env, signal_group, start, stop  # noqa: E402

from ftc_core.graph import topics  # noqa: E402
from ftc_core.scheme.parameter_set import load_parameter_file  # noqa: E402
from ftc_core.recording.reader import BagReader  # noqa: E402
from ftc_core.analysis.runs import parameters_text  # noqa: E402

from bench_long_run import ROLES, rss_mb  # noqa: E402  (the long lockstep run's process table and RSS probe)


def load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def warmed_up(directory: Path, roles, timeout: float = 180.0) -> None:
    """Until each role's log says its realtime process is ready (kernels loaded, priority set)."""
    deadline = time.monotonic() + timeout
    for role in roles:
        log = directory / f"{role}.log"
        while "realtime process:" not in (log.read_text() if log.exists() else ""):
            if time.monotonic() > deadline:
                raise SystemExit(f"bench_realtime_soak: {role} not ready after {timeout:g} s")
            time.sleep(0.2)


def growth_per_third(t_min: np.ndarray, rss: np.ndarray) -> list[float]:
    """The least-squares slope [MB/min] of RSS over each third of the run."""
    edges = np.linspace(t_min[0], t_min[-1], 4)
    slopes = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        part = (t_min >= lo) & (t_min <= hi) & np.isfinite(rss)
        slopes.append(float(np.polyfit(t_min[part], rss[part], 1)[0]) if part.sum() >= 2 else float("nan"))
    return slopes


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=300.0, help="simulated = wall seconds of the run")
    ap.add_argument("--dt", type=float, default=0.005)
    ap.add_argument("--period", type=float, default=10.0, help="RSS sampling period [s of wall time]")
    ap.add_argument("--keep", help="keep the run (bag, logs) in this directory")
    ap.add_argument("--domain", type=int, help="ROS_DOMAIN_ID (default: a free one of 62-71)")
    args = ap.parse_args()

    tmp = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="ftc_soak_"))
    tmp.mkdir(parents=True, exist_ok=True)
    params = load_parameter_file(ROOT / "config" / "practical.yaml").with_overrides(
        dt=args.dt, lockstep=False, duration=args.duration)
    # as tests/test_realtime_graph.py: no decision (the practical P_th is calibrated at dt = 1 ms), and
    # timeouts of 0.2 s, since the machine is shared and a hiccup is not what is measured here
    params = params.with_overrides(node="diagnoser", arm_time=1e6)
    params = params.with_overrides(node="plant_sim", command_timeout=0.2)
    for role in ("observer", "diagnoser", "controller"):
        params = params.with_overrides(node=role, input_timeout=0.2)
    path = tmp / "soak.yaml"
    path.write_text(parameters_text(params))
    bag = tmp / "bag"
    env = ros_env(args.domain if args.domain is not None else domain_id(62, 71))
    steps = int(round(args.duration / args.dt))
    end_topics = "[" + ",".join(topics.LOOP_TOPICS + (topics.CLOCK,)) + "]"
    common = ["--ros-args", "--params-file", str(path)]
    print(f"bench_realtime_soak: realtime, dt = {args.dt:g} s ({1 / args.dt:.0f} Hz), {args.duration:g} s, "
          f"RSS every {args.period:g} s; load at start {load()}; run in {tmp}", flush=True)
    procs = {}
    times: list[float] = []
    samples: dict[str, list[float]] = {role: [] for role in ROLES}
    codes = {}
    try:
        procs["recorder"] = start([executable(*ROLES["recorder"]), *common, "-p", f"output:={bag}",
                                   "-p", "graph_mode:=realtime", "-p", f"end_time:={(steps - 1) * args.dt!r}",
                                   "-p", f"end_topics:={end_topics}", "-p", f"metadata_file:={path}"],
                                  env, log=tmp / "recorder.log")
        time.sleep(2.0)
        for role in ("observer", "diagnoser", "controller", "plant_sim"):
            if role == "plant_sim":        # once the others have loaded their kernels: a loaded machine takes
                warmed_up(tmp, ("observer", "diagnoser", "controller"))    # seconds, while the plant would run
            procs[role] = start([executable(*ROLES[role]), *common, "-p", "wait_for_recorder:=true"], env,
                                log=tmp / f"{role}.log")
        started = time.monotonic()
        while procs["plant_sim"].poll() is None:
            time.sleep(args.period)
            if procs["plant_sim"].poll() == 0:
                break                     # the run is over: the others are tearing down, not running
            times.append(time.monotonic() - started)
            for role, p in procs.items():
                samples[role].append(rss_mb(p.pid) if p.poll() is None else float("nan"))
            print(f"  {times[-1]:6.0f} s  RSS [MB] " + " ".join(f"{r}={samples[r][-1]:.1f}" for r in procs)
                  + f"  load {load()}", flush=True)
            if any(p.poll() not in (None, 0) for p in procs.values()):
                break
        codes = {role: p.poll() for role, p in procs.items()}
        try:
            procs["recorder"].wait(60)        # ends by itself once the last step is recorded
        except Exception:  # noqa: BLE001
            signal_group(procs["recorder"], 2)
            procs["recorder"].wait(30)
    finally:
        stop(*procs.values())
    print(f"\nexit codes: {codes} (recorder after the end: {procs['recorder'].returncode}); load at end {load()}")

    t_min = np.array(times) / 60.0
    print("\nRSS [MB]       first    last     max   growth [MB/min] in each third of the run")
    for role, values in samples.items():
        v = np.array(values)
        if v.size < 6:
            continue
        slopes = growth_per_third(t_min, v)
        print(f"  {role:<11} {v[0]:6.1f} {v[-1]:7.1f} {np.nanmax(v):7.1f}   "
              + "  ".join(f"{s:+6.3f}" for s in slopes))
    reader = BagReader(bag)
    print(f"\nbag: {reader.completeness.describe(reader.path) or 'complete'}; "
          + ", ".join(f"{t} {reader.counts.get(t, 0)}" for t in (topics.MEASUREMENT, topics.COMMAND)))
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
