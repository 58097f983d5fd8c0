"""Operating the detector on a live robot, through real processes: the diagnoser's ~/reset after repair
(refused while P is above P_th, the controller back to (30), detection re-armed arm_time later, a fault
history on /diagnostics), and the loop nodes ending once the plant has ended (end_with_plant)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import CONFIG
from hardening import EST_NAMES, estimate_msg, start_node, write_params, y_msg
from rosgraph import domain_id, ros_env, stop

from ftc_core.graph import topics
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.analysis.runs import parameters_text

rclpy = pytest.importorskip("rclpy")
from probe import Probe  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from ftc_common.qos import graph_qos  # noqa: E402

X0 = EST_NAMES.index("x0")          # e0 = x0 - xhat0: the estimate's x0 sets e0 (xhat0 = 0)
FAULT, ARMED = topics.EVALUATION_NAMES.index("fault"), topics.EVALUATION_NAMES.index("armed")


def test_reset_after_repair_through_the_graph(tmp_path):
    """Diagnoser and controller (lockstep, processes of their own), the probe playing observer and plant:
    e0 = 1 from step 200 (detected), a reset refused while P > P_th, e0 = 0 for 150 steps, a reset
    accepted at step 450, detection re-armed at 0.45 + arm_time = 0.55 s although e0 = 1 again from 0.5 s;
    the controller's law (30), (51), (30), (51); the history on /diagnostics."""
    domain = domain_id(60, 89)
    env = ros_env(domain)
    preset = load_parameter_file(CONFIG / "practical.yaml").with_overrides(loop_nodes=["diagnoser", "controller"])
    params = tmp_path / "params.yaml"
    params.write_text(parameters_text(preset.with_overrides(node="diagnoser", arm_time=0.1, window=0.05)))
    procs = [start_node(role, params, env, tmp_path) for role in ("diagnoser", "controller")]
    probe = Probe(domain)
    laws: list[str] = []
    probe.node.create_subscription(String, topics.CONTROLLER_LAW, lambda m: laws.append(m.data),
                                   graph_qos("latched", True))
    try:
        probe.record(topics.EVALUATION)
        probe.record(topics.COMMAND)
        probe.watch_diagnostics()
        for topic in (topics.ESTIMATE, topics.MEASUREMENT):
            probe.wait(lambda: probe.matched(topic, 2 if topic == topics.ESTIMATE else 1), 60, topic, procs)
        probe.wait(lambda: probe.node.count_subscribers(topics.EVALUATION) >= 2, 60, "the controller", procs)

        def feed(k0: int, k1: int, e0: float) -> None:
            """Steps k0..k1-1, 50 at a time (a lockstep node takes inputs at most LOOKAHEAD steps ahead)."""
            est = np.zeros(len(EST_NAMES))
            est[X0] = e0
            for start in range(k0, k1, 50):
                end = min(start + 50, k1)
                for k in range(start, end):
                    probe.publish(topics.ESTIMATE, estimate_msg(k, est))
                    probe.publish(topics.MEASUREMENT, y_msg(k, 0.0))
                probe.wait(lambda: len(probe.messages(topics.COMMAND)) >= end, 60, f"step {end - 1}", procs)

        def reset():
            return probe._call("diagnoser", "reset", Trigger, Trigger.Request())

        feed(0, 200, 0.0)
        nothing = reset()
        assert not nothing.success and "no fault is latched" in nothing.message
        feed(200, 300, 1.0)
        refused = reset()
        assert not refused.success and "still above P_th" in refused.message, refused.message
        feed(300, 450, 0.0)
        accepted = reset()
        assert accepted.success, accepted.message
        feed(450, 500, 0.0)
        feed(500, 600, 1.0)
        evaluation = dict(probe.vectors(topics.EVALUATION))
        fault = np.array([evaluation[k][FAULT] for k in range(600)])
        armed = np.array([evaluation[k][ARMED] for k in range(600)])
        assert not fault[:200].any() and fault[200:450].all()
        assert not fault[450:550].any() and fault[550:].all()       # P > P_th from 500, armed from 550
        assert not armed[450:550].any() and armed[550:].all()
        probe.wait(lambda: laws[-1:] == ["(51)"] and len(laws) >= 4, 30, "the controller's laws", procs)
        assert laws == ["(30)", "(51)", "(30)", "(51)"]
        history = probe.wait(lambda: next((s[2] for s in reversed(probe.status("diagnoser"))
                                           if s[2].get("detections") == "2"), None), 10, "the history", procs)
        assert history["fault_history"] == ("detected at t = 0.200000 s; reset at t = 0.450000 s; "
                                            "detected at t = 0.550000 s")
        assert history["resets"] == "1"
    finally:
        probe.close()
        stop(*procs)


@pytest.mark.parametrize("stay", [False, True], ids=["end", "stay"])
def test_loop_nodes_end_once_the_plant_has_ended(tmp_path, stay):
    """The four nodes started by hand (no launcher, no recorder), 0.3 s of lockstep: the plant ends its
    scenario, then observer, diagnoser and controller end by themselves with 0 within 30 s; with
    end_with_plant false the observer stays up."""
    env = ros_env(domain_id(60, 89))
    params = write_params(tmp_path / "params.yaml", duration=0.3)
    extra = ("-p", "end_with_plant:=false") if stay else ()
    procs = {role: start_node(role, params, env, tmp_path, *(extra if role == "observer" else ()))
             for role in ("observer", "diagnoser", "controller", "plant_sim")}
    try:
        deadline = time.monotonic() + 120
        while procs["plant_sim"].poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert procs["plant_sim"].returncode == 0, (tmp_path / "plant_sim.log").read_text()
        ending = [role for role in ("diagnoser", "controller") + (() if stay else ("observer",))]
        deadline = time.monotonic() + 30
        while any(procs[r].poll() is None for r in ending) and time.monotonic() < deadline:
            time.sleep(0.1)
        for role in ending:
            log = (tmp_path / f"{role}.log").read_text()
            assert procs[role].returncode == 0, log
            assert "the plant has ended" in log
        if stay:
            time.sleep(2.0)
            assert procs["observer"].poll() is None     # a robot has no end: it waits for the plant
    finally:
        stop(*procs.values())
