"""Long lockstep run of the whole graph (not a test; prints figures): no step lost, memory flat.

The recorder and the four nodes are started as ftc-launch starts them (wait_for_recorder, the
recorder's back-pressure), by hand, so that the resident set size (VmRSS) of each process can be
sampled from /proc while the loop runs at its maximum lockstep rate. Printed: steps/s, the RSS of
each process after the warm-up and at the end (and its largest value), and the step accounting of
the bag (every loop topic and /clock must hold every step, with contiguous stamps, and the recorder
must report no DDS loss).

    python bench/bench_long_run.py [--steps 200000] [--warmup 5000] [--keep DIR]

On this 2-core machine the graph runs at a few hundred steps/s, so the default 200,000 steps
(200 s of simulated time at dt = 1 ms) take 10 to 15 minutes.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "graph"))   # rosgraph: the graph tests' helpers
import numpy as np  # noqa: E402
from rosgraph import domain_id, executable, ros_env, signal_group, start, stop  # noqa: E402

from ftc_core.graph import topics  # noqa: E402
from ftc_core.graph.cdr import deserialize_joint_state
from ftc_core.scheme.parameter_set import load_parameter_file  # noqa: E402
from ftc_core.recording.reader import BagReader  # noqa: E402
from ftc_core.analysis.runs import parameters_text  # noqa: E402

ROLES = {"recorder": ("ftc_bag", "recorder_node"), "observer": ("ftc_observer", "observer_node"),
         "diagnoser": ("ftc_diagnoser", "diagnoser_node"), "controller": ("ftc_controller", "controller_node"),
         "plant_sim": ("ftc_plant_sim", "plant_sim_node")}


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def recorded_steps(log: Path) -> float:
    """The recorder's last progress line (sim time [s])."""
    try:
        lines = [l for l in log.read_text().splitlines() if l.startswith("recorder: t=")]
    except OSError:
        return -1.0
    return float(lines[-1].split("t=", 1)[1].split()[0]) if lines else -1.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--warmup", type=int, default=5000, help="steps before the first RSS sample")
    ap.add_argument("--period", type=float, default=2.0, help="RSS sampling period [s of wall time]")
    ap.add_argument("--keep", help="keep the run (bag, logs) in this directory")
    args = ap.parse_args()

    tmp = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="ftc_long_"))
    tmp.mkdir(parents=True, exist_ok=True)
    params = load_parameter_file(ROOT / "config" / "practical.yaml").with_overrides(duration=args.steps * 1e-3)
    dt = params["plant_sim"]["dt"]
    path = tmp / "long.yaml"
    path.write_text(parameters_text(params))
    bag = tmp / "bag"
    env = ros_env(domain_id(62, 71))
    end_topics = "[" + ",".join(topics.LOOP_TOPICS + (topics.CLOCK,)) + "]"
    common = ["--ros-args", "--params-file", str(path)]
    procs = {}
    print(f"bench_long_run: {args.steps} lockstep steps (dt = {dt:g} s), run in {tmp}", flush=True)
    samples: dict[str, list[float]] = {role: [] for role in ROLES}
    try:
        procs["recorder"] = start([executable(*ROLES["recorder"]), *common, "-p", f"output:={bag}",
                                   "-p", "graph_mode:=lockstep", "-p", f"end_time:={(args.steps - 1) * dt!r}",
                                   "-p", f"end_topics:={end_topics}", "-p", f"metadata_file:={path}"],
                                  env, log=tmp / "recorder.log")
        time.sleep(1.0)
        for role in ("observer", "diagnoser", "controller", "plant_sim"):
            procs[role] = start([executable(*ROLES[role]), *common, "-p", "wait_for_recorder:=true"], env,
                                log=tmp / f"{role}.log")
        started = None
        warm_t = None
        while procs["plant_sim"].poll() is None:
            time.sleep(args.period)
            t = recorded_steps(tmp / "recorder.log")
            if started is None and t >= args.warmup * dt:
                started, warm_t = time.monotonic(), t
            if started is not None:
                for role, p in procs.items():
                    rss = rss_mb(p.pid) if p.poll() is None else float("nan")
                    if rss == rss:                     # not NaN: the process is still there
                        samples[role].append(rss)
                rate = (t - warm_t) / dt / max(time.monotonic() - started, 1e-9)
                print(f"  t = {t:8.1f} s  {rate:6.0f} steps/s  RSS [MB] "
                      + " ".join(f"{r}={samples[r][-1]:.0f}" for r in procs if samples[r]), flush=True)
            if any(p.poll() not in (None, 0) for p in procs.values()):
                break
        wall = time.monotonic() - (started or time.monotonic())
        t_end = recorded_steps(tmp / "recorder.log")
        codes = {role: p.poll() for role, p in procs.items()}
        try:
            procs["recorder"].wait(60)        # ends by itself once the last step is recorded
        except Exception:  # noqa: BLE001
            signal_group(procs["recorder"], 2)
            procs["recorder"].wait(30)
    finally:
        stop(*procs.values())
    print(f"\nexit codes: {codes} (recorder after the end: {procs['recorder'].returncode})")
    if warm_t is not None and wall > 0:
        print(f"rate after the warm-up: {(t_end - warm_t) / dt / wall:.0f} steps/s over {wall:.0f} s")

    print("\nRSS [MB]       after warm-up     end     max   growth")
    for role, values in samples.items():
        if values:
            v = np.array(values)
            print(f"  {role:<11} {v[0]:12.1f} {v[-1]:8.1f} {np.nanmax(v):7.1f} {v[-1] - v[0]:+8.1f}")

    reader = BagReader(bag)
    print(f"\nbag: {reader.path} ({reader.path.stat().st_size / 1e6:.0f} MB), truncated: {reader.truncated}")
    lost = {k: v for k, v in reader.metadata.get("ftc_ros_recorder", {}).items() if k.startswith("lost")}
    print(f"recorder: ended by {reader.metadata.get('ftc_ros_recorder', {}).get('ended_by')}, DDS loss {lost}")
    ok = not reader.truncated
    for topic in topics.LOOP_TOPICS + (topics.CLOCK,):
        count = reader.counts.get(topic, 0)
        ok &= count == args.steps
        print(f"  {topic:<28} {count:8d} of {args.steps}")
    stamps = [deserialize_joint_state(d)[0] for _, _, d in reader.messages([topics.COMMAND])]
    contiguous = stamps == [k * int(round(dt * 1e9)) for k in range(args.steps)]
    print(f"  command stamps contiguous 0..{args.steps - 1}: {contiguous}")
    ok &= contiguous
    growth = {r: v[-1] - v[0] for r, v in samples.items() if len(v) > 1}
    flat = all(g < 20.0 for g in growth.values())
    print(f"\nno step lost: {ok}; memory flat (growth < 20 MB per process): {flat}")
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if ok and flat else 1


if __name__ == "__main__":
    sys.exit(main())
