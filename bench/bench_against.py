"""This tree's offline loop and block calls against another revision's, side by side (not a test; prints ratios).

    python bench/bench_against.py [--against main] [--rounds 3] [--duration 40] [--batch 192]

The other revision's ftc_core is taken out of git (`git archive`) into a temporary folder; each
measurement runs in a fresh process with one tree or the other on PYTHONPATH, the trees alternating, so
that a change of the machine's load falls on both. Per tree, best of the rounds: ftc-sim's one run of the
practical preset (steps/s, recording every series and none), a batch on the SIMD lanes (run-steps/s), each
of wall time and per CPU second (what other jobs' load changes least), and the block calls the nodes make
once a step (us of CPU a call). Ratios are this tree / the other; the numba cache
of both trees is kept in ~/.cache/ftc_core-bench (keyed on each tree's sources), so only the first run compiles.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CACHE = Path.home() / ".cache" / "ftc_core-bench"

# Run in the child with one tree's ftc_core on the path; prints one JSON line.
CHILD = r'''
import json, sys, time
import numpy as np
from ftc_core.scheme.backstepping import BacksteppingController
from ftc_core.scheme.evaluation import Diagnoser
from ftc_core.scheme.guard import check_bound
from ftc_core.scheme.observer import Observer
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.scheme.plant import Plant, Scenario
from ftc_core.scheme.simulation import simulate

config, duration, batch = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
params = load_parameter_file(config)
out = {}
simulate(params, duration=0.01)
simulate(params, duration=0.01, batch=2)


def rates(name, run):
    wall, cpu = time.perf_counter(), time.process_time()
    steps = run()
    out[name] = steps / (time.perf_counter() - wall)
    out[name + " per CPU s"] = steps / (time.process_time() - cpu)


for record in (False, True):
    rates("one run, recording" if record else "one run", lambda: simulate(params, duration=duration, record=record).steps)
scenario = Scenario.randomized(params["plant_sim"], np.random.default_rng(1), batch, fault=False)
rates(f"batch of {batch}", lambda: batch * simulate(params, duration=2.0, scenario=scenario, record=False).steps)

plant_p = params["plant_sim"]
plant = Plant(plant_p, plant_p["dt"], Scenario.nominal(plant_p))
observer, controller = Observer(params["observer"]), BacksteppingController(params["controller"])
diagnoser = Diagnoser(params["diagnoser"])
flag, u = np.zeros(1, bool), np.zeros(1)
y = plant.measure(0.0)
est = observer.estimate()
calls = {
    "Plant.measure": lambda k: plant.measure(k * 1e-3),
    "Plant.step": lambda k: plant.step(k * 1e-3, u),
    "Observer.estimate": lambda k: observer.estimate(),
    "Observer.step": lambda k: observer.step(k * 1e-3, y, u, flag),
    "Diagnoser.update": lambda k: diagnoser.update(k * 1e-3, est.e0, y - est.xhat[:, 1]),
    "Controller.command": lambda k: controller.command(est, flag),
    "Controller.advance": lambda k: controller.advance(),
    "check_bound": lambda k: check_bound("observer state", ["observer"], observer.state.ravel(), 1e6, k * 1e-3, k),
}
for name, call in calls.items():
    call(0)
    best = float("inf")
    for _ in range(5):
        start = time.process_time()
        for k in range(1, 2001):
            call(k)
        best = min(best, (time.process_time() - start) / 2000 * 1e6)
    out[name + " [us]"] = best
print(json.dumps(out))
'''


def other_tree(rev: str, where: Path) -> Path:
    """ftc_core of revision `rev`, extracted below `where`."""
    archive = subprocess.run(["git", "-C", str(REPO), "archive", rev, "src/ftc_core"], capture_output=True, check=True)
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        tar.extractall(where, filter="data")
    return where / "src" / "ftc_core"


def measure(tree: Path, args) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(CACHE))
    proc = subprocess.run([sys.executable, "-c", CHILD, str(REPO / "config" / "practical.yaml"), str(args.duration),
                           str(args.batch)], capture_output=True, text=True, env=env, cwd=tempfile.gettempdir())
    if proc.returncode != 0:
        raise SystemExit(f"the measurement with {tree} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", default="main", help="the git revision to compare with (default: main)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=40.0, help="the one run's simulated seconds")
    ap.add_argument("--batch", type=int, default=192, help="runs of the batch (of 2 s)")
    args = ap.parse_args()
    load = "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    print(f"this tree ({REPO.name}) against {args.against}; {os.cpu_count()} cores, {load}", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench_against_") as tmp:
        trees = {"this": REPO / "src" / "ftc_core", args.against: other_tree(args.against, Path(tmp))}
        for tree in trees.values():          # compile or load both caches before anything is timed
            measure(tree, argparse.Namespace(duration=0.1, batch=8))
        best: dict[str, dict] = {name: {} for name in trees}
        for _ in range(args.rounds):
            for name, tree in trees.items():
                for key, value in measure(tree, args).items():
                    better = min if key.endswith("[us]") else max
                    best[name][key] = better(best[name].get(key, value), value)
    this, other = best["this"], best[args.against]
    print(f"{'':24s} {'this':>12s} {args.against:>12s} {'this / ' + args.against:>14s}")
    for key in this:
        unit = "us of CPU a call" if key.endswith("[us]") else ("steps" if key.startswith("one") else "run-steps")
        unit += "" if key.endswith("[us]") else (" per CPU s" if key.endswith("CPU s") else "/s")
        name = key.removesuffix(" [us]").removesuffix(" per CPU s")
        print(f"{name:24s} {this[key]:12,.1f} {other[key]:12,.1f} {this[key] / other[key]:14.3f}  ({unit})")
    print("load average {:.2f} {:.2f} {:.2f} at the end".format(*os.getloadavg()))


if __name__ == "__main__":
    main()
