"""ftc-tune: pick the detector's window T and threshold P_th offline from recorded runs.

The runs are labelled from their recorded ground truth (/ftc/plant/fault). For every window, P(t)
of (40) is recomputed from the recorded e0 (or, with --reobserve, from the observer rerun over the
recorded y, u and decision with other observer constants); P_th is the sup over the fault-free runs
after t_arm (or, with --false-alarm-rate R, their (a+1)-th largest sup, a = floor(R n)), times 1 + margin,
and the faulty runs give the detection delays; rates come with 95 % intervals. Output: tables, a
JSON document, a diagnoser parameter snippet for the chosen setting and PNG plots.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from ftc_core.cli.common import (
    DEFAULT_WINDOWS,
    ArgumentParser,
    add_allow_model_option,
    add_incomplete_option,
    allow_models,
    apply_settings,
    existing_path,
    false_alarm_rate_type,
    limits_are_one_line,
    load_or_exit,
    non_negative_float,
    one_line_warnings,
    output_directory,
    output_file,
    parse_windows,
    positive_float,
    refuse_existing_outputs,
    warnings_if_it_succeeds,
    write_text_aside,
    yaml_file,
)
from ftc_core.cli.progress import ProgressBar
from ftc_core.graph.exit_codes import EXIT_BAD_INPUT
from ftc_core.parameters.schema import ParameterError

if TYPE_CHECKING:
    from ftc_core.analysis.tuning import TuningRun


def tune(runs: Sequence[TuningRun], *, windows: Sequence[float], arm_time: float | None, margin: float,
         raw: bool, choose: float | None, out: Path, json_path: str | None, plots: bool, quiet: bool,
         source: str, stream=None, false_alarm_rate: float | None = None) -> dict:
    """Sweep, print the table, write the JSON, the diagnoser snippet and the plots; returns the JSON document."""
    # the analysis (numba) only now: a bad option is answered without loading it
    from ftc_core.analysis import tuning
    from ftc_core.analysis.tuning_report import rates_table, table, tuning_document, write_plots

    stream = stream or sys.stdout
    say = lambda *a: print(*a, file=stream, flush=True)       # noqa: E731
    free = [r for r in runs if not r.faulty]
    faulty = [r for r in runs if r.faulty]
    arms = {r.arm_time for r in runs} if arm_time is None else {arm_time}
    fault_times = [r.fault_time for r in faulty]
    say(f"ftc-tune: {len(runs)} runs ({source}): {len(free)} fault-free, {len(faulty)} faulty"
        + (f" (fault at {min(fault_times):.3g}-{max(fault_times):.3g} s)" if faulty else "")
        + f"; dt = {runs[0].dt:g} s; armed from {', '.join(f'{a:g}' for a in sorted(arms))} s"
        + f"{' (each run its own)' if arm_time is None and len(arms) > 1 else ''}; margin {margin:g}")
    bar = ProgressBar("sweep", not quiet)
    tuned = tuning.tune_runs(runs, windows, arm_time=arm_time, margin=margin, raw=raw, window=choose,
                             false_alarm_rate=false_alarm_rate, progress=bar)
    bar.done()
    settings, chosen, snippet, wall = tuned.settings, tuned.chosen, tuned.snippet, tuned.wall_s
    say(f"  {len(runs)} runs x {len({s.window for s in settings})} windows"
        + (" x 2 detectors" if raw else "") + f" in {wall:.2f} s")
    say("\n".join(table(settings, chosen)))
    say(f"  P_th = {tuned.rule}"
        + "; false alarms: fault-free runs above it + faulty runs alarming before their fault;")
    say("  LOO: fault-free runs above the threshold set from the others (estimates false alarms on fresh draws)")
    say("\n".join(rates_table(settings)))
    if false_alarm_rate is not None:
        say("  fresh false-alarm prob.: the chance a fresh fault-free run exceeds the (a+1)-th largest of n sups, "
            "Beta(a+1, n-a) distributed (mean (a+1)/(n+1))")
    if any(s.past_switch for s in settings):
        say("  past switch: detections later than the recorded run's own FTC switch; the recorded e0 there is the "
            "faulty-mode observer's, so those delays are not a closed loop's (record with FTC off to tune)")
    truncated = [r.path for r in runs if r.truncated]
    if truncated:
        say(f"  truncated bags (read up to their last complete chunk): {', '.join(truncated)}")
    incomplete = [r.incomplete for r in runs if r.incomplete]
    if incomplete:
        say(f"  {len(incomplete)} incomplete runs, tuned on the steps they have (--allow-incomplete):")
        say("    " + "\n    ".join(incomplete))
    out.mkdir(parents=True, exist_ok=True)
    write_text_aside(out / "diagnoser.yaml", snippet, replace=False)
    say(f"  chosen: {chosen.detector}, T = {chosen.window:g} s"
        + ("" if choose is not None else " (fewest false alarms and leave-one-out false alarms, then misses, "
                                         "then the shortest delay)")
        + f"; parameter snippet {out / 'diagnoser.yaml'}:")
    say("    " + snippet.rstrip().replace("\n", "\n    "))
    doc = tuning_document(runs, settings, chosen, margin=margin, arm_time=arm_time, snippet=snippet, source=source,
                          wall_s=wall)
    json_file = Path(json_path) if json_path else out / "tuning.json"
    json_file.parent.mkdir(parents=True, exist_ok=True)
    write_text_aside(json_file, json.dumps(doc, indent=1, allow_nan=False) + "\n", replace=False)
    say(f"  JSON: {json_file}")
    if plots:
        paths = write_plots(out, runs, settings, chosen)
        say(f"  plots: {', '.join(str(p) for p in paths)}")
    return doc


@limits_are_one_line("ftc-tune")
def main(argv=None) -> int:
    ap = ArgumentParser(prog="ftc-tune", description=__doc__.split("\n\n")[0])
    ap.add_argument("bags", nargs="+", type=existing_path, help="bags (.mcap, bag directories, or directories holding bags)")
    ap.add_argument("--windows", type=parse_windows, default=parse_windows(DEFAULT_WINDOWS),
                    help=f"windows T of (40) to try [s], comma-separated (default {DEFAULT_WINDOWS})")
    ap.add_argument("--arm-time", type=non_negative_float, help="t_arm [s] (default: each run's recorded one)")
    ap.add_argument("--margin", type=non_negative_float, default=0.0, help="P_th = sup * (1 + margin) (default 0)")
    ap.add_argument("--false-alarm-rate", type=false_alarm_rate_type, metavar="R",
                    help="P_th for this false-alarm rate on the fault-free runs: their (a+1)-th largest sup, "
                         "a = floor(R n) (default: the sup)")
    ap.add_argument("--raw", action="store_true", help="also the comparison detector on y - xhat_1")
    ap.add_argument("--reobserve", action="store_true",
                    help="rerun the observer over the recorded y, u and decision instead of using the recorded e0")
    ap.add_argument("--params", type=yaml_file, help="--reobserve: the observer constants (default: the runs' recorded ones)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="--reobserve: override a constant, e.g. --set gamma0=0.8 --set 'kappa=[20.0, 5.0, 3.0, 0.2]'")
    ap.add_argument("--choose", type=positive_float, metavar="T", help="the window to write the snippet for (default: best)")
    ap.add_argument("--out", default="tuning", type=output_directory, help="output directory (default ./tuning)")
    ap.add_argument("--json", type=output_file, help="JSON path (default OUT/tuning.json)")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    add_allow_model_option(ap)
    add_incomplete_option(ap)
    args = ap.parse_args(argv)
    if (args.params or args.set) and not args.reobserve:
        ap.error("--params and --set only apply with --reobserve")
    if args.choose is not None and not any(abs(w - args.choose) < 1e-9 for w in args.windows):
        args.windows.append(args.choose)
    return run(args)


def run(args) -> int:
    # the recording and analysis modules (numba) only now: a bad option is answered without loading them
    from ftc_core.analysis import tuning
    from ftc_core.analysis.observer_replay import reobserved, replay_constants
    from ftc_core.recording.reader import TopicNotFoundError, bag_file
    from ftc_core.analysis.run_sets import check_one_set, distinct_recordings

    one_line_warnings("ftc-tune")
    allow_models(args.allow_model)
    refuse_existing_outputs("ftc-tune", Path(args.json) if args.json else Path(args.out) / "tuning.json",
                            Path(args.out) / "diagnoser.yaml")
    try:
        paths, repeated = distinct_recordings(tuning.bag_paths(args.bags), mcap_file=bag_file)
        for path, first in repeated:
            print(f"ftc-tune: warning: {path} holds the same recording as {first}: counted once", file=sys.stderr)
        bar = ProgressBar("reading", not args.quiet)
        with warnings_if_it_succeeds():
            runs = tuning.load_runs(paths, bar, args.allow_incomplete)
        bar.done()
        # the recorded e0 is tuned on unless the observer is rerun: then its constants must agree too
        check_one_set([(r.path, r.params) for r in runs], constants=not args.reobserve)
        source = f"{len(paths)} bags"
        if args.reobserve:
            params = replay_constants(runs, load_or_exit(args.params, "ftc-tune") if args.params else None)
            params = apply_settings(params, args.set)
            bar = ProgressBar("observer replay", not args.quiet)
            runs = reobserved(runs, params, bar)
            bar.done()
            source += f", observer rerun with {args.params or 'the recorded constants'}" + (
                f" ({', '.join(args.set)})" if args.set else "")
        tune(runs, windows=args.windows, arm_time=args.arm_time, margin=args.margin, raw=args.raw,
             choose=args.choose, out=Path(args.out), json_path=args.json, plots=not args.no_plots,
             quiet=args.quiet, source=source, false_alarm_rate=args.false_alarm_rate)
    except (TopicNotFoundError, FileNotFoundError, ValueError, ParameterError) as exc:
        print(f"ftc-tune: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0


if __name__ == "__main__":
    sys.exit(main())
