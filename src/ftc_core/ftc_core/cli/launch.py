"""ftc-launch: run the scenario through the node graph (four node processes and the recorder), then
summarise the recording and draw the figures.

Each node is its own process (`ros2 run` when the ROS 2 CLI is installed, the same installed
executables otherwise), in its own process group; everything is stopped on the end of the scenario,
on Ctrl-C or SIGTERM, and when any node dies; a launcher killed any other way (SIGKILL) takes them with
it (each child has PR_SET_PDEATHSIG). The graph runs on a ROS domain no other graph on this machine uses,
with discovery on this machine only (--discovery subnet opens it). The run lands in --out (a new or
empty directory; default runs/<stamp>/, never one another run took): the bag, the effective parameter
file, the node logs, the summary and the figures.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

from ftc_core.cli.common import (
    ArgumentParser,
    disk_full_is_one_line,
    domain_id,
    load_or_exit,
    make_run_directory,
    new_run_directory,
    output_file,
    positive_float,
    write_json,
    write_text_aside,
    yaml_file,
)
from ftc_core.cli.processes import (
    DISCOVERY_RANGES,
    PROCESS_LAYOUTS,
    Child,
    DomainInUse,
    claim_domain,
    graph_environment,
    group_name,
    last_lines,
    node_command,
    remove_stale_shared_memory,
    start,
    stop_all,
)
from ftc_core.cli.run_summary import describe
from ftc_core.graph import topics
from ftc_core.graph.exit_codes import EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_INTERRUPTED, EXIT_RUN_FAILED
from ftc_core.graph.roles import RECORDER_READY

if TYPE_CHECKING:
    from ftc_core.recording.runs import RunData

# The recording and analysis modules (numba, matplotlib) are imported by the functions that use them, which
# run once the arguments are checked: a bad option is answered without loading them.

#: How long the recorder may take to open its bag (a loaded machine, a cold numba cache) before the run fails.
RECORDER_START_S = 60.0


class Interrupted(Exception):
    pass


_signals = {"deferred": False, "pending": None}


def _interrupt(signum, _frame):
    # only the first signal interrupts: a second Ctrl-C or SIGTERM must not cut the clean-up short
    # (stop_all escalates to SIGKILL by itself), else a child that ignores SIGINT is left running
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    name = signal.Signals(signum).name
    if _signals["deferred"]:
        _signals["pending"] = name
        return
    raise Interrupted(name)


def catch_interrupts() -> None:
    """From now on, the first SIGINT or SIGTERM raises Interrupted (the children are then stopped)."""
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)


def _start_child(children: list[Child], *args, **kwargs) -> Child:
    """start() with a signal held back until the child is in `children` (so stop_all sees it)."""
    _signals["deferred"] = True
    try:
        child = start(*args, **kwargs)
        children.append(child)
    finally:
        _signals["deferred"] = False
    if _signals["pending"]:
        raise Interrupted(_signals["pending"])
    return child


class Progress:
    """Reads the recorder's progress lines ('recorder: t=... messages=...') and shows one live line."""

    def __init__(self, child: Child, duration: float, label: str, show: bool):
        self.child, self.duration, self.label, self.show = child, duration, label, show
        self.t = 0.0
        self.started = time.monotonic()
        self.ready = threading.Event()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        with open(self.child.log_path, "a") as log:
            for line in self.child.process.stdout:
                log.write(line)
                log.flush()
                if line.startswith(f"recorder: {RECORDER_READY} "):
                    self.ready.set()
                if line.startswith("recorder: t="):
                    try:
                        self.t = float(line.split("t=", 1)[1].split()[0])
                    except ValueError:
                        continue
                    if self.show:
                        rate = self.t / max(time.monotonic() - self.started, 1e-9)
                        print(f"\r  [{self.label}] t = {self.t:7.2f} / {self.duration:g} s  "
                              f"({rate:.2f}x real time)", end="", flush=True)

    def wait_ready(self, timeout: float) -> bool:
        """Until the recorder says its bag is open; False if it exited or said nothing within `timeout`."""
        deadline = time.monotonic() + timeout
        while not self.ready.wait(0.05):
            if self.child.returncode is not None or time.monotonic() > deadline:
                return False
        return True

    def done(self) -> None:
        self.thread.join(timeout=2.0)
        if self.show:
            print()


def exit_text(code: int) -> str:
    """'code 2', or 'code -9 (SIGKILL)' for a process ended by a signal."""
    if code < 0:
        try:
            return f"code {code} ({signal.Signals(-code).name})"
        except ValueError:
            pass
    return f"code {code}"


def failure_reason(child: Child) -> str:
    lines = last_lines(child.log_path, 3, "ERROR") or last_lines(child.log_path, 3, "error")
    lines = lines or last_lines(child.log_path, 3)
    return lines[-1].split("]: ", 1)[-1] if lines else "no output"


def run_graph(params, *, label: str, out: Path, env: dict, show_progress: bool = True,
              layout: str = "separate", snapshots: bool = False) -> dict:
    """One run of the graph; returns {'returncode', 'reason', 'bag', 'wall_s'}. `snapshots`: with a
    snapshot node writing fault snapshots to out/snapshots_<label>/."""
    from ftc_core.recording.runs import parameters_text

    p = params["plant_sim"]
    dt, steps = p["dt"], int(round(p["duration"] / p["dt"]))
    params_path = out / f"{label}_params.yaml"
    params_path.write_text(parameters_text(params))
    common = ["--params-file", str(params_path)]
    node_args = common + ["-p", "wait_for_recorder:=true"] + (["-p", "wait_for_snapshot:=true"] if snapshots else [])
    mode = "lockstep" if p["lockstep"] else "realtime"
    recorder_args = common + recorder_end_args(topics.LOOP_TOPICS + (topics.CLOCK,), (steps - 1) * dt) + [
        "-p", f"graph_mode:={mode}", "-p", f"metadata_file:={params_path}"]
    snapshot = [("snapshot", common + ["-p", f"output_dir:={out / f'snapshots_{label}'}",
                                       "-p", f"graph_mode:={mode}"])] if snapshots else []
    return run_processes(label=label, out=out, env=env, recorder_args=recorder_args,
                         nodes=snapshot + [(group_name(group), node_args) for group in PROCESS_LAYOUTS[layout]],
                         duration=p["duration"],
                         show_progress=show_progress)


def recorder_end_args(end_topics, end_time: float) -> list[str]:
    """Recorder arguments: finish once every one of `end_topics` has a message stamped >= end_time."""
    return ["-p", f"end_time:={end_time!r}", "-p", f"end_topics:=[{','.join(end_topics)}]"]


def run_processes(*, label: str, out: Path, env: dict, recorder_args: list[str], nodes: list[tuple[str, list[str]]],
                  duration: float, show_progress: bool = True, recorder_ends_itself: bool = True) -> dict:
    """Start the recorder (its bag: out/label), then `nodes` in order, each `(role, ros args)`; the last
    one drives the run, and its exit 0 ends it. Any other exit ends it too, as a failure. Then the
    recorder finishes (by its end criterion, or by SIGINT when `recorder_ends_itself` is False) and
    everything is stopped. Returns {'returncode', 'reason', 'bag', 'wall_s'}."""
    bag = out / label
    logs = out / "logs" / label
    children: list[Child] = []
    progress = None
    started = time.monotonic()
    returncode, reason = 0, ""
    try:
        recorder = _start_child(children, "recorder",
                                node_command("recorder", [*recorder_args, "-p", f"output:={bag}"], env), env, logs,
                                pipe=True)
        progress = Progress(recorder, duration, label, show_progress)
        if not progress.wait_ready(RECORDER_START_S):
            why = (f"exited with {exit_text(recorder.returncode)}: {failure_reason(recorder)}"
                   if recorder.returncode is not None else f"did not open its bag within {RECORDER_START_S:g} s")
            return {"returncode": EXIT_RUN_FAILED, "reason": f"recorder {why}", "bag": bag,
                    "wall_s": time.monotonic() - started}
        for role, args in nodes:
            _start_child(children, role, node_command(role, args, env), env, logs)
        driver = children[-1]
        while True:
            time.sleep(0.05)
            dead = [c for c in children[1:] if c.returncode is not None]
            if driver in dead and driver.returncode == 0:
                break
            if dead:
                failed = next((c for c in dead if c.returncode != 0), dead[0])
                returncode = EXIT_DIVERGED if failed.returncode == EXIT_DIVERGED else EXIT_RUN_FAILED
                reason = f"{failed.role} exited with {exit_text(failed.returncode)}: {failure_reason(failed)}"
                break
            if recorder.returncode not in (None, 0):
                returncode, reason = EXIT_RUN_FAILED, (f"recorder failed ({exit_text(recorder.returncode)}): "
                                                        f"{failure_reason(recorder)}")
                break
        if returncode == 0 and recorder_ends_itself:    # the recorder ends once the last step is recorded
            try:
                recorder.process.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                reason = "recorder did not see the last step within 30 s; stopped it"
    finally:
        stop_all(children)
        if progress is not None:
            progress.done()
    return {"returncode": returncode, "reason": reason, "bag": bag, "wall_s": time.monotonic() - started}


def add_graph_options(ap: argparse.ArgumentParser) -> None:
    """--domain-id, --share-domain and --discovery: where the graph's participants meet."""
    ap.add_argument("--domain-id", type=domain_id,
                    help="ROS_DOMAIN_ID for the graph (default: one no other graph on this machine uses); "
                         "refused when a participant already uses it")
    ap.add_argument("--share-domain", action="store_true",
                    help="run on --domain-id even when other participants use it (they can then see each other)")
    ap.add_argument("--discovery", choices=tuple(DISCOVERY_RANGES), default="localhost",
                    help="where participants are discovered: this machine only (default), or the subnet")


def graph_domain(args, prog: str) -> tuple[dict, object]:
    """(the children's environment, the held domain lock) for the parsed graph options; one line and
    SystemExit(2) when the domain is taken or the packages are not built."""
    try:
        domain, lock = claim_domain(args.domain_id, share=args.share_domain)
        env = graph_environment(domain, args.discovery)
    except (DomainInUse, FileNotFoundError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT) from None
    remove_stale_shared_memory()          # what a graph killed earlier left behind
    print(f"{prog}: graph on ROS_DOMAIN_ID {domain}, discovery {args.discovery}", flush=True)
    return env, lock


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
                         "three composed in one, or all four in one (the recorder always runs apart)")
    return ap.parse_args(argv)


def summarize_runs(args, results: dict, out: Path) -> None:
    """Each run read back from its bag: printed, summary.json (and --summary-json), the figures."""
    from ftc_core.recording.runs import load_run, summary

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
        docs[label] = doc
        print(f"  [{label}] read back {run.steps} steps from {results[label]['bag']} "
              f"(the run took {results[label]['wall_s']:.1f} s of wall time, start-up included)")
        print("\n".join(describe(doc)))
    if not args.no_figures and "ftc" in runs and runs["ftc"].steps > 1:
        paths = write_figures_for(out, runs)
        print(f"  figures: {', '.join(p.name for p in paths)}")
    if docs:
        main_doc = dict(docs.get("ftc") or next(iter(docs.values())))
        if "no_ftc" in docs:
            main_doc["no_ftc"] = docs["no_ftc"]
        write_text_aside(out / "summary.json", json.dumps(main_doc, indent=2, allow_nan=False) + "\n")
        write_json(args.summary_json, main_doc)


@disk_full_is_one_line("ftc-launch")
def main(argv=None) -> int:
    args = parse_arguments(argv)

    base = load_or_exit(args.params, "ftc-launch")
    duration = args.duration if args.duration is not None else base["plant_sim"]["duration"]
    env, _domain_lock = graph_domain(args, "ftc-launch")
    out = make_run_directory(args.out, datetime.now().strftime("%Y%m%d-%H%M%S"), "ftc-launch")

    plan = [("ftc", not args.no_ftc)] + ([("no_ftc", False)] if args.compare_no_ftc and not args.no_ftc else [])
    catch_interrupts()
    print(f"ftc-launch: {args.params}, {args.mode}, {duration:g} s -> {out}")
    results = {}
    try:
        for label, ftc in plan:
            params = base.with_overrides(lockstep=args.mode == "lockstep", duration=duration, ftc_enabled=ftc)
            print(f"  run '{label}': 4 nodes in {len(PROCESS_LAYOUTS[args.processes])} process(es) + recorder"
                  f"{'' if ftc else ', FTC off'}", flush=True)
            outcome = run_graph(params, label=label, out=out, env=env, show_progress=not args.quiet,
                                layout=args.processes, snapshots=args.snapshots)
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
