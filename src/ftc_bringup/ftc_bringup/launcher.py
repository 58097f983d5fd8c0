"""ftc-launch: run the scenario through the node graph (four node processes and the recorder), then
summarise the recording and draw the figures.

With --processes plant-apart or one, the recorder is hosted in the composed process of the loop nodes
by default (--recorder apart keeps it in a process of its own): it then reads the loop from the
process's hand-over, and the loop's writers need no DDS write for it.

Each node is its own process (`ros2 run` when the ROS 2 CLI is installed, the same installed
executables otherwise), in its own process group; everything is stopped on the end of the scenario,
on Ctrl-C or SIGTERM, and when any node dies; a launcher killed any other way (SIGKILL) takes them with
it (each child has PR_SET_PDEATHSIG). The graph runs on a ROS domain no other graph on this machine uses,
with discovery on this machine only (--discovery subnet opens it). The run lands in --out (a new or
empty directory; default runs/<stamp>/, never one another run took): the bag, the effective parameter
file, the node logs, the summary and the figures.
"""

from __future__ import annotations

import json
import sys
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

from ftc_bringup.graph_plan import (
    PROCESS_LAYOUTS,
    RECORDER_PLACES,
    group_name,
    node_arguments,
    recorder_arguments,
    recorder_host,
    recorder_place,
    run_groups,
    text_parameter,
)
from ftc_bringup.graph_runs import (
    Interrupted,
    add_graph_options,
    catch_interrupts,
    graph_domain,
    run_processes,
)
from ftc_core.cli.common import (
    ArgumentParser,
    add_force_option,
    limits_are_one_line,
    load_or_exit,
    make_run_directory,
    new_run_directory,
    output_file,
    positive_float,
    refuse_existing_outputs,
    refuse_runs_shorter_than_a_step,
    write_json,
    write_text_aside,
    yaml_file,
)
from ftc_core.cli.run_summary import describe
from ftc_core.graph.exit_codes import EXIT_DIVERGED, EXIT_INTERRUPTED

if TYPE_CHECKING:
    from ftc_core.analysis.runs import RunData

# The recording and analysis modules (numba, matplotlib) are imported by the functions that use them, which
# run once the arguments are checked: a bad option is answered without loading them.


def run_graph(params, *, label: str, out: Path, env: dict, show_progress: bool = True,
              layout: str = "separate", snapshots: bool = False, recorder: str | None = None,
              recorder_beside: str = "observer") -> dict:
    """One run of the graph; returns {'returncode', 'reason', 'bag', 'wall_s'}. `snapshots`: with a
    snapshot node writing fault snapshots to out/snapshots_<label>/. `recorder`: 'apart' (a process of its
    own) or 'hosted' (in the composed process of `recorder_beside`); by default the layout's, as ftc-launch
    chooses it (graph_plan.recorder_place)."""
    from ftc_core.analysis.runs import parameters_text

    p = params["plant_sim"]
    params_path = out / f"{label}_params.yaml"
    params_path.write_text(parameters_text(params))
    node_args = node_arguments(params_path, snapshots)
    mode = "lockstep" if p["lockstep"] else "realtime"
    recorder_args = recorder_arguments(params_path, dt=p["dt"], duration=p["duration"], lockstep=p["lockstep"])
    snapshot = [("snapshot", ["--params-file", str(params_path), *text_parameter("output_dir", out / f"snapshots_{label}"),
                              "-p", f"graph_mode:={mode}"])] if snapshots else []
    groups = run_groups(layout, p["loop_nodes"], recorder, recorder_beside)
    return run_processes(label=label, out=out, env=env, recorder_args=recorder_args,
                         nodes=snapshot + [(group_name(group), node_args) for group in groups],
                         duration=p["duration"], show_progress=show_progress, recorder_host=recorder_host(groups))


def parse_arguments(argv):
    ap = ArgumentParser(prog="ftc-launch", description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True, type=yaml_file, help="ROS 2 parameter file (config/practical.yaml)")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--duration", type=positive_float, help="scenario length [s] (default: the file's)")
    ap.add_argument("--no-ftc", action="store_true", help="keep laws (10)/(30) after detection")
    ap.add_argument("--compare-no-ftc", action="store_true",
                    help="also run without FTC (a second run, for the paper's Fig. 5-8)")
    ap.add_argument("--out", type=new_run_directory, help="run directory, new or empty (default runs/<stamp>)")
    ap.add_argument("--summary-json", type=output_file, help="write the summary (same keys as ftc-sim's) here")
    ap.add_argument("--no-figures", action="store_true")
    add_graph_options(ap)
    ap.add_argument("--quiet", action="store_true", help="no live progress line")
    ap.add_argument("--snapshots", action="store_true",
                    help="also run the snapshot node: a bag around each detected fault in OUT/snapshots_<run>/ "
                         "(window and memory bound: the parameter file's snapshot: section)")
    ap.add_argument("--processes", choices=tuple(PROCESS_LAYOUTS), default="separate",
                    help="where the four loop nodes run: a process each (default), the plant apart from the other "
                         "three composed in one, or all four in one")
    ap.add_argument("--recorder", choices=RECORDER_PLACES,
                    help="where the recorder runs: in the composed process of the observer, reading the loop from "
                         "the hand-over (hosted, the default of plant-apart and one), or in a process of its own "
                         "(apart, the only choice with separate; for comparisons)")
    ap.add_argument("--handover", choices=("on", "off"), default="on",
                    help="composed layouts: hand messages between the nodes of a process directly, DDS only for "
                         "readers in other processes (on, the default), or through DDS as between processes "
                         "(off, for comparisons); sets FTC_HANDOVER for the node processes")
    add_force_option(ap)
    args = ap.parse_args(argv)
    try:
        args.recorder = recorder_place(args.processes, args.recorder)
    except ValueError as exc:
        ap.error(f"--recorder {exc}")
    refuse_existing_outputs("ftc-launch", args.summary_json, force=args.force)
    return args


def summarize_runs(args, results: dict, out: Path) -> None:
    """Each run read back from its bag: printed, summary.json (and --summary-json), the figures."""
    from ftc_core.analysis.runs import load_run, summary
    from ftc_core.recording.reader import BagReader
    from ftc_core.recording.rejections import describe as describe_refusals
    from ftc_core.recording.rejections import refused_for_stamps, rejected_inputs

    runs, docs = {}, {}
    for label, outcome in results.items():
        try:
            runs[label] = load_run(outcome["bag"])
        except Exception as exc:            # an empty or unreadable bag after a failure
            print(f"  [{label}] bag {outcome['bag']} not readable: {exc}", file=sys.stderr)
    for label, run in runs.items():
        failed = results[label]["returncode"] == EXIT_DIVERGED
        doc = summary(run, diverged=failed, divergence=results[label]["reason"] if failed else "",
                      wall_s=results[label]["wall_s"])
        doc.update(params=args.params, mode=args.mode, ftc=label == "ftc" and not args.no_ftc,
                   bag=str(results[label]["bag"]))
        bag = results[label]["bag"]
        refused = refused_for_stamps(rejected_inputs(BagReader(bag)))
        doc["inputs_refused_for_stamps"] = refused
        docs[label] = doc
        print(f"  [{label}] read back {run.steps} steps from {bag} "
              f"(the run took {results[label]['wall_s']:.1f} s of wall time, start-up included)")
        print("\n".join(describe(doc)))
        if refused:
            print(f"  [{label}] warning: {describe_refusals(refused)}")
    if not args.no_figures and "ftc" in runs and runs["ftc"].steps > 1:
        paths = write_figures_for(out, runs)
        print(f"  figures: {', '.join(p.name for p in paths)}")
    if docs:
        main_doc = dict(docs.get("ftc") or next(iter(docs.values())))
        if "no_ftc" in docs:
            main_doc["no_ftc"] = docs["no_ftc"]
        write_text_aside(out / "summary.json", json.dumps(main_doc, indent=2, allow_nan=False) + "\n")
        write_json(args.summary_json, main_doc, force=args.force)


@limits_are_one_line("ftc-launch")
def main(argv=None) -> int:
    args = parse_arguments(argv)

    base = load_or_exit(args.params, "ftc-launch")
    duration = args.duration if args.duration is not None else base["plant_sim"]["duration"]
    refuse_runs_shorter_than_a_step("ftc-launch", duration, base["plant_sim"]["dt"])
    env, _domain_lock = graph_domain(args, "ftc-launch")
    env["FTC_HANDOVER"] = args.handover
    out = make_run_directory(args.out, datetime.now().strftime("%Y%m%d-%H%M%S"), "ftc-launch")

    plan = [("ftc", not args.no_ftc)] + ([("no_ftc", False)] if args.compare_no_ftc and not args.no_ftc else [])
    catch_interrupts()
    print(f"ftc-launch: {args.params}, {args.mode}, {duration:g} s -> {out}")
    results = {}
    try:
        for label, ftc in plan:
            params = base.with_overrides(lockstep=args.mode == "lockstep", duration=duration, ftc_enabled=ftc)
            where = "hosted" if args.recorder == "hosted" else "in a process of its own"
            print(f"  run '{label}': 4 nodes in {len(PROCESS_LAYOUTS[args.processes])} process(es), the recorder "
                  f"{where}{'' if ftc else ', FTC off'}", flush=True)
            outcome = run_graph(params, label=label, out=out, env=env, show_progress=not args.quiet,
                                layout=args.processes, snapshots=args.snapshots, recorder=args.recorder)
            results[label] = outcome
            if outcome["reason"]:
                print(f"  [{label}] {outcome['reason']}", file=sys.stderr if outcome["returncode"] else sys.stdout)
            if outcome["returncode"]:
                break
    except Interrupted as exc:
        print(f"\nftc-launch: {exc}: stopped every node; the bags so far are kept in {out}", file=sys.stderr)
        return EXIT_INTERRUPTED

    summarize_runs(args, results, out)
    code = next((r["returncode"] for r in results.values() if r["returncode"]), 0)
    if code:
        print(f"ftc-launch: run failed: {next(r['reason'] for r in results.values() if r['returncode'])}",
              file=sys.stderr)
    return code


def write_figures_for(out: Path, runs: dict[str, RunData]) -> list[Path]:
    """The figures, drawn in a directory aside and renamed into `out` (no half-written figure)."""
    from ftc_core.analysis.figures import write_figures
    aside = out / ".figures.part"
    paths = [path.replace(out / path.name) for path in write_figures(aside, runs["ftc"], runs.get("no_ftc"))]
    aside.rmdir()
    return paths


if __name__ == "__main__":
    sys.exit(main())
