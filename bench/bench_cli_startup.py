"""Benchmark of how fast the console tools answer a bad option.

    python bench/bench_cli_startup.py [--repeat 5]

Times each console tool (the package's scripts) answering `--bogus` (one line, exit 2), median of
--repeat tries, beside the two costs it sits between, measured in the same run: a bare interpreter
(`python -c pass`) and importing what the tools run with (the scheme, recording and analysis modules,
numba), which every bad option paid while the tools imported them before parsing their arguments.
Target: each tool's answer well under the heavy imports (ratio < 0.5).
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("ftc_core.scheme.simulation", "ftc_core.scheme.design_search", "ftc_core.analysis.runs",
         "ftc_core.analysis.tuning", "ftc_core.analysis.rates")


def median_wall(command: list[str], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        subprocess.run(command, capture_output=True, check=False)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5, help="tries per command, the median reported (default 5)")
    args = ap.parse_args()
    scripts = tomllib.loads((ROOT / "src" / "ftc_core" / "pyproject.toml").read_text())["project"]["scripts"]
    # and the graph tools of ftc_bringup (its setup.py's console_scripts)
    scripts |= dict(re.findall(r"'(ftc-[a-z-]+) = (ftc_bringup\.[a-z_.]+:main)'",
                               (ROOT / "src" / "ftc_bringup" / "setup.py").read_text()))
    bare = median_wall([sys.executable, "-c", "pass"], args.repeat)
    heavy = median_wall([sys.executable, "-c", "import " + ", ".join(HEAVY)], args.repeat)
    print(f"python -c pass: {bare:.3f} s; importing the scheme, recording and analysis: {heavy:.3f} s "
          f"(median of {args.repeat})")
    worst = 0.0
    for name, target in sorted(scripts.items()):
        module = target.split(":")[0]
        wall = median_wall([sys.executable, "-c", f"import sys; from {module} import main; sys.exit(main())",
                            "--bogus"], args.repeat)
        worst = max(worst, wall / heavy)
        print(f"  {name:<16} --bogus: {wall:.3f} s  ({wall / heavy:.2f} x the heavy imports)")
    print(f"slowest answer: {worst:.2f} x the heavy imports (target < 0.5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
