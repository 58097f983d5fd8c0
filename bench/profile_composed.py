"""Where a lockstep step of the four composed loop nodes spends its CPU (not a test; prints figures):
the four nodes in one process (ftc_common.container's run), no recorder, with the intra-process
hand-over on and then off (through DDS), in the same run.

- CPU per step: the main thread's CPU time (time.thread_time: a loaded machine's waits are not counted)
  of a run of --steps steps minus that of a run of a third as many, per step between them (the start-up
  cancels out); the loop runs on the main thread in lockstep.
- the profile: cProfile on the main thread's CPU clock, its top lines by own time (the profiler's own
  cost inflates every figure; the shares are what it is for).

    python bench/profile_composed.py [--steps 3000] [--top 12]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "graph"))   # rosgraph: the graph tests' helpers
from rosgraph import domain_id, ros_env  # noqa: E402

from ftc_core.scheme.parameter_set import load_parameter_file  # noqa: E402
from ftc_core.analysis.runs import parameters_text  # noqa: E402


def run_container(params: Path) -> int:
    from ftc_common import container
    return container.main(["container", "observer", "diagnoser", "controller", "plant_sim", "--ros-args",
                           "--params-file", str(params), "-p", "wait_for_recorder:=false"])


def plain_child(params: Path) -> None:
    """In the child: the main thread's CPU seconds of one run."""
    start = time.thread_time()
    code = run_container(params)
    print(f"exit {code} cpu {time.thread_time() - start:.4f}")


def profiled_child(params: Path, steps: int, top: int) -> None:
    """In the child: run the container under the profiler, then print its top lines."""
    profile = cProfile.Profile(time.thread_time)
    profile.enable()
    code = run_container(params)
    profile.disable()
    text = io.StringIO()
    stats = pstats.Stats(profile, stream=text).sort_stats("tottime")
    stats.print_stats(top)
    lines = text.getvalue().splitlines()
    table = lines[next(i for i, line in enumerate(lines) if "ncalls" in line):]
    print(f"exit {code}; profile, top {top} by own time:")
    for line in table:
        print("    " + re.sub(r"/\S*/(site-packages|src)/", "", line)[:150])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--top", type=int, default=12)
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        if args.child[1] == "plain":
            plain_child(Path(args.child[0]))
        else:
            profiled_child(Path(args.child[0]), int(args.child[1]), args.top)
        return
    print(f"machine: {os.cpu_count()} cores, load average {' '.join(f'{v:.1f}' for v in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        paths = {}
        for steps in (args.steps, args.steps // 3):
            paths[steps] = Path(tmp) / f"profile{steps}.yaml"
            params = load_parameter_file(ROOT / "config" / "practical.yaml").with_overrides(duration=steps * 1e-3)
            paths[steps].write_text(parameters_text(params))

        def child(handover: str, *what: str) -> str:
            env = {**ros_env(domain_id(62, 71)), "FTC_HANDOVER": handover}
            return subprocess.run([sys.executable, __file__, "--top", str(args.top), "--child", *what], env=env,
                                  capture_output=True, text=True, timeout=900).stdout.strip()

        for handover in ("on", "off"):
            cpu = {steps: float(re.search(r"cpu ([0-9.]+)", child(handover, str(path), "plain")).group(1))
                   for steps, path in paths.items()}
            long, short = sorted(cpu, reverse=True)
            per_step = (cpu[long] - cpu[short]) / (long - short)
            print(f"hand-over {handover}: main thread CPU per lockstep step {per_step * 1e6:.0f} us "
                  f"({cpu[long]:.2f} s for {long} steps, {cpu[short]:.2f} s for {short})")
        for handover in ("on", "off"):
            print(f"hand-over {handover}: " + child(handover, str(paths[args.steps]), str(args.steps)))
    print(f"load average at the end: {' '.join(f'{v:.1f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
