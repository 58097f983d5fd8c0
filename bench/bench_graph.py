"""Node-graph speed (not a test; prints figures, all measured in this one run):

1. bare rclpy rings of separate processes passing one 24-entry JointState: 3 hops (the lockstep loop's
   critical path: command -> observer -> estimate -> diagnoser -> evaluation -> controller) and
   4 hops (one per node), both the plain rclpy way and the raw + EventsExecutor way the ftc_ros nodes use;
2. the lockstep graph in the separate layout (five processes: the four nodes and the recorder), beside a
   bare ring with the same messages (bench/graph_ring.py: five raw + EventsExecutor processes publishing and
   reading what the graph's processes do in a step, the same topics, types, QoS, readers and bytes, taken
   from the separate run's bag; the recorder's stand-in reads every recorded topic and writes nothing), and
   the ratio (issue 20's target: >= 0.6); the four node processes without the recorder beside that ring
   without its recorder; the CPU each process spends per step; then, with the recorder, the loop nodes
   composed (the plant apart from the other three, and all four in one process), with the CPU per step of
   each process (what holds on a shared machine, where steps/s do not), each with the recorder hosted in
   the composed process of the observer (ftc-launch's default there) and apart (`--recorder apart`;
   bench/bench_recorder.py compares the two alone, start-up left out);
3. realtime at 1 kHz (--realtime-seconds, 40 s by default; 0 skips the realtime runs) and 200 Hz (5 s), for
   each of those layouts:
   the fraction of late plant steps (later than 0.2 dt; target: within 1 point of the floor), beside the
   same figure for a bare Python loop sleeping to the same deadlines with no ROS at all (what this
   machine's scheduler allows), the real-time factor (target >= 0.99), whether the run diverged and when,
   the periods the plant skipped after stalls, the command lag (steps between a command's stamp and the
   step it was applied at: p99 and max) and the steps the observer skipped (it reads the newest measurement);
   at 1 kHz also the four in one process with the recorder apart (one-recorder-apart); with --echo TOPIC,
   each layout once more at 1 kHz while a `ros2 topic echo TOPIC` stand-in in another process prints
   every message (what watching a loop topic costs the run).

The composed layouts run with the intra-process hand-over (ftc_common.handover) and again without it
(FTC_HANDOVER=off, `ftc-launch --handover off`), in the same run, so that each figure has its comparison.

    python bench/bench_graph.py [--steps 5000] [--realtime-seconds 40 (0: lockstep only)] [--realtime-only]
                                [--separate-only [--rounds 5]] [--layouts one ...] [--echo /ftc/observer/estimate]
                                [--domains LO HI]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "graph"))   # rosgraph: the graph tests' helpers
from rosgraph import domain_id, executable, ros_env, start, stop  # noqa: E402

from ftc_core.scheme.parameter_set import load_parameter_file  # noqa: E402
from ftc_core.graph import topics  # noqa: E402
from ftc_core.graph.cdr import serialize_uint64  # noqa: E402
from ftc_core.graph.lockstep import RECORDER_LAG  # noqa: E402
from ftc_core.graph.qos import INFINITE, CLOCK_SUBSCRIPTION_QOS, QosProfile  # noqa: E402
from ftc_core.recording.codec import deserialize  # noqa: E402
from ftc_core.recording.reader import BagReader  # noqa: E402
from ftc_core.analysis.runs import parameters_text  # noqa: E402
from ftc_bag.recorder_node import adapted_policy  # noqa: E402
from ftc_common import realtime  # noqa: E402

LAYOUTS = ("separate", "plant-apart", "one")     # ftc-launch --processes
#: ROS_DOMAIN_ID ranges of the graph's runs and of the rings (--domains sets one range for both)
DOMAINS, RING_DOMAINS = (62, 71), (72, 81)
NODES = (("ftc_observer", "observer_node"), ("ftc_diagnoser", "diagnoser_node"), ("ftc_controller", "controller_node"))


def ring(hops: int, loops: int, style: str) -> float:
    env = ros_env(domain_id(*RING_DOMAINS))
    procs = [start([sys.executable, ROOT / "bench" / "ring_node.py", str(i), str(hops), str(loops), style], env)
             for i in range(1, hops)]
    try:
        out = subprocess.run([sys.executable, ROOT / "bench" / "ring_node.py", "0", str(hops), str(loops), style],
                             env=env, capture_output=True, text=True, timeout=180).stdout
    finally:
        stop(*procs)
    match = re.search(r"([0-9.]+) loops/s", out)
    return float(match.group(1)) if match else float("nan")


LOOP_ROLES = ("plant_sim", "observer", "diagnoser", "controller")


def ring_qos(q: QosProfile) -> dict:
    """A graph QoS profile as graph_ring.py takes it (the graph's durations are all infinite)."""
    if any(getattr(q, name) != INFINITE for name in ("deadline", "lifespan", "liveliness_lease_duration")):
        raise ValueError(f"graph_ring.py takes no finite durations: {q}")
    return {"history": q.history, "depth": q.depth, "reliability": q.reliability, "durability": q.durability}


def graph_ring_spec(bag: Path, steps: int, with_recorder: bool) -> dict:
    """What each process of a lockstep run of the graph publishes and reads, for bench/graph_ring.py: the
    topics, types and QoS of ftc_core.graph.topics, a real message of each topic from `bag` (its bytes as
    recorded), the readers each step output waits for, and, with the recorder, one reading every topic the
    bag holds with the QoS the recorder derives from the offers it records. Every loop node reads /clock
    (its time source: use_sim_time; the recorder runs without one), the plant the recorder's progress."""
    reader = BagReader(bag)
    sample: dict[str, bytes] = {}
    for topic, _, data in reader.messages():
        if topic == topics.DIAGNOSTICS:
            for status in deserialize("diagnostic_msgs/msg/DiagnosticArray", data).status:
                sample.setdefault(f"{topic} {status.name}", data)
        else:
            sample.setdefault(topic, data)
    roles = [*LOOP_ROLES, *(("recorder",) if with_recorder else ())]
    spec = {role: {"publishers": {}, "subscriptions": [], "step_inputs": [], "step_outputs": [], "once": [],
                   "lead": int(role in ("plant_sim", "observer")), "finishes": role == "plant_sim",
                   "holds_on": "", "counts": [], "announces": ""} for role in roles}
    for t in topics.GRAPH:
        writers = roles if t.name == topics.DIAGNOSTICS else [t.publisher] if t.publisher in roles else []
        if t.name == topics.RECORDER_PROGRESS:
            writers = ["recorder"] if with_recorder else []
        readers = [role for role in t.subscribers if role in roles]
        for role in writers:
            data = sample.get(f"{t.name} {role}" if t.name == topics.DIAGNOSTICS else t.name)
            if t.name == topics.RECORDER_PROGRESS:
                data = serialize_uint64(0)                # not recorded; graph_ring.py writes its counts into it
            if data is None and t.name == topics.DIAGNOSTICS:
                continue                                  # none recorded (a short run): the ring sends none either
            if data is None:
                raise ValueError(f"{bag}: no {t.name} message to take the ring's bytes from")
            stepped = t.qos == "loop" or t.name == topics.CLOCK
            spec[role]["publishers"][t.name] = {
                "type": t.type, "qos": ring_qos(topics.qos_for(t.qos, True)), "data": data.hex(),
                "readers": len(readers) + with_recorder if t.qos == "loop" else 0}
            if stepped:
                spec[role]["step_outputs"].append(t.name)
            elif t.qos == "latched":
                spec[role]["once"].append(t.name)
        for role in readers:
            spec[role]["subscriptions"].append({"topic": t.name, "type": t.type, "kind": "step",
                                                "qos": ring_qos(topics.qos_for("input", True))})
            spec[role]["step_inputs"].append(t.name)
    for role in LOOP_ROLES:                               # their time sources (the recorder has none)
        spec[role]["subscriptions"].append({"topic": topics.CLOCK, "type": "rosgraph_msgs/msg/Clock", "kind": "none",
                                            "qos": ring_qos(CLOCK_SUBSCRIPTION_QOS)})
    if with_recorder:
        spec["plant_sim"]["holds_on"] = topics.RECORDER_PROGRESS
        spec["plant_sim"]["subscriptions"].append({"topic": topics.RECORDER_PROGRESS, "type": "std_msgs/msg/UInt64",
                                                   "kind": "progress", "qos": ring_qos(topics.qos_for("clock", True))})
        recorder = spec["recorder"]
        recorder["counts"], recorder["announces"] = [*topics.LOOP_TOPICS, topics.CLOCK], topics.RECORDER_PROGRESS
        for topic, (type_name, offers) in reader.topics.items():
            kind = "count" if topic in recorder["counts"] else "none"
            depth, reliable, latched = adapted_policy(offers)
            recorder["subscriptions"].append({"topic": topic, "type": type_name, "kind": kind, "qos": {
                "history": "keep_last", "depth": depth, "reliability": "reliable" if reliable else "best_effort",
                "durability": "transient_local" if latched else "volatile"}})
    return {"steps": steps, "recorder_lag": RECORDER_LAG, "roles": spec}


def graph_ring(spec: dict, tmp: Path) -> tuple[float, dict[str, float]]:
    """loops/s of bench/graph_ring.py's processes for `spec`, and the CPU seconds per loop of each (the
    plant's from its first step to its last, the others' over the plant's run)."""
    path = tmp / f"ring_{len(spec['roles'])}.json"
    path.write_text(json.dumps(spec))
    env = ros_env(domain_id(*RING_DOMAINS))
    script = ROOT / "bench" / "graph_ring.py"
    procs = {role: start([sys.executable, script, role, path], env) for role in spec["roles"] if role != "plant_sim"}
    try:
        time.sleep(2.0)                                   # past their start-up (imports, DDS discovery)
        before = {role: cpu_seconds(proc.pid) for role, proc in procs.items()}
        out = subprocess.run([sys.executable, script, "plant_sim", path], env=env, capture_output=True, text=True,
                             timeout=600).stdout
        cpu = {role: (cpu_seconds(proc.pid) - before[role]) / spec["steps"] for role, proc in procs.items()}
    finally:
        stop(*procs.values())
    match = re.search(r"([0-9.]+) steps/s, ([0-9.]+) cpu s", out)
    if not match:
        return float("nan"), cpu
    return float(match.group(1)), {"plant_sim": float(match.group(2)) / spec["steps"], **cpu}


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a live process (/proc/<pid>/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def ticker_seconds(pid: int) -> float:
    """CPU seconds of a live process's threads in SCHED_FIFO at the ticker's priority: the plant's ticker,
    which in `one` runs every loop node's step (the hand-over delivers in its thread); 0 without one."""
    return sum(realtime.thread_cpu_ns(int(thread_id), pid) for thread_id in os.listdir(f"/proc/{pid}/task")
               if realtime.fifo_priority(int(thread_id)) == realtime.DEFAULT_PRIORITY) / 1e9


def lockstep_graph(steps: int, tmp: Path) -> tuple[float, dict[str, float]]:
    """steps/s of the four nodes without a recorder, and the CPU seconds per step of the three that
    wait for the plant (measured from the plant's start to its end)."""
    params = load_parameter_file(ROOT / "config" / "practical.yaml").with_overrides(duration=steps * 1e-3)
    path = tmp / "bench.yaml"
    path.write_text(parameters_text(params))
    env = ros_env(domain_id(*DOMAINS))
    nodes = {exe: start([executable(pkg, exe), "--ros-args", "--params-file", path], env) for pkg, exe in NODES}
    try:
        before = settled_cpu({exe: proc.pid for exe, proc in nodes.items()})
        log = tmp / "plant.log"
        plant = start([executable("ftc_plant_sim", "plant_sim_node"), "--ros-args", "--params-file", path], env, log=log)
        plant.wait(timeout=600)
        cpu = {exe: (cpu_seconds(proc.pid) - before[exe]) / steps for exe, proc in nodes.items()}
    finally:
        stop(*nodes.values())
    match = re.search(r"\(([0-9.]+) steps/s\)", log.read_text())
    return (float(match.group(1)) if match else float("nan")), cpu


def settled_cpu(pids: dict[str, int], timeout: float = 60.0) -> dict[str, float]:
    """The CPU seconds of each process once none of them has used more than 20 ms of it in half a second
    (their start-up, the compiled kernels' loading included, is over), or after `timeout`."""
    deadline = time.monotonic() + timeout
    before = {name: cpu_seconds(pid) for name, pid in pids.items()}
    while True:
        time.sleep(0.5)
        now = {name: cpu_seconds(pid) for name, pid in pids.items()}
        if all(now[name] - before[name] < 0.02 for name in pids) or time.monotonic() > deadline:
            return now
        before = now


def bare_timer_loop(dt: float, seconds: float) -> float:
    """The fraction of ticks later than 0.2 dt of a bare Python loop sleeping to absolute deadlines (no ROS,
    ordinary scheduling: the floor the plant's late steps are compared with)."""
    late = 0
    ticks = int(seconds / dt)
    tick = time.monotonic()
    for _ in range(ticks):
        tick += dt
        time.sleep(max(0.0, tick - time.monotonic()))
        lateness = time.monotonic() - tick
        late += lateness > 0.2 * dt
        tick += int(lateness // dt) * dt                  # skip missed periods, as the plant does
    return late / ticks


def descendants(pid: int) -> list[int]:
    """The live processes below `pid` (from /proc)."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parents[int(entry.name)] = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    found, frontier = [], [pid]
    while frontier:
        children = [child for child, parent in parents.items() if parent in frontier]
        found += children
        frontier = children
    return found


def process_name(pid: int) -> str:
    """'recorder', 'plant_sim', 'observer+diagnoser+controller', ... from the process's command line."""
    words = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    exe = Path(words[1] if len(words) > 1 and "python" in Path(words[0]).name else words[0]).name
    if exe == "container":
        return "+".join(words[2:words.index("--ros-args")] if "--ros-args" in words else words[2:])
    return exe.removesuffix("_node")


def launched(seconds: float, tmp: Path, name: str, *extra: str, params: Path | None = None,
             echo: str = "") -> tuple[Path, int, dict]:
    """An ftc-launch run: its run directory, exit code and the CPU seconds of each of its Python processes
    (sampled every 0.1 s, so the last tenth of a second of each is missing). `echo`: a topic that a
    `ros2 topic echo` stand-in (tests/graph/topic_echo.py) in a process of its own prints throughout the
    run, to out/echo.txt."""
    out = tmp / name
    domain = domain_id(*DOMAINS)
    launcher = start([str(Path(sys.executable).parent / "ftc-launch"), "--params", str(params or ROOT / "config" / "practical.yaml"),
                      "--duration", str(seconds), "--out", str(out), "--quiet", "--no-figures",
                      "--domain-id", str(domain), *(("--share-domain",) if echo else ()), *extra], ros_env(0))
    echoing = None
    if echo:
        with open(tmp / f"{name}_echo.txt", "w") as sink:
            echoing = subprocess.Popen([sys.executable, ROOT / "tests" / "graph" / "topic_echo.py", echo, "--count",
                                        str(10**9), "--timeout", str(seconds + 120)], env=ros_env(domain),
                                       stdout=sink, stderr=subprocess.DEVNULL)
    names: dict[int, str] = {}
    cpu: dict[int, float] = {}
    ticker: dict[int, float] = {}
    deadline = time.monotonic() + 900
    while launcher.poll() is None and time.monotonic() < deadline:
        for pid in descendants(launcher.pid):
            try:
                # read each time: a child forked but not yet exec'd shows the launcher's command line
                names[pid] = process_name(pid) or names.get(pid, "")
                cpu[pid] = cpu_seconds(pid)
                ticker[pid] = ticker_seconds(pid) or ticker.get(pid, 0.0)
            except (OSError, ValueError, IndexError):
                pass
        time.sleep(0.1)
    stop(launcher)                                        # only if it overran the deadline
    if echoing is not None:
        stop(echoing)
        (tmp / f"{name}_echo.txt").replace(out / "echo.txt")
    # the `ros2 run` wrappers (when the ROS CLI is installed) only start their node
    per_name = {names[pid]: seconds for pid, seconds in cpu.items() if names.get(pid) not in ("", None, "ros2")}
    per_name.update({f"{names[pid]}'s ticker thread": seconds for pid, seconds in ticker.items()
                     if seconds and names.get(pid) not in ("", None, "ros2")})
    return out, launcher.returncode, per_name


def plant_rate(logs: Path) -> float:
    """The plant's steps/s from its last log line, in its own log or its container's."""
    log = next(p for p in sorted(logs.glob("*.log")) if "plant_sim" in p.name)
    match = re.search(r"\(([0-9.]+) steps/s\)", log.read_text())
    return float(match.group(1)) if match else float("nan")


def loop_figures(out: Path, until: float | None) -> dict:
    """The plant's last /diagnostics report up to simulated time `until` (the divergence: later reports
    are of a plant running on without commands), with the steps the observer skipped by then."""
    last, skipped = {}, "0"
    for _, log_time, data in BagReader(out / "ftc").messages(["/diagnostics"]):
        if until is not None and log_time > until * 1e9:
            break
        for status in deserialize("diagnostic_msgs/msg/DiagnosticArray", data).status:
            values = {kv.key: kv.value for kv in status.values}
            if status.name == "plant_sim":
                last = {**values, "message": status.message}
            elif status.name == "observer":
                skipped = values.get("skipped_steps", skipped)
    return {**last, "observer_skipped": skipped}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--realtime-seconds", type=float, default=40.0, help="length of each 1 kHz realtime run")
    ap.add_argument("--realtime-only", action="store_true", help="only part 3 (the realtime runs)")
    ap.add_argument("--separate-only", action="store_true",
                    help="lockstep: only the separate layout and the four node processes, beside the rings with "
                         "their messages")
    ap.add_argument("--rounds", type=int, default=1,
                    help="separate runs with the recorder, each between two runs of its ring; with more than one, "
                         "the median ratio too (the load moves a single ratio by 0.1 and more)")
    ap.add_argument("--domains", nargs=2, type=int, metavar=("LO", "HI"),
                    help="ROS_DOMAIN_ID range of every run (default: 62-71 for the graph, 72-81 for the rings)")
    ap.add_argument("--layouts", nargs="+", choices=(*LAYOUTS, "one-recorder-apart"),
                    default=[*LAYOUTS, "one-recorder-apart"],
                    help="realtime layouts (the composed ones with the recorder hosted; one-recorder-apart: the "
                         "four in one process, the recorder in its own)")
    ap.add_argument("--echo", metavar="TOPIC", default="",
                    help="also run each 1 kHz layout (hand-over on) with TOPIC echoed throughout from another "
                         "process, as `ros2 topic echo TOPIC` does (e.g. /ftc/observer/estimate)")
    args = ap.parse_args()
    if args.domains:
        global DOMAINS, RING_DOMAINS
        DOMAINS = RING_DOMAINS = tuple(args.domains)
    print(f"machine: {os.cpu_count()} cores, load average {' '.join(f'{v:.1f}' for v in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if not args.realtime_only:
            lockstep_part(args.steps, tmp, args.separate_only, args.rounds)
        if args.realtime_seconds > 0:
            for dt, label, seconds in ((0.001, "1 kHz", args.realtime_seconds), (0.005, "200 Hz", 5.0)):
                for layout in args.layouts:
                    for handover in ("on", "off") if layout != "separate" else ("on",):
                        if layout == "one-recorder-apart" and dt != 0.001:
                            continue
                        realtime_run(dt, label, seconds, layout, tmp, handover)
                        if args.echo and dt == 0.001 and handover == "on":
                            realtime_run(dt, label, seconds, layout, tmp, handover, echo=args.echo)
        print(f"load average at the end: {' '.join(f'{v:.1f}' for v in os.getloadavg())}")


def lockstep_part(steps: int, tmp: Path, separate_only: bool = False, rounds: int = 1) -> None:
    """Parts 1 and 2: the rings, then the lockstep graph in each layout (`separate_only`: the separate layout
    and the four node processes beside the rings with their messages, nothing else; `rounds` separate runs
    with the recorder, each between two runs of its ring)."""
    rings = {} if separate_only else {(h, s): ring(h, 3000, s) for h in (3, 4) for s in ("plain", "fast")}
    for (hops, style), rate in rings.items():
        print(f"bare ring of one 24-entry JointState, {hops} hops, {style:5s}: {rate:7.0f} loops/s")
    # a short separate run first: its bag gives the message rings their bytes; each graph run between two
    # runs of its ring (the machine's load moves), the ratio to their mean
    short = steps // 10
    out, _, short_cpu = launched(short * 1e-3, tmp, "rec-separate-short", "--processes", "separate")
    spec5, spec4 = (graph_ring_spec(out / "ftc", steps, with_recorder=recorder) for recorder in (True, False))
    ring5 = [graph_ring(spec5, tmp)]
    ratios = []
    for round_ in range(1, rounds + 1):
        out, _, cpu = launched(steps * 1e-3, tmp, f"rec-separate-{round_}", "--processes", "separate")
        separate = plant_rate(out / "logs" / "ftc")
        loop_cpu = {name: (seconds - short_cpu.get(name, 0.0)) / (steps - short) for name, seconds in cpu.items()}
        ring5.append(graph_ring(spec5, tmp))
        ratios.append(2 * separate / (ring5[-2][0] + ring5[-1][0]))
        of_rounds = f" (round {round_} of {rounds})" if rounds > 1 else ""
        print(f"bare ring with the graph's messages, five processes (the recorder's stand-in reading everything, "
              f"writing nothing), before and after the graph's run{of_rounds}: {ring5[-2][0]:.0f} and "
              f"{ring5[-1][0]:.0f} loops/s; CPU per loop (after): " + per_step_text(ring5[-1][1]))
        print(f"lockstep graph, separate (ftc-launch --processes separate, recorder apart){of_rounds}: {separate:.0f} "
              f"steps/s, ratio {ratios[-1]:.2f} to that ring (target >= 0.6); CPU per step, start-up left out (a run "
              f"of {steps} steps minus one of {short}): " + per_step_text(loop_cpu))
    if rounds > 1:
        print(f"separate with the recorder against its ring, {rounds} rounds: ratios "
              f"{', '.join(f'{r:.2f}' for r in ratios)}, median {statistics.median(ratios):.2f} (target >= 0.6)")
    ring4 = [graph_ring(spec4, tmp)]
    bare, cpu = lockstep_graph(steps, tmp)
    ring4.append(graph_ring(spec4, tmp))
    print(f"bare ring with the graph's messages, four processes (no recorder), before and after: {ring4[0][0]:.0f} "
          f"and {ring4[1][0]:.0f} loops/s; CPU per loop (after): " + per_step_text(ring4[1][1]))
    print(f"lockstep graph, 4 node processes, no recorder: {bare:.0f} steps/s, ratio "
          f"{2 * bare / (ring4[0][0] + ring4[1][0]):.2f} to that ring; CPU per step of the three that wait for the "
          f"plant: " + per_step_text({exe.removesuffix("_node"): seconds for exe, seconds in cpu.items()}))
    for (hops, style), rate in rings.items():
        print(f"    ratio to the 1-message {hops}-hop {style} ring: {bare / rate:.2f}")
    if separate_only:
        return
    for layout, handover, recorder in (("plant-apart", "on", "hosted"),
                                       ("plant-apart", "on", "apart"), ("plant-apart", "off", "hosted"),
                                       ("one", "on", "hosted"), ("one", "on", "apart"), ("one", "off", "hosted")):
        out, _, cpu = launched(steps * 1e-3, tmp, f"rec-{layout}-{handover}-{recorder}", "--processes", layout,
                               "--handover", handover, "--recorder", recorder)
        rate = plant_rate(out / "logs" / "ftc")
        print(f"lockstep graph with the recorder (ftc-launch --processes {layout} --handover {handover} --recorder "
              f"{recorder}): {rate:.0f} steps/s (ratio {rate / rings[(4, 'fast')]:.2f} to the 1-message fast 4-hop ring"
              f"{'; target >= 3000' if layout == 'one' else ''}); CPU per step, start-up included: "
              + per_step_text({name: seconds / steps for name, seconds in cpu.items()}))


def per_step_text(cpu: dict[str, float]) -> str:
    return ", ".join(f"{name} {seconds * 1e3:.2f} ms" for name, seconds in cpu.items())


def realtime_run(dt: float, label: str, seconds: float, layout: str, tmp: Path, handover: str = "on",
                 echo: str = "") -> None:
    params = load_parameter_file(ROOT / "config" / "practical.yaml").with_overrides(dt=dt)
    path = tmp / f"rt_{label.replace(' ', '')}.yaml"
    path.write_text(parameters_text(params))
    placement = ["--processes", "one", "--recorder", "apart"] if layout == "one-recorder-apart" else ["--processes", layout]
    out, code, cpu = launched(seconds, tmp, f"rt{dt}-{layout}-{handover}{'-echo' if echo else ''}", "--mode", "realtime",
                              *placement, "--handover", handover, params=path, echo=echo)
    diverged = divergence(out / "logs" / "ftc")
    figures = loop_figures(out, float(diverged) if diverged else None)
    steps = int(figures.get("step", 0)) or 1
    late = int(figures.get("late_steps", 0))
    floor = bare_timer_loop(dt, min(seconds, 10.0))
    result = f"diverged at t = {diverged} s" if diverged else ("completed" if code == 0 else "failed")
    echoed = f", with {echo} echoed from another process ({echo_count(out / 'echo.txt')} messages printed)" if echo else ""
    print(f"realtime {label}, --processes {layout} --handover {handover}{echoed}, {seconds:g} s: {late}/{steps} late steps ({100 * late / steps:.1f} %; "
          f"a bare Python timer loop here: {100 * floor:.1f} %), real-time factor {figures.get('real_time_factor')}, "
          f"{result} (exit {code}); skipped periods {figures.get('skipped_periods')}, stale "
          f"{figures.get('stale_steps')}, max lateness {float(figures.get('max_lateness_s', 'nan')) * 1e3:.1f} ms, "
          f"ticker {figures.get('scheduling')}; command lag p99 {figures.get('command_lag_p99_steps')} max "
          f"{figures.get('max_command_lag_steps')} steps, the ticker's CPU in its steps {figures.get('step_cpu_us')} us "
          f"a step (the clock poll left out), "
          f"observer skipped {figures.get('observer_skipped')} steps (figures up to the divergence, if any); CPU per "
          f"step, start-up included: " + ", ".join(f"{name} {seconds_ / steps * 1e6:.0f} us" for name, seconds_ in cpu.items()))


def echo_count(path: Path) -> int:
    """How many messages the echo stand-in printed (each ends with a `---` line)."""
    with open(path) as text:
        return sum(line == "---\n" for line in text)


def divergence(logs: Path) -> str | None:
    """The simulated time of the first divergence a node logged, if any."""
    for log in sorted(logs.glob("*.log")):
        match = re.search(r"diverged at t = ([0-9.]+) s", log.read_text())
        if match:
            return match.group(1)
    return None


if __name__ == "__main__":
    main()
