"""ftc-design: the design-condition report of a parameter file (Lemma 2.3 and the conditions after (37)),
or with --search a search for constants that meet what can be met of them and run (scheme/design_search.py)."""

from __future__ import annotations

import sys
from pathlib import Path

from ftc_core.cli.common import (
    ArgumentParser,
    load_or_exit,
    non_negative_int,
    output_file,
    positive_float,
    positive_int,
    write_json,
    write_text_aside,
    yaml_file,
)
from ftc_core.cli.progress import ProgressBar


def run_search(args, params) -> int:
    # the scheme (numba) only now: a bad option is answered without loading it
    from ftc_core.analysis.runs import parameters_text
    from ftc_core.scheme.design_search import model_command_limit, search

    starts = [load_or_exit(path, "ftc-design") for path in args.start]
    bar = ProgressBar("candidates", not args.quiet)
    found = search(params, trials=args.trials, seed=args.seed, duration=args.duration, delay=args.delay,
                   command_limit=args.command_limit, keep=args.keep, starts=starts, progress=bar)
    bar.done()
    best = found["best"]
    also = "".join(f" and {path}'s constants" for path in args.start)
    limit = args.command_limit or model_command_limit(params)
    print(f"design search from {args.params}{also}: {found['evaluated']} candidates in {found['wall_s']:.1f} s "
          f"(seed {args.seed}, {args.duration:g} s runs, latency {args.delay} samples, |u| limit {limit:g})")
    for rank, candidate in enumerate(best, 1):
        print(f"#{rank} {candidate.format()}")
    if args.out:
        options = "".join(f" --start {path}" for path in args.start) + (
            f" --command-limit {args.command_limit:g}" if args.command_limit else "")
        text = (f"# found by: ftc-design --params {args.params} --search --trials {args.trials} --seed {args.seed} "
                f"--duration {args.duration:g} --delay {args.delay}{options}\n"
                f"# fails: {', '.join(best[0].failures) or 'nothing'}; the detector's thresholds still come "
                f"from ftc-calibrate\n" + parameters_text(best[0].params))
        write_text_aside(Path(args.out), text)
        print(f"wrote {args.out}")
    return 0 if not best[0].diverged else 1


def main(argv=None) -> int:
    ap = ArgumentParser(prog="ftc-design", description=__doc__)
    ap.add_argument("--params", required=True, type=yaml_file, help="ROS 2 parameter file")
    ap.add_argument("--json", type=output_file, help="write the report as JSON here")
    ap.add_argument("--strict", action="store_true", help="exit 1 when a condition fails")
    search_args = ap.add_argument_group("search (--search)")
    search_args.add_argument("--search", action="store_true", help="search for constants starting from the file's")
    search_args.add_argument("--trials", type=positive_int, default=200, help="candidates to evaluate (200)")
    search_args.add_argument("--seed", type=non_negative_int, default=0, help="random seed (0)")
    search_args.add_argument("--duration", type=positive_float, default=10.0, help="fault-free run per candidate [s]")
    search_args.add_argument("--delay", type=positive_int, default=2, help="latency to tolerate [samples] (2)")
    search_args.add_argument("--command-limit", type=positive_float, help="bound on |u| after arming (default: the model's, 50 for the built-in ones)")
    search_args.add_argument("--start", type=yaml_file, action="append", default=[], metavar="FILE",
                             help="also start from this file's constants (repeatable)")
    search_args.add_argument("--keep", type=positive_int, default=5, help="best sets kept and printed (5)")
    search_args.add_argument("--out", type=output_file, help="write the best set as a parameter file here")
    search_args.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    params = load_or_exit(args.params, "ftc-design")
    if args.search:
        return run_search(args, params)
    return run_check(args, params)


def run_check(args, params) -> int:
    # the scheme (numba) only now: a bad option is answered without loading it
    from ftc_core.scheme.design_search import design_report

    report = design_report(params)
    print(f"design check of {args.params}:")
    print(report.format())
    write_json(args.json, report.to_dict())
    return 1 if args.strict and not report.ok else 0


if __name__ == "__main__":
    sys.exit(main())
