"""Running a graph of node processes, for ftc-launch and ftc-replay: the recorder first (its bag open
before any node starts; or in the first of the nodes' processes it is hosted in, before the later ones
start), then the nodes, the last one driving the run; its end, a node's death, Ctrl-C or SIGTERM stops
them all. No numba here: both tools build their parsers with this module loaded."""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from ftc_bringup.graph_plan import hosted_recorder_arguments, text_parameter
from ftc_bringup.processes import (
    DISCOVERY_RANGES,
    Child,
    DomainInUse,
    claim_domain,
    graph_environment,
    last_lines,
    node_command,
    remove_stale_shared_memory,
    start,
    stop_all,
)
from ftc_core.cli.common import domain_id
from ftc_core.graph.exit_codes import EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_RUN_FAILED
from ftc_core.graph.roles import RECORDER_READY

#: How long the recorder may take to open its bag (a loaded machine, a cold numba cache) before the run fails.
RECORDER_START_S = 60.0
#: Once the recorder has finished the bag by itself (every end topic at the last step), how long the other
#: processes may take to exit: their work is done and recorded, and one seen spinning in its DDS teardown
#: (rcl_node_fini) for minutes is killed after this, the run counted as complete and the stall reported.
TEARDOWN_S = 15.0
#: After a node failed: how long the recorder gets to take its last messages before everything is stopped.
LAST_WORD_S = 0.5
#: A run whose recorder reports no new step for this long, with every process alive, has stalled: stopped.
NO_PROGRESS_S = 300.0


class Interrupted(Exception):
    pass


class TimedOut(Exception):
    """The wall-clock limit set with fail_after went by."""


_signals = {"deferred": False, "pending": None, "timed_out": False}


def _raise_unless_deferred(exc: Exception) -> None:
    # held back while a child starts: raised within the fork's handlers, the exception is printed and
    # dropped ("Exception ignored"), and the child would not be in the list that stop_all stops
    if _signals["deferred"]:
        _signals["pending"] = exc
        return
    raise exc


def _interrupt(signum, _frame):
    # only the first signal interrupts: a second Ctrl-C or SIGTERM must not cut the clean-up short
    # (stop_all escalates to SIGKILL by itself), else a child that ignores SIGINT is left running
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _raise_unless_deferred(Interrupted(signal.Signals(signum).name))


def catch_interrupts() -> None:
    """From now on, the first SIGINT or SIGTERM raises Interrupted (the children are then stopped)."""
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)


def _time_is_up(_signum, _frame):
    _signals["timed_out"] = True
    _raise_unless_deferred(TimedOut())


def fail_after(seconds: float):
    """From now on, TimedOut is raised once `seconds` of wall time have gone by (SIGALRM); returns the
    function that takes the limit back."""
    previous = signal.signal(signal.SIGALRM, _time_is_up)
    signal.alarm(max(1, round(seconds)))

    def disarm() -> None:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
        _signals["timed_out"] = False

    return disarm


def _check_timed_out() -> None:
    """TimedOut, if the limit went by: again, for a raise from the signal handler that landed where Python
    drops exceptions (a finalizer, a fork's handler) and was lost (seen once: a replay ran to its end)."""
    if _signals["timed_out"]:
        raise TimedOut()


def _start_child(children: list[Child], *args, **kwargs) -> Child:
    """start() with a signal held back until the child is in `children` (so stop_all sees it)."""
    _signals["deferred"] = True
    try:
        child = start(*args, **kwargs)
        children.append(child)
    finally:
        _signals["deferred"] = False
    pending, _signals["pending"] = _signals["pending"], None
    if pending is not None:
        raise pending
    return child


class Progress:
    """Reads the recorder's progress lines ('recorder: t=... messages=...') from the output of its process
    (its own, or the one it is hosted in) and shows one live line; keeps what ended its recording."""

    def __init__(self, child: Child, duration: float, label: str, show: bool):
        self.child, self.duration, self.label, self.show = child, duration, label, show
        self.t = 0.0
        self.ended_by = None                  # from 'recorder: wrote ..., ended by <reason>'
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
                if line.startswith("recorder: wrote ") and ", ended by " in line:
                    self.ended_by = line.rsplit(", ended by ", 1)[1].strip()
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
            _check_timed_out()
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


def failure_reason(child: Child, recorder_first: bool = False) -> str:
    """The last error line of `child`'s log (`recorder_first`: the recorder's own, if it wrote one, for
    a process that hosts it)."""
    lines = (last_lines(child.log_path, 3, "recorder: error") or last_lines(child.log_path, 3, "recorder: bad parameter")
             if recorder_first else [])
    lines = lines or last_lines(child.log_path, 3, "ERROR") or last_lines(child.log_path, 3, "error")
    lines = lines or last_lines(child.log_path, 3)
    return lines[-1].split("]: ", 1)[-1] if lines else "no output"


def run_processes(*, label: str, out: Path, env: dict, recorder_args: list[str], nodes: list[tuple[str, list[str]]],
                  duration: float, show_progress: bool = True, recorder_ends_itself: bool = True,
                  recorder_host: str | None = None) -> dict:
    """Start the recorder (its bag: out/label), then `nodes` in order, each `(role, ros args)`; the last
    one drives the run, and its exit 0 ends it. Any other exit ends it too, as a failure. Then the
    recorder finishes (by its end criterion, or by SIGINT when `recorder_ends_itself` is False) and
    everything is stopped. `recorder_host`: the role of the node process that hosts the recorder
    (graph_plan.hosting_the_recorder; it gets `recorder_args`), else the recorder runs in a process of its
    own. Returns {'returncode', 'reason', 'bag', 'wall_s'}."""
    if recorder_host is not None and recorder_host not in (role for role, _ in nodes):
        raise ValueError(f"no node process {recorder_host!r} to host the recorder")
    bag = out / label
    logs = out / "logs" / label
    recorder_args = [*recorder_args, *text_parameter("output", bag)]
    children: list[Child] = []
    recorder = progress = None             # the recorder's process (its own or its host's), its output
    started = time.monotonic()
    returncode, reason = 0, ""

    def failed_to_start(recorder: Child) -> dict:
        why = (f"exited with {exit_text(recorder.returncode)}: {failure_reason(recorder, recorder_first=True)}"
               if recorder.returncode is not None else f"did not open its bag within {RECORDER_START_S:g} s")
        where = f" (hosted in {recorder.role})" if recorder_host else ""
        return {"returncode": EXIT_RUN_FAILED, "reason": f"recorder{where} {why}", "bag": bag,
                "wall_s": time.monotonic() - started}

    try:
        if recorder_host is None:
            recorder = _start_child(children, "recorder", node_command("recorder", recorder_args, env), env, logs,
                                    pipe=True)
            progress = Progress(recorder, duration, label, show_progress)
            if not progress.wait_ready(RECORDER_START_S):
                return failed_to_start(recorder)
        for role, args in nodes:
            hosting = role == recorder_host
            child = _start_child(children, role, node_command(role, [*args, *hosted_recorder_arguments(recorder_args)]
                                                                    if hosting else args, env), env, logs, pipe=hosting)
            if hosting:
                recorder, progress = child, Progress(child, duration, label, show_progress)
                if not progress.wait_ready(RECORDER_START_S):
                    return failed_to_start(recorder)
        loop = children if recorder_host else children[1:]      # the recorder's host is a loop process
        driver = children[-1]
        recorded_at = None                 # when the recorder finished the bag by itself
        progress_seen = (progress.t, time.monotonic())
        while True:
            time.sleep(0.05)
            _check_timed_out()
            now = time.monotonic()
            dead = [c for c in loop if c.returncode is not None]
            if driver in dead and driver.returncode == 0:
                break
            dead = [c for c in dead if c.returncode != 0]   # a loop node ends by itself (0) when the plant has ended
            if recorder_ends_itself and recorder.returncode == 0 and not dead:
                recorded_at = recorded_at or now
                if now - recorded_at > TEARDOWN_S:
                    reason = _kill_the_stuck(loop)
                    break
                continue
            if progress.t != progress_seen[0]:
                progress_seen = (progress.t, now)
            elif now - progress_seen[1] > NO_PROGRESS_S and not dead and recorder.returncode is None:
                returncode, reason = EXIT_RUN_FAILED, (f"no progress for {NO_PROGRESS_S:g} s (the recorder is "
                                                       f"at t = {progress.t:g} s): stopped every process")
                break
            if dead:
                failed = dead[0]
                # its last messages (the ERROR status saying why) are on their way to the recorder, which a
                # SIGINT now would close the bag before taking (seen lost in two full test runs)
                time.sleep(LAST_WORD_S)
                returncode = EXIT_DIVERGED if failed.returncode == EXIT_DIVERGED else EXIT_RUN_FAILED
                if failed is recorder and last_lines(failed.log_path, 1, "recorder: error"):   # its host, by it
                    reason = f"recorder failed ({exit_text(failed.returncode)}): {failure_reason(failed, True)}"
                else:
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
            else:
                progress.thread.join(timeout=2.0)      # its last line read
                if progress.ended_by not in (None, "end_time"):
                    reason = f"the recorder did not see the last step (its recording ended by {progress.ended_by})"
    finally:
        stop_all(children)
        if progress is not None:
            progress.done()
    if returncode == 0 and recorder is not None and recorder.returncode == -signal.SIGKILL and progress.ended_by is None:
        # it did not close its bag when told to (a recorder starved of CPU, stopped, hung): the bag lacks its
        # summary and completion mark, and the run is not one to use as it is
        returncode, reason = EXIT_RUN_FAILED, (f"{reason + '; ' if reason else ''}the recorder did not close its "
                                               f"bag when stopped and was killed: the bag is unfinished "
                                               f"(readable, marked truncated)")
    return {"returncode": returncode, "reason": reason, "bag": bag, "wall_s": time.monotonic() - started}


def _kill_the_stuck(children: list[Child]) -> str:
    """SIGKILL the processes still running after the recorded end of the run; what to report."""
    stuck = [c for c in children if c.returncode is None]
    for child in stuck:
        child.signal(signal.SIGKILL)
    names = ", ".join(c.role for c in stuck)
    return (f"the run was recorded to its end, but {names} did not exit within {TEARDOWN_S:g} s after it "
            f"(stuck in its teardown): killed; the run is complete")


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
