"""ftc-montecarlo: N fault-free and N faulty randomised runs of the offline simulator, written as bags.

The set is analysis.montecarlo's (each run's draws are described there). The runs are recorded with FTC off by
default, so that the recorded e0 is the fault-free observer's throughout: a detection the tuner finds
for any threshold is then exactly the closed loop's (which is the same up to its switch).

Then the point of docs/tuning.md (ftc-montecarlo): P_th from the nominal run alone against P_th from the set, each tried
on a fresh set of fault-free draws (another seed).
"""

from __future__ import annotations

import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from ftc_core.cli.common import (
    DEFAULT_WINDOWS,
    ArgumentParser,
    false_alarm_rate_type,
    limits_are_one_line,
    load_or_exit,
    non_negative_float,
    non_negative_int,
    one_line_warnings,
    output_directory,
    parse_range,
    parse_windows,
    positive_float,
    positive_int,
    refuse_existing_outputs,
    undone_on_failure,
    write_text_aside,
    yaml_file,
)
from ftc_core.cli.progress import ProgressBar
from ftc_core.cli.tune import tune
from ftc_core.graph.exit_codes import EXIT_DIVERGED, EXIT_INTERRUPTED

# The scheme, recording and analysis modules (numba) are imported by the functions that use them, which run
# once the arguments are checked: a bad option is answered without loading them.


def parse_arguments(argv):
    ap = ArgumentParser(prog="ftc-montecarlo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True, type=yaml_file, help="ROS 2 parameter file (config/practical.yaml)")
    ap.add_argument("--runs", type=positive_int, required=True, help="N: fault-free runs, and as many faulty ones")
    ap.add_argument("--seed", type=non_negative_int, default=1, help="seed of the draws (default 1)")
    ap.add_argument("--duration", type=positive_float, help="run length [s] (default: the file's)")
    ap.add_argument("--fault-time-range", type=parse_range, metavar="LO,HI",
                    help="fault time ~ U[LO, HI] [s] (default: the file's fault_time for every run)")
    ap.add_argument("--out", type=output_directory, help="directory for the bags (OUT/fault_free/, OUT/faulty/); omit with --no-bags")
    ap.add_argument("--no-bags", action="store_true", help="do not write bags (feed the runs to --tune only)")
    ap.add_argument("--batch-size", type=positive_int, default=32, help="runs simulated together (default 32)")
    ap.add_argument("--ftc", action="store_true", help="record with FTC on (switching at the preset's P_th)")
    ap.add_argument("--fresh-runs", type=positive_int, help="fresh fault-free draws for the comparison (default N)")
    ap.add_argument("--fresh-seed", type=non_negative_int, help="their seed (default seed + 1000)")
    ap.add_argument("--tune", action="store_true", help="run ftc-tune on the runs (into OUT/tuning)")
    ap.add_argument("--windows", type=parse_windows, default=parse_windows(DEFAULT_WINDOWS),
                    help=f"--tune: windows [s] (default {DEFAULT_WINDOWS})")
    ap.add_argument("--margin", type=non_negative_float, default=0.0, help="P_th = sup * (1 + margin)")
    ap.add_argument("--false-alarm-rate", type=false_alarm_rate_type, metavar="R",
                    help="--tune: P_th for this false-alarm rate (the (a+1)-th largest sup, a = floor(R N))")
    ap.add_argument("--jobs", type=non_negative_int, default=1, help="processes writing bags while the next batch runs "
                                                        "(default 1; 0: write in this process)")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    if args.out is None and not args.no_bags:
        ap.error("--out DIR is needed (or --no-bags)")
    if args.tune and args.out is None:
        ap.error("--tune writes into OUT/tuning: give --out")
    return ap, args


def print_comparison(rows: list[dict], window: float, fresh_runs: int, fresh_seed: int) -> None:
    from ftc_core.analysis import rates

    print(f"  P_th at T = {window:g} s from the nominal run alone vs from the set; false alarms on {fresh_runs} "
          f"fresh fault-free draws (seed {fresh_seed}):")
    print(f"    {'detector':<33}{'P_th from':<22}{'P_th':<13}{'fresh false alarms [95 % CI]':>34}{'in the set':>12}"
          f"{'delay median / max [s]':>25}{'misses':>8}")
    for r in rows:
        delay = f"{r['delay_median']:.3f} / {r['delay_max']:.3f}" if r["delay_median"] is not None else "-"
        fresh_alarms = rates.format_rate(r["fresh_false_alarm_rate"])
        set_alarms = f"{r['set_false_alarms']}/{r['set_runs']}"
        print(f"    {r['name']:<33}{r['threshold_from']:<22}{r['threshold']:<13.6g}{fresh_alarms:>34}"
              f"{set_alarms:>12}{delay:>25}{r['misses']:>5}/{r['faulty_runs']}")


@limits_are_one_line("ftc-montecarlo")
def main(argv=None) -> int:
    ap, args = parse_arguments(argv)
    from ftc_core.analysis.montecarlo import refuse_a_set_memory_cannot_hold

    one_line_warnings("ftc-montecarlo")
    overrides = {"ftc_enabled": args.ftc}
    if args.duration is not None:
        overrides["duration"] = args.duration
    params = load_or_exit(args.params, "ftc-montecarlo", **overrides)
    duration = params["plant_sim"]["duration"]
    out = Path(args.out) if args.out else None
    if args.fault_time_range and args.fault_time_range[1] >= duration:
        ap.error(f"--fault-time-range must end before the run does ({duration:g} s)")
    made = [out / "fault_free", out / "faulty"] if out is not None and not args.no_bags else []
    if out is not None:
        refuse_existing_outputs("ftc-montecarlo", out / "montecarlo.json", *made,
                                *([out / "tuning"] if args.tune else []))
        made += [out, out / "tuning"]
    refuse_a_set_memory_cannot_hold(params, runs=args.runs, batch_size=args.batch_size, bags=not args.no_bags,
                                    fresh_runs=args.fresh_runs or args.runs)
    # a failed set leaves behind no directory it made that is still empty (the bags it wrote stay, as on Ctrl-C)
    return undone_on_failure(lambda: run(args, params), directories=made)


def run(args, params) -> int:
    """The set, the comparison and (--tune) the tuning, once the arguments are checked."""
    from ftc_core.analysis.montecarlo import draws, simulate_set, threshold_comparison
    from ftc_core.scheme.guard import Divergence
    from ftc_core.scheme.plant import Scenario
    from ftc_core.scheme.simulation import calibrate_threshold, simulate

    plant_p, diag_p = params["plant_sim"], params["diagnoser"]
    duration, window, margin = plant_p["duration"], diag_p["window"], args.margin
    fresh_runs = args.fresh_runs or args.runs
    fresh_seed = args.fresh_seed if args.fresh_seed is not None else args.seed + 1000
    out = Path(args.out) if args.out else None
    bags = None if args.no_bags else out
    print(f"ftc-montecarlo: {args.runs} fault-free + {args.runs} faulty runs of {args.params}, {duration:g} s, "
          f"seed {args.seed}, FTC {'on' if args.ftc else 'off'}"
          + (f", fault at U[{args.fault_time_range[0]:g}, {args.fault_time_range[1]:g}] s" if args.fault_time_range
             else f", fault at {plant_p['fault_time']:g} s") + (f" -> {out}" if bags else ""), flush=True)

    pool = ProcessPoolExecutor(max_workers=args.jobs) if bags is not None and args.jobs > 0 else None
    try:
        sets = {}
        for kind, fault in (("fault_free", False), ("faulty", True)):
            bar = ProgressBar(f"{kind.replace('_', '-')} runs", not args.quiet, unit="runs")
            try:
                sets[kind] = simulate_set(params, runs=args.runs, fault=fault, rng=draws(args.seed, fault),
                                          fault_time_range=args.fault_time_range, batch_size=args.batch_size,
                                          out=bags, pool=pool, progress=bar)
            finally:
                bar.done()
        # P_th from the nominal fault-free run alone, and the fresh draws (sup of P after t_arm per run)
        nominal = simulate(params, scenario=Scenario.nominal(plant_p, 1, fault=False), record=False)
        print(f"  {fresh_runs} fresh fault-free draws (seed {fresh_seed}) and the nominal run ...", flush=True)
        bar = ProgressBar("fresh fault-free runs", not args.quiet, unit="runs")
        fresh = calibrate_threshold(params, fresh_runs, seed=fresh_seed, batch_size=args.batch_size, progress=bar)
        bar.done()
    except Divergence as exc:
        print(f"ftc-montecarlo: {exc}", file=sys.stderr)
        return EXIT_DIVERGED
    except KeyboardInterrupt:
        print("\nftc-montecarlo: interrupted; the bags written so far are kept" + (
            f" in {out} (the one being written stays *.partial.mcap, marked as interrupted)" if bags else ""),
            file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if pool is not None:
            pool.shutdown()
    if nominal.diverged:
        print(f"ftc-montecarlo: the nominal run diverged: {nominal.divergence}", file=sys.stderr)
        return EXIT_DIVERGED
    runs = sets["fault_free"] + sets["faulty"]
    if bags is not None:
        print(f"  wrote {len(runs)} bags: {out / 'fault_free'}/, {out / 'faulty'}/")

    rows = threshold_comparison(sets, runs, nominal, fresh, window, margin)
    print_comparison(rows, window, fresh_runs, fresh_seed)
    doc = {"params": args.params, "runs": args.runs, "seed": args.seed, "duration": duration, "ftc": args.ftc,
           "fault_time_range": list(args.fault_time_range) if args.fault_time_range else None,
           "window": window, "margin": margin, "fresh_seed": fresh_seed, "fresh_runs": fresh_runs,
           "comparison": rows, "bags": str(out) if bags else None}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_text_aside(out / "montecarlo.json", json.dumps(doc, indent=1, allow_nan=False) + "\n", replace=False)
        print(f"  JSON: {out / 'montecarlo.json'}")
    if args.tune:
        print()
        windows = sorted(set(args.windows) | {window})
        tune(runs, windows=windows, arm_time=None, margin=margin, raw=True, choose=None, out=out / "tuning",
             json_path=None, plots=True, quiet=args.quiet, source=f"ftc-montecarlo seed {args.seed}",
             false_alarm_rate=args.false_alarm_rate)
    return 0


if __name__ == "__main__":
    sys.exit(main())
