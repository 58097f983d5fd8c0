"""ftc-calibrate: P_th as the sup of P over randomised fault-free runs after t_arm, in one batch."""

from __future__ import annotations

import shlex
import sys

from ftc_core.cli.common import (
    ArgumentParser,
    add_force_option,
    false_alarm_rate_type,
    limits_are_one_line,
    load_or_exit,
    non_negative_float,
    non_negative_int,
    output_file,
    positive_float,
    positive_int,
    refuse_existing_outputs,
    write_json,
    yaml_file,
)
from ftc_core.cli.progress import ProgressBar
from ftc_core.graph.exit_codes import EXIT_BAD_INPUT, EXIT_DIVERGED


@limits_are_one_line("ftc-calibrate")
def main(argv=None) -> int:
    ap = ArgumentParser(prog="ftc-calibrate", description=__doc__)
    ap.add_argument("--params", required=True, type=yaml_file, help="ROS 2 parameter file")
    ap.add_argument("--runs", type=positive_int, default=40, help="number of randomised fault-free runs")
    ap.add_argument("--seed", type=non_negative_int, default=1, help="seed of the draws")
    ap.add_argument("--duration", type=positive_float, help="run length [s] (default: the file's duration)")
    ap.add_argument("--margin", type=non_negative_float, default=0.0, help="P_th = sup * (1 + margin)")
    ap.add_argument("--batch-size", type=positive_int, default=64, help="runs simulated together (default 64)")
    ap.add_argument("--json", type=output_file, help="write the calibration (per-run sups too) as JSON here")
    ap.add_argument("--false-alarm-rate", type=false_alarm_rate_type, metavar="R",
                    help="P_th for this false-alarm rate: the (a+1)-th largest sup, a = floor(R N) (default: the sup)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    add_force_option(ap)
    return run(ap.parse_args(argv), argv)


def run(args, argv) -> int:
    # numpy, the scheme (numba) and the rates only now: a bad option is answered without loading them
    import numpy as np

    from ftc_core.analysis import rates
    from ftc_core.scheme.guard import Divergence
    from ftc_core.scheme.simulation import calibrate_threshold

    params = load_or_exit(args.params, "ftc-calibrate")
    refuse_existing_outputs("ftc-calibrate", args.json, force=args.force)
    duration = args.duration or params["plant_sim"]["duration"]
    if duration <= params["diagnoser"]["arm_time"]:
        print(f"ftc-calibrate: error: the runs ({duration:g} s) end before the detector is armed "
              f"(arm_time {params['diagnoser']['arm_time']:g} s): nothing to set P_th from", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"ftc-calibrate: {args.runs} fault-free runs of {args.params}, seed {args.seed}", flush=True)
    try:
        bar = ProgressBar("fault-free runs", not args.quiet, unit="runs")
        cal = calibrate_threshold(params, args.runs, seed=args.seed, duration=args.duration, margin=args.margin,
                                  batch_size=args.batch_size, progress=bar)
        bar.done()
    except Divergence as exc:
        print(f"ftc-calibrate: {exc}", file=sys.stderr)
        return EXIT_DIVERGED
    sups = np.array(cal["sup_per_run"])
    if args.false_alarm_rate is not None:
        # the (a+1)-th largest sup instead of the sup (docs/monte-carlo.md), for both detectors
        for key, per_run in (("threshold", sups), ("raw_threshold", np.array(cal["raw_sup_per_run"]))):
            cal[key] = rates.threshold_for_rate(per_run, args.false_alarm_rate)[0] * (1.0 + args.margin)
        a = rates.allowed_alarms(args.false_alarm_rate, sups.size)
        cal["false_alarm_rate"] = args.false_alarm_rate
        cal["fresh_exceedance"] = rates.exceedance_interval(a, sups.size)
    command = "ftc-calibrate " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    cal["command"] = command
    print(f"  sup P after t_arm per run: min {sups.min():.6g}, median {np.median(sups):.6g}, max {sups.max():.6g}")
    print(f"  P_th = {cal['threshold']:.6g}   (comparison detector: {cal['raw_threshold']:.6g})")
    if args.false_alarm_rate is not None:
        e = cal["fresh_exceedance"]
        print(f"  P_th: the sup ranked {e['allowed'] + 1} from the top of {sups.size} (a = floor({args.false_alarm_rate:g} x "
              f"{sups.size}) = {e['allowed']}): fresh false-alarm probability {100 * e['expected']:.2f} % "
              f"[{100 * e['ci_low']:.2f}, {100 * e['ci_high']:.2f}] % (95 %, Beta(a+1, n-a))")
    print("  diagnoser parameters:")
    print(f"    threshold: {cal['threshold']:.6g}          # {command}")
    print(f"    raw_threshold: {cal['raw_threshold']:.6g}")
    write_json(args.json, cal, force=args.force)
    return 0


if __name__ == "__main__":
    sys.exit(main())
