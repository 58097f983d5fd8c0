"""ftc-sim: the paper's scenario in one process (the same loop the node graph runs in lockstep)."""

from __future__ import annotations

import sys

from ftc_core.cli.common import (
    ArgumentParser,
    add_force_option,
    limits_are_one_line,
    load_or_exit,
    non_negative_int,
    output_file,
    positive_float,
    refuse_existing_outputs,
    refuse_runs_shorter_than_a_step,
    write_json,
    yaml_file,
)
from ftc_core.cli.run_summary import describe
from ftc_core.graph.exit_codes import EXIT_DIVERGED


@limits_are_one_line("ftc-sim")
def main(argv=None) -> int:
    ap = ArgumentParser(prog="ftc-sim", description=__doc__)
    ap.add_argument("--params", required=True, type=yaml_file, help="ROS 2 parameter file (config/practical.yaml, config/paper.yaml)")
    ap.add_argument("--duration", type=positive_float, help="scenario length [s] (default: the file's duration)")
    ap.add_argument("--dt", type=positive_float, help="sampling period [s] (default: the file's dt)")
    ap.add_argument("--no-fault", action="store_true", help="do not inject the fault")
    ap.add_argument("--no-ftc", action="store_true", help="keep laws (10)/(30) after detection")
    ap.add_argument("--seed", type=non_negative_int, help="randomise noise and disturbance phases/amplitudes and x(0)")
    ap.add_argument("--threshold", type=positive_float, help="override the diagnoser's P_th")
    ap.add_argument("--command-delay", type=non_negative_int, default=0, metavar="STEPS",
                    help="apply each command STEPS steps late (the loop latency a realtime run may have)")
    ap.add_argument("--summary-json", type=output_file, help="write the run's summary as JSON here")
    ap.add_argument("--quiet", action="store_true", help="no design report")
    add_force_option(ap)
    args = ap.parse_args(argv)
    refuse_existing_outputs("ftc-sim", args.summary_json, force=args.force)
    return run(args)


def run(args) -> int:
    # numpy and the scheme (numba) only now: a bad option is answered without loading them
    import numpy as np

    from ftc_core.scheme.design_search import design_report
    from ftc_core.scheme.plant import Scenario
    from ftc_core.scheme.simulation import simulate

    overrides = {}
    if args.dt is not None:
        overrides["dt"] = args.dt
    if args.threshold is not None:
        overrides["threshold"] = args.threshold
    params = load_or_exit(args.params, "ftc-sim", **overrides)
    plant_p = params["plant_sim"]
    fault = plant_p["fault_enabled"] and not args.no_fault
    if args.seed is None:
        scenario = Scenario.nominal(plant_p, 1, fault=fault)
    else:
        scenario = Scenario.randomized(plant_p, np.random.default_rng(args.seed), 1, fault=fault)

    if not args.quiet:
        report = design_report(params)
        print(f"design check of {args.params}:")
        print(report.format())
    duration = args.duration if args.duration is not None else plant_p["duration"]
    dt = params["observer"]["dt"]
    refuse_runs_shorter_than_a_step("ftc-sim", duration, dt)
    print(f"ftc-sim: {args.params}, {duration:g} s at dt = {dt:g} s"
          f"{', no fault' if not fault else ''}{', FTC off' if args.no_ftc else ''}"
          f"{f', seed {args.seed}' if args.seed is not None else ''}"
          f"{f', commands {args.command_delay} steps late' if args.command_delay else ''}", flush=True)
    result = simulate(params, duration=duration, scenario=scenario, ftc=False if args.no_ftc else None,
                      command_delay=args.command_delay)
    summary = result.summary()
    summary.update(params=args.params, seed=args.seed, ftc=not args.no_ftc, command_delay=args.command_delay)
    rate = result.steps / result.wall_s if result.wall_s > 0 else 0.0
    print(f"  {result.steps} steps in {result.wall_s:.2f} s ({rate:,.0f} steps/s)")
    if result.diverged:
        print(f"ftc-sim: stopped: {result.divergence}", file=sys.stderr)
        print("  (the design check above says why; no result figures are reported)")
    else:
        print("\n".join(describe(summary)))
    write_json(args.summary_json, summary, force=args.force)
    return EXIT_DIVERGED if result.diverged else 0


if __name__ == "__main__":
    sys.exit(main())
