"""ftc-replay: run live nodes on a recorded run, with the same or other parameters, and record what they
decide.

The player publishes the recording's inputs of the live nodes (observer and diagnoser: the measurement
and the command; the diagnoser alone: the estimate and the measurement) with /clock; the live nodes
are the ones `ros2 run` starts, with the recording's own parameter file (or --params), changed by
--set; the recorder writes their outputs to a new bag. Lockstep (the default) plays as fast as the
nodes follow, and gives exactly what an offline rerun gives; --rate R plays on the wall clock to
nodes in realtime mode. The graph runs on a ROS domain of its own, as ftc-launch's does. During the playback the diagnoser's threshold, window and arming time can be
changed with `ros2 param set /diagnoser ...`.

A replay with the observer is exact for the closed loop up to the recorded run's own FTC switch:
after it the recorded command came from law (51).
"""

from __future__ import annotations

import json
import sys
from datetime import datetime
from pathlib import Path

import numpy as np
import yaml

from ftc_bringup.graph_plan import recorder_end_args, text_parameter
from ftc_bringup.graph_runs import (
    Interrupted,
    TimedOut,
    add_graph_options,
    catch_interrupts,
    fail_after,
    graph_domain,
    run_processes,
)
from ftc_core.cli.common import (
    ArgumentParser,
    add_allow_model_option,
    add_force_option,
    allow_models,
    apply_settings,
    existing_path,
    limits_are_one_line,
    load_or_exit,
    make_run_directory,
    new_run_directory,
    output_file,
    positive_float,
    refuse_existing_outputs,
    write_json,
    write_text_aside,
    yaml_file,
)
from ftc_core.graph import topics
from ftc_core.graph.exit_codes import EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_RUN_FAILED
from ftc_core.parameters.safe_yaml import describe_yaml_error
from ftc_core.parameters.schema import ParameterError

# The recording modules (numba) are imported by the functions that use them, which run once the arguments
# are checked: a bad option is answered without loading them.

LIVE = {   # the live nodes -> (the topics the player plays, the topics recorded from them)
    "observer": ((topics.MEASUREMENT, topics.COMMAND),
                 (topics.ESTIMATE, topics.EVALUATION, topics.OBSERVER_MODE, topics.FAULT_DETECTED)),
    "diagnoser": ((topics.ESTIMATE, topics.MEASUREMENT), (topics.EVALUATION, topics.FAULT_DETECTED)),
}
DEFAULT_TIMEOUT = 600.0   # s wall: far more than a replay of the presets takes (a few tens of seconds)
FAULT = topics.EVALUATION_NAMES.index("fault")
P = topics.EVALUATION_NAMES.index("P")
P_TH = topics.EVALUATION_NAMES.index("P_th")


def evaluation(bag: Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamps [ns], evaluation vectors) of a bag's /ftc/diagnoser/evaluation."""
    from ftc_core.recording.reader import BagReader

    t, names, values, _, _ = BagReader(bag).joint_states(topics.EVALUATION)
    if tuple(names) != topics.EVALUATION_NAMES:
        raise ValueError(f"{bag}: {topics.EVALUATION} has the entries {names}, expected {topics.EVALUATION_NAMES}")
    return t, values


def detection(t: np.ndarray, values: np.ndarray) -> tuple[float | None, float | None]:
    """(detection time [s], P_th then): the first step whose decision is 'fault'. The time is k dt, as
    in the summaries of ftc-sim and ftc-launch."""
    from ftc_core.recording.alignment import grid_time

    hits = np.flatnonzero(values[:, FAULT] > 0.5)
    if hits.size == 0:
        return None, None
    return float(grid_time(t, None)[0][hits[0]]), float(values[hits[0], P_TH])


def comparison(recorded: Path, replayed: Path) -> dict:
    """The replay's decisions beside the recording's, over the steps both have."""
    t_rec, rec = evaluation(recorded)
    t_new, new = evaluation(replayed)
    common, i_rec, i_new = np.intersect1d(t_rec, t_new, return_indices=True)
    rec_t, rec_th = detection(t_rec, rec)
    new_t, new_th = detection(t_new, new)
    diff = np.abs(rec[i_rec] - new[i_new])
    return {"steps_recorded": int(t_rec.size), "steps_replayed": int(t_new.size), "steps_compared": int(common.size),
            "recorded_detection_time": rec_t, "recorded_threshold": rec_th if rec_th is not None else float(rec[-1, P_TH]),
            "detection_time": new_t, "threshold": new_th if new_th is not None else float(new[-1, P_TH]),
            "max_abs_diff_P": float(diff[:, P].max()) if common.size else None,
            "decisions_differ": int((diff[:, FAULT] != 0).sum())}


def describe(doc: dict) -> list[str]:
    def when(t):
        return "no detection" if t is None else f"detected at {t:.3f} s"
    lines = [f"  recording: {when(doc['recorded_detection_time'])} with P_th = {doc['recorded_threshold']:.6g}",
             f"  replay:    {when(doc['detection_time'])} with P_th = {doc['threshold']:.6g} "
             f"({doc['steps_replayed']} of {doc['steps_recorded']} steps)"]
    if doc["max_abs_diff_P"] is not None:
        differ = doc["decisions_differ"]
        decisions = (f"the decision differs at {differ} of" if differ else "the same decision at all")
        lines.append(f"  max |P replay - P recorded| = {doc['max_abs_diff_P']:.3g}; {decisions} "
                     f"{doc['steps_compared']} steps")
    if doc.get("recorded_switch_time") is not None and "observer" in doc["live"]:
        lines.append(f"  (exact for the closed loop up to the recorded FTC switch at "
                     f"{doc['recorded_switch_time']:.3f} s)")
    return lines


def parse_arguments(argv):
    ap = ArgumentParser(prog="ftc-replay", description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", type=existing_path, help="a recorded run (bag directory or .mcap), e.g. runs/<stamp>/ftc")
    ap.add_argument("--params", type=yaml_file, help="parameter file for the live nodes (default: the one recorded in the bag)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a value, e.g. --set diagnoser.threshold=0.0015 --set gamma0=0.8")
    ap.add_argument("--live", choices=("observer", "diagnoser"), default="observer",
                    help="observer: observer and diagnoser live on the recorded y and u (default); "
                         "diagnoser: only the diagnoser, on the recorded estimate")
    ap.add_argument("--rate", type=positive_float, help="play on the wall clock at this factor to realtime nodes "
                                               "(default: lockstep, as fast as the nodes follow)")
    ap.add_argument("--out", type=new_run_directory, help="run directory, new or empty (default runs/<stamp>-replay)")
    ap.add_argument("--summary-json", type=output_file, help="write the comparison here too")
    ap.add_argument("--timeout", type=positive_float, default=DEFAULT_TIMEOUT,
                    help=f"give up (stop every node, exit 4) after this many wall seconds (default {DEFAULT_TIMEOUT:g})")
    add_graph_options(ap)
    add_allow_model_option(ap)
    add_force_option(ap)
    ap.add_argument("--quiet", action="store_true", help="no live progress line")
    return ap.parse_args(argv)


def read_recording(args):
    """(reader, schedule, parameters with --set applied) of the bag, or an exit code after one line."""
    from ftc_core.recording.playback import Playback, PlaybackError
    from ftc_core.recording.reader import BagReader, TopicNotFoundError
    from ftc_core.analysis.runs import recorded_parameters
    from ftc_core.analysis.run_sets import check_replay_parameters

    played, _ = LIVE[args.live]
    try:
        reader = BagReader(args.bag)
        schedule = Playback.from_bag(args.bag, played, until_gap=args.rate is None)   # as the player reads it
        allow_models(args.allow_model)
        recorded = recorded_parameters(reader)      # refuses a plug-in model the user did not name
        base = load_or_exit(args.params, "ftc-replay") if args.params else recorded
        if base is None:
            raise ParameterError(f"{args.bag} holds no parameter file: give one with --params")
        changed = apply_settings(base, args.set)
        check_replay_parameters(str(args.bag), recorded, changed, args.params or "--set")
        check_stamps_on_grid(args.bag, schedule.times, changed["diagnoser"]["dt"])
        return reader, schedule, changed
    except yaml.YAMLError as exc:
        print(f"ftc-replay: error: {args.bag}: its metadata.yaml is not YAML that can be read: "
              f"{describe_yaml_error(exc)}", file=sys.stderr)
    except (PlaybackError, TopicNotFoundError, ParameterError, OSError, ValueError) as exc:
        print(f"ftc-replay: error: {' '.join(str(exc).split())}", file=sys.stderr)
    return EXIT_BAD_INPUT


def check_stamps_on_grid(bag, times_ns, dt: float) -> None:
    """ValueError when the steps to play are not on the live nodes' dt grid: they would wait for steps that
    never come (parameters of another run, or a forged dt)."""
    dt_ns = round(dt * 1e9)
    off = next((int(t) for t in times_ns if int(t) % dt_ns), None)
    if off is not None:
        raise ValueError(f"{bag}: its step stamped {off / 1e9:g} s is not on the grid of dt = {dt:g} s the live nodes "
                         f"would run at: the parameters do not belong to this recording")


def process_arguments(args, live: list[str], lockstep: bool, params_path: Path, last: float):
    """The ROS arguments of the live nodes, the recorder and the player."""
    played, recorded_topics = LIVE[args.live]
    common = ["--params-file", str(params_path)]
    node_args = common + ["-p", "wait_for_recorder:=true"]
    outputs = recorded_topics + (topics.CLOCK,)
    # off simulated time as in a run (graph_plan.recorder_arguments): it stamps from the /clock it records
    recorder_args = common + ["-p", f"topics:=[{','.join(outputs)}]", *text_parameter("metadata_file", params_path),
                              "-p", f"graph_mode:={'lockstep' if lockstep else 'realtime'}", "-p", "use_sim_time:=false"]
    # the live nodes' own QoS, whatever mode the recording was made in; a subscriber that cannot match it
    # would wait for ever: the player ends the replay at once, naming it
    player_args = [*text_parameter("bag", Path(args.bag).resolve()), "-p", f"topics:=[{','.join(played)}]",
                   "-p", "wait_for_recorder:=true", "-p", f"offer:={'lockstep' if lockstep else 'realtime'}",
                   "-p", "fail_on_incompatible_qos:=true"]
    if lockstep:
        end_topics = [t for t in recorded_topics if t in topics.LOOP_TOPICS]
        recorder_args += recorder_end_args(end_topics, last)
        player_args += ["-p", f"follow:={topics.EVALUATION}"]
    else:   # realtime nodes do not hold their first outputs: give DDS time to match them with the recorder
        player_args += ["-p", f"rate:={args.rate!r}", "-p", "delay:=2.0"]
    return recorder_args, [*((role, node_args) for role in live), ("player", player_args)]


@limits_are_one_line("ftc-replay")
def main(argv=None) -> int:
    args = parse_arguments(argv)
    from ftc_core.analysis.runs import parameters_text

    recording = read_recording(args)
    if isinstance(recording, int):
        return recording
    reader, schedule, changed = recording
    refuse_existing_outputs("ftc-replay", args.summary_json, force=args.force)
    live = ["observer", "diagnoser"] if args.live == "observer" else ["diagnoser"]
    lockstep = args.rate is None
    dt = changed["diagnoser"]["dt"]
    last = schedule.times[-1] / 1e9
    params = changed.with_overrides(lockstep=lockstep, duration=round(last / dt + 1) * dt, loop_nodes=live)
    env, _domain_lock = graph_domain(args, "ftc-replay")
    out = make_run_directory(args.out, datetime.now().strftime("%Y%m%d-%H%M%S") + "-replay", "ftc-replay")
    params_path = out / "replay_params.yaml"
    params_path.write_text(parameters_text(params))
    recorder_args, nodes = process_arguments(args, live, lockstep, params_path, last)
    pace = "lockstep" if lockstep else f"rate {args.rate:g}"
    print(f"ftc-replay: {args.bag} -> {out}: {len(schedule)} steps, live {' + '.join(live)}, {pace}"
          + (f", {', '.join(args.set)}" if args.set else ""))
    if schedule.incomplete:
        print(f"ftc-replay: warning: {schedule.describe()}", file=sys.stderr)

    catch_interrupts()
    disarm = fail_after(args.timeout)
    try:
        outcome = run_processes(label="replay", out=out, env=env, recorder_args=recorder_args, nodes=nodes,
                                duration=last, show_progress=not args.quiet, recorder_ends_itself=lockstep)
    except Interrupted as exc:
        print(f"\nftc-replay: {exc}: stopped every node; the bag so far is kept in {out}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except TimedOut:
        print(f"\nftc-replay: error: the replay did not finish within --timeout {args.timeout:g} s: stopped every "
              f"node; the bag so far is kept in {out}", file=sys.stderr)
        return EXIT_RUN_FAILED
    finally:
        disarm()
    return report(args, reader, live, lockstep, out, outcome)


def report(args, reader, live: list[str], lockstep: bool, out: Path, outcome: dict) -> int:
    """The replay's decisions beside the recording's, printed and written to summary.json."""
    from ftc_core.analysis.runs import recorded_parameters

    if outcome["reason"] and not outcome["returncode"]:
        print(f"  {outcome['reason']}")
    try:
        doc = comparison(Path(args.bag), outcome["bag"])
    except Exception as exc:                 # an empty or unreadable bag, mostly after a failure
        if outcome["returncode"]:            # the failure is the one line to read
            print(f"ftc-replay: replay failed: {outcome['reason']}", file=sys.stderr)
        else:
            print(f"ftc-replay: the replay's bag {outcome['bag']} is not readable: {exc}", file=sys.stderr)
        return outcome["returncode"] or EXIT_BAD_INPUT
    recorded = recorded_parameters(reader)
    switched = recorded is not None and recorded["observer"]["ftc_enabled"]
    doc.update(bag=str(args.bag), replay_bag=str(outcome["bag"]), live=live, mode="lockstep" if lockstep else "realtime",
               rate=args.rate, settings=list(args.set), wall_s=outcome["wall_s"],
               recorded_switch_time=doc["recorded_detection_time"] if switched else None)
    print("\n".join(describe(doc)))
    print(f"  replayed in {outcome['wall_s']:.1f} s; bag {outcome['bag']}")
    write_text_aside(out / "summary.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
    write_json(args.summary_json, doc, force=args.force)
    if outcome["returncode"]:
        print(f"ftc-replay: replay failed: {outcome['reason']}", file=sys.stderr)
    return outcome["returncode"]


if __name__ == "__main__":
    sys.exit(main())
