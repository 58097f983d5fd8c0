"""The realtime loop closed, all four nodes together (the `realtime` group, deselected by default: see
pytest.ini): stale inputs, SIGKILL and restart, a stamp from the future."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIG
from hardening import EST_NAMES, LOOP_READERS, Graph
from rosgraph import signal_group, wait_for_line

from ftc_core.graph import topics
from ftc_core.graph.cdr import serialize_joint_state
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.analysis.runs import parameters_text

# --- 2. stale inputs (realtime) ----------------------------------------------------------------------
# dt = 5 ms: five Python processes on two cores cannot all serve a 1 kHz loop (bench/ measures that).

REALTIME_ROLES = ("diagnoser", "controller", "observer", "plant_sim")
SILENCED = {   # the node that stops -> {who reports it: (words of its STALE message, of its log line when back)}
    "observer": {"controller": ("estimate stale: publishing safe_command", "estimate stream back"),
                 "diagnoser": (f"stale input: {topics.ESTIMATE}", f"{topics.ESTIMATE} back after")},
    "diagnoser": {"observer": (f"stale input: {topics.EVALUATION}", f"{topics.EVALUATION} back after"),
                  "controller": (f"stale input: {topics.EVALUATION}", f"{topics.EVALUATION} back after")},
    "controller": {"plant_sim": ("command stale: applying safe_command", "command stream back"),
                   "observer": (f"stale input: {topics.COMMAND}", f"{topics.COMMAND} back after")},
    "plant_sim": {"observer": (topics.MEASUREMENT, f"{topics.MEASUREMENT} back after"),
                  "diagnoser": (topics.MEASUREMENT, f"{topics.MEASUREMENT} back after"),
                  "controller": ("estimate stale: publishing safe_command", "estimate stream back")},
}


def realtime_graph(tmp_path: Path, name: str, duration: float = 30.0) -> Graph:
    # timeouts of 0.2 s (not 0.05/0.1): the machine is shared, and a hiccup is not what is tested here
    params = load_parameter_file(CONFIG / "practical.yaml").with_overrides(dt=0.005, lockstep=False,
                                                                            duration=duration)
    params = params.with_overrides(node="plant_sim", command_timeout=0.2)
    # no decision: at dt = 5 ms the practical P_th (calibrated at 1 ms) raises an alarm at arm_time
    params = params.with_overrides(node="diagnoser", arm_time=1000.0)
    for role in ("observer", "diagnoser", "controller"):
        params = params.with_overrides(node=role, input_timeout=0.2)
    path = tmp_path / f"{name}.yaml"
    path.write_text(parameters_text(params))
    g = Graph(tmp_path, name, params=path, lockstep=False, record=False)
    g.probe.dt_ns = 5_000_000
    g.probe.record(topics.COMMAND)
    g.probe.record(topics.ESTIMATE)
    g.start(*REALTIME_ROLES)
    return g


def wait_running(g: Graph, role: str, since_step: int = 0, steps: int = 100) -> None:
    """Until `role`'s output carries on for `steps` more steps after `since_step`."""
    topic = topics.COMMAND if role in ("controller", "plant_sim") else topics.ESTIMATE
    g.probe.wait(lambda: (v := g.probe.vectors(topic)) and v[-1][0] >= since_step + steps, 30,
                 f"{topic} past step {since_step + steps}", [p for r, p in g.procs.items() if r in REALTIME_ROLES])


def status_of(g: Graph, role: str, predicate, timeout: float = 5.0, what: str = ""):
    return g.probe.wait(lambda: (s := g.status(role)) is not None and predicate(s) and s, timeout,
                        what or f"the {role}'s status")


@pytest.mark.realtime
@pytest.mark.parametrize("silent", list(SILENCED))
def test_realtime_input_that_stops_is_reported_stale_and_resumes(silent, tmp_path):
    g = realtime_graph(tmp_path, f"stale_{silent}")
    try:
        wait_running(g, "controller", steps=600)         # past the start-up transient (t = 3 s)
        for role in SILENCED[silent]:
            status_of(g, role, lambda s: s[0] in ("OK", "WARN"), what=f"{role} running")
        seen = {role: len(g.probe.status(role)) for role in SILENCED[silent]}
        commands_before = len(g.probe.messages(topics.COMMAND))
        signal_group(g.procs[silent], signal.SIGSTOP)        # its output stops, the process lives on
        try:
            # 0.5 s: twice the timeouts. Much longer and the plant drifts open-loop far enough for the
            # resumed controller to leave its bound (the guard then stops it, exit 3, as designed)
            time.sleep(0.5)
            commands = g.probe.vectors(topics.COMMAND)[commands_before:]
        finally:
            signal_group(g.procs[silent], signal.SIGCONT)
        if silent == "observer":                             # the controller published its safe command
            assert commands and commands[-1][1][0] == 0.0, commands[-3:]
        if silent == "diagnoser":                            # the loop went on with the last decision
            assert len(commands) > 40 and commands[-1][1][0] != 0.0
        if silent == "plant_sim":       # like an rcl timer, the stopped ticker skips the periods it missed
            skipped = status_of(g, "plant_sim", lambda s: int(s[2]["skipped_periods"]) >= 80, timeout=5,
                                what="the plant counting the 0.5 s it missed as skipped periods")
            assert float(skipped[2]["real_time_factor"]) < 1.0, skipped
        for role, (words, back) in SILENCED[silent].items():
            g.probe.wait(lambda: any(s[0] == "STALE" and words in s[1] for s in g.probe.status(role)[seen[role]:]),
                         5, f"{role} reporting STALE: {words}")
            status_of(g, role, lambda s: s[0] in ("OK", "WARN"), timeout=10, what=f"{role} no longer STALE")
            assert wait_for_line(g.dir / f"{role}.log", back, 5), (role, g.log(role))
        step = g.probe.vectors(topics.COMMAND)[-1][0]
        wait_running(g, "controller", since_step=step, steps=100)
        assert all(p.poll() is None for r, p in g.procs.items() if r in REALTIME_ROLES)
        assert all(np.isfinite(v).all() for _, v in g.probe.vectors(topics.COMMAND))
    finally:
        g.close()
    for role in REALTIME_ROLES:                  # and a clean stop on SIGINT
        assert g.procs[role].returncode == 0, (role, g.log(role))
        assert "Traceback" not in g.log(role) and "FATAL" not in g.log(role), g.log(role)


# --- 5. SIGKILL of a node, and its restart (realtime) --------------------------------------------------

RESTART_LOG = {   # what the restarted node (or, for the plant, the others) log: the state it restarts from
    "observer": None, "diagnoser": None, "controller": None,
    "plant_sim": "the plant restarted; restarting from the initial state",
}


@pytest.mark.realtime
@pytest.mark.parametrize("killed", list(SILENCED))
def test_realtime_sigkill_and_restart_of_a_node(killed, tmp_path):
    g = realtime_graph(tmp_path, f"kill_{killed}")
    try:
        wait_running(g, "controller", steps=600)
        seen = {role: len(g.probe.status(role)) for role in SILENCED[killed]}
        signal_group(g.procs[killed], signal.SIGKILL)
        assert g.procs[killed].wait(5) == -signal.SIGKILL
        for role, (words, _) in SILENCED[killed].items():        # the others report STALE...
            g.probe.wait(lambda: any(s[0] == "STALE" and words in s[1] for s in g.probe.status(role)[seen[role]:]),
                         5, f"{role} reporting STALE: {words}")
        time.sleep(0.3)
        survivors = [r for r in REALTIME_ROLES if r != killed]
        assert all(g.procs[r].poll() is None for r in survivors)    # ...and stay up
        before = len(g.probe.messages(topics.COMMAND))
        g.start(killed, log_suffix="_restarted")
        # the loop resumes: 100 more commands with increasing stamps
        def resumed():
            steps = [k for k, _ in g.probe.vectors(topics.COMMAND)[before:]]
            tail = steps[-100:]
            return len(tail) == 100 and all(b > a for a, b in zip(tail, tail[1:]))
        g.probe.wait(resumed, 30, "the loop to resume", [g.procs[r] for r in REALTIME_ROLES])
        for role, (_, back) in SILENCED[killed].items():
            status_of(g, role, lambda s: s[0] in ("OK", "WARN"), timeout=10, what=f"{role} no longer STALE")
            assert wait_for_line(g.dir / f"{role}.log", back, 5), (role, g.log(role))
        if killed == "plant_sim":            # a new scenario from t = 0: the others start over too
            assert g.probe.vectors(topics.COMMAND)[-1][0] < 600
            for role in survivors:
                assert RESTART_LOG[killed] in g.log(role), (role, g.log(role))
        assert all(np.isfinite(v).all() for _, v in g.probe.vectors(topics.COMMAND))
        assert all(g.procs[r].poll() is None for r in REALTIME_ROLES)
    finally:
        g.close()
    for role in REALTIME_ROLES:
        assert g.procs[role].returncode == 0, (role, g.log(role))



@pytest.mark.realtime
def test_realtime_stamp_from_the_future_is_rejected_and_the_loop_goes_on(tmp_path):
    # before: one valid-looking message stamped far ahead made every genuine message after it "old"
    # (the plant then applied safe_command for good, the observer and controller stopped)
    g = realtime_graph(tmp_path, "future")
    try:
        for topic, readers in LOOP_READERS.items():      # a sample written while matching can be lost
            g.probe.publisher(topic)
            g.probe.wait(lambda: g.probe.matched(topic, len(readers)), 10, f"the probe's {topic} matched")
        wait_running(g, "controller", steps=400)
        k = g.probe.vectors(topics.COMMAND)[-1][0]
        stamp = (k + 10 ** 6) * 5_000_000
        for topic in LOOP_READERS:
            names = {topics.MEASUREMENT: ["y"], topics.COMMAND: ["u"], topics.ESTIMATE: EST_NAMES,
                     topics.EVALUATION: list(topics.EVALUATION_NAMES)}[topic]
            values = [0.25] * len(names)
            g.probe.publish(topic, serialize_joint_state(stamp, names, [] if topic == topics.COMMAND else values,
                                                         effort=values if topic == topics.COMMAND else []))
        wait_running(g, "controller", since_step=k, steps=200)
        for topic, readers in LOOP_READERS.items():
            for role in readers:
                status_of(g, role, lambda s: s[2].get(f"rejected {topic}:future") == "1", timeout=5,
                          what=f"{role} counting the future {topic}")
        assert all(g.procs[r].poll() is None for r in REALTIME_ROLES)
        level, message, values = g.status("plant_sim")
        assert "command stale" not in message
    finally:
        g.close()
