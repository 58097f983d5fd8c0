"""Where the recorder runs, lockstep (not a test; prints figures, all measured in this one run): ftc-launch's
run of the graph (graph_runs.run_processes, as `ftc-launch --processes LAYOUT --recorder apart|hosted`
starts it) with the recorder in a process of its own, and hosted in the composed process of the loop
nodes, for `one` and `plant-apart` (there hosted beside the observer, the default, or beside the plant).
The variants take turns, round after round, so that a change of the machine's load meets each of them.

Per variant: the plant's steps/s (the median of the rounds), and the CPU per step of the whole graph and
of each process, the start-up left out: the CPU of a run of --steps steps minus that of a run of
--short-steps, over the steps between.

    python bench/bench_recorder.py [--steps 10000] [--short-steps 500] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_graph import ROOT, cpu_seconds, descendants, plant_rate, process_name  # noqa: E402

from ftc_bringup.launcher import run_graph  # noqa: E402
from ftc_bringup.processes import graph_environment  # noqa: E402
from ftc_core.scheme.parameter_set import load_parameter_file  # noqa: E402

#: name: (layout, recorder, the role it is hosted beside)
VARIANTS = {
    "one, recorder apart": ("one", "apart", ""),
    "one, recorder hosted": ("one", "hosted", "observer"),
    "plant-apart, recorder apart": ("plant-apart", "apart", ""),
    "plant-apart, recorder hosted beside the three": ("plant-apart", "hosted", "observer"),
    "plant-apart, recorder hosted beside the plant": ("plant-apart", "hosted", "plant_sim"),
}


class CpuSampler:
    """The CPU seconds of every process below this one, sampled every 0.1 s, by process name (the last
    tenth of a second of each is missing: the same for every variant)."""

    def __init__(self):
        self.names: dict[int, str] = {}
        self.cpu: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            for pid in descendants(os.getpid()):
                try:
                    self.names[pid] = self.names.get(pid) or process_name(pid)
                    self.cpu[pid] = cpu_seconds(pid)
                except (OSError, ValueError, IndexError):
                    pass

    def stop(self) -> dict[str, float]:
        self._stop.set()
        self._thread.join()
        per_name: dict[str, float] = {}
        for pid, seconds in self.cpu.items():
            name = self.names.get(pid)
            if name not in ("", None, "ros2"):            # the `ros2 run` wrappers only start their node
                per_name[name] = per_name.get(name, 0.0) + seconds
        return per_name


def one_run(tmp: Path, name: str, steps: int, env: dict) -> tuple[float, dict[str, float]]:
    """steps/s and the CPU seconds per process of one lockstep run of `name`'s variant."""
    layout, recorder, beside = VARIANTS[name]
    params = load_parameter_file(ROOT / "config" / "practical.yaml").with_overrides(
        duration=steps * 1e-3, lockstep=True)
    out = Path(tempfile.mkdtemp(dir=tmp))
    sampler = CpuSampler()
    try:
        outcome = run_graph(params, label="ftc", out=out, env=env, show_progress=False, layout=layout,
                            recorder=recorder, recorder_beside=beside or "observer")
    finally:
        cpu = sampler.stop()
    if outcome["returncode"] or outcome["reason"]:
        raise SystemExit(f"{name}: run failed: {outcome['reason']}")
    return plant_rate(out / "logs" / "ftc"), cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--short-steps", type=int, default=500)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--variants", nargs="+", choices=tuple(VARIANTS), default=tuple(VARIANTS))
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {' '.join(f'{v:.1f}' for v in os.getloadavg())}")
    sys.path.insert(0, str(ROOT / "tests" / "graph"))
    from rosgraph import domain_id
    env = graph_environment(domain_id(62, 71))
    rates: dict[str, list[float]] = {name: [] for name in args.variants}
    per_step: dict[str, list[dict[str, float]]] = {name: [] for name in args.variants}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.rounds):
            for name in args.variants:
                _, short = one_run(Path(tmp), name, args.short_steps, env)
                rate, long = one_run(Path(tmp), name, args.steps, env)
                rates[name].append(rate)
                per_step[name].append({process: (seconds - short.get(process, 0.0)) / (args.steps - args.short_steps)
                                       for process, seconds in long.items()})
    print(f"lockstep, {args.steps} steps (CPU per step: a run of {args.steps} minus one of {args.short_steps}), "
          f"{args.rounds} round(s), median of the rounds:")
    for name in args.variants:
        processes = {process: statistics.median(run.get(process, 0.0) for run in per_step[name])
                     for process in per_step[name][0]}
        total = statistics.median(sum(run.values()) for run in per_step[name])
        print(f"  {name:48s} {statistics.median(rates[name]):6.0f} steps/s (rounds: "
              f"{', '.join(f'{r:.0f}' for r in rates[name])}); CPU per step {total * 1e6:4.0f} us: "
              + ", ".join(f"{process} {seconds * 1e6:.0f} us" for process, seconds in processes.items()))
    print(f"load average at the end: {' '.join(f'{v:.1f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
