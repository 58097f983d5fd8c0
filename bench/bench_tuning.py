"""Benchmark of the offline tuner: 100 bags x 10 windows.

    python bench/bench_tuning.py [--bags DIR] [--runs 50] [--duration 10]

Makes the bags once with ftc-montecarlo (50 fault-free + 50 faulty 10 s runs of config/practical.yaml,
faults in [6, 8] s; about a minute) into DIR (default: a temporary directory; an existing DIR with bags
is reused), then times reading them, the sweep over 10 windows (and with the comparison detector), and
ftc-tune end to end without plots.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WINDOWS = [0.1, 0.2, 0.25, 0.3, 0.4, 0.5, 0.75, 1.0, 1.5, 2.0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bags", help="directory for the bags (reused when it holds them)")
    ap.add_argument("--runs", type=int, default=50, help="fault-free runs, and as many faulty (default 50)")
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    from ftc_core.analysis import tuning

    tmp = None
    if args.bags is None:
        tmp = tempfile.TemporaryDirectory(prefix="bench_tuning_")
        bags = Path(tmp.name)
    else:
        bags = Path(args.bags)
    if not list(bags.rglob("*.mcap")):
        start = time.perf_counter()
        params = str(ROOT / "config" / "practical.yaml")
        subprocess.run([sys.executable, "-m", "ftc_core.cli.montecarlo", "--params", params,
                        "--runs", str(args.runs), "--duration", str(args.duration), "--fault-time-range", "6,8",
                        "--out", str(bags), "--fresh-runs", "1", "--batch-size", "25", "--quiet"],
                       check=True, stdout=subprocess.DEVNULL)
        print(f"made {2 * args.runs} bags of {args.duration:g} s in {time.perf_counter() - start:.1f} s -> {bags}")
    paths = tuning.bag_paths([bags])

    start = time.perf_counter()
    runs = tuning.load_runs(paths)
    read = time.perf_counter() - start
    start = time.perf_counter()
    settings = tuning.sweep(runs, WINDOWS)
    sweep = time.perf_counter() - start
    start = time.perf_counter()
    tuning.sweep(runs, WINDOWS, raw=True)
    sweep_raw = time.perf_counter() - start
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "ftc_core.cli.tune", str(bags), "--windows", ",".join(map(str, WINDOWS)),
                    "--out", str(bags / "tuning"), "--no-plots", "--quiet"], check=True, stdout=subprocess.DEVNULL)
    cli = time.perf_counter() - start
    steps = sum(r.steps for r in runs)
    print(f"{len(runs)} bags ({steps:,} steps), {len(WINDOWS)} windows:")
    print(f"  read the bags            {read:6.2f} s  ({1e3 * read / len(runs):.0f} ms per bag)")
    print(f"  sweep, e0                {sweep:6.2f} s  ({len(runs) * len(WINDOWS)} P series)")
    print(f"  sweep, e0 and raw        {sweep_raw:6.2f} s  ({2 * len(runs) * len(WINDOWS)} P series)")
    print(f"  ftc-tune end to end      {cli:6.2f} s  (no plots)")
    best = tuning.choose(settings)
    print(f"  chosen T = {best.window:g} s, P_th = {best.threshold:.6g}, median delay {best.delay_stats()[1]:.3f} s")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
