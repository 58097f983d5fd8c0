"""ftc-sweep on a local Dask cluster against the same sweep in one process (not a test; prints figures).

    python bench/bench_sweep.py [--points 20] [--runs 200] [--duration 30] [--workers 2]

A grid of `points` windows T (0.1 .. 2 s) of the practical preset, `runs` fault-free + `runs` faulty
runs at each, faults at U[0.5, 0.8] x duration. Times both end to end (the cluster's start-up
included), checks that they wrote the same table, and prints the ratio (target: <= 1.3).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CONFIG = Path(__file__).resolve().parents[1] / "config" / "practical.yaml"


def timed_sweep(spec: Path, out: Path, args, where: list[str]) -> float:
    command = [str(Path(sys.executable).with_name("ftc-sweep")), "--params", str(CONFIG), "--sweep", str(spec),
               "--runs", str(args.runs), "--duration", str(args.duration), "--fault-time-range",
               f"{0.5 * args.duration:g},{0.8 * args.duration:g}", "--out", str(out), "--no-plots", "--quiet", *where]
    start = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"ftc-sweep failed ({proc.returncode}): {proc.stderr.strip()}")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=20)
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    windows = ", ".join(f"{w:.4g}" for w in np.geomspace(0.1, 2.0, args.points))
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; {args.points} points x "
          f"({args.runs} + {args.runs}) runs of {args.duration:g} s")
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        spec = Path(tmp) / "spec.yaml"
        spec.write_text(f"sweep:\n  mode: grid\n  constants:\n    diagnoser.window: [{windows}]\n")
        here = timed_sweep(spec, Path(tmp) / "here", args, ["--in-process"])
        there = timed_sweep(spec, Path(tmp) / "dask", args, ["--workers", str(args.workers)])
        same = (Path(tmp) / "here" / "sweep.csv").read_text() == (Path(tmp) / "dask" / "sweep.csv").read_text()
    run_steps = 2 * args.points * args.runs * args.duration / 1e-3
    print(f"in process: {here:.1f} s ({run_steps / here:,.0f} run-steps/s); local Dask cluster of {args.workers} "
          f"workers: {there:.1f} s ({run_steps / there:,.0f} run-steps/s); Dask / in process = {there / here:.2f} "
          f"(target <= 1.3); same table: {same}")


if __name__ == "__main__":
    main()
