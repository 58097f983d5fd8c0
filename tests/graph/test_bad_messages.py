"""Bad messages on every loop topic: rejected, counted, reported on /diagnostics, and the lockstep run
stays bit for bit what it is without them."""

from __future__ import annotations

import time
from collections import defaultdict

import numpy as np
from hardening import (
    DOMAINS,
    DT_NS,
    EST_NAMES,
    DiagnoserRig,
    diagnoser_inputs,
    estimate_msg,
    level_of,
    loop_payloads,
    run_lockstep_graph,
    y_msg,
)
from rosgraph import domain_id

from ftc_core.graph import topics
from ftc_core.graph.cdr import deserialize_joint_state, serialize_joint_state
from ftc_core.recording.codec import deserialize
from ftc_core.recording.reader import BagReader

# --- 1. bad messages ----------------------------------------------------------------------------

def test_bad_messages_to_the_diagnoser_are_rejected_counted_and_change_nothing(tmp_path, domain):
    inputs = diagnoser_inputs(30, seed=1)
    clean = DiagnoserRig(tmp_path, domain, "clean")
    try:
        clean.feed(inputs, 0)
        reference = clean.probe.messages(topics.EVALUATION)
        clean_status = clean.latest_status(lambda s: s[2].get("next_step") == "30")
    finally:
        clean.close()
    # the probe, writing the observer's and the plant's topics, is a foreign writer: WARN, nothing rejected
    assert clean_status[:2] == ("WARN", f"no fault; foreign writer on {topics.ESTIMATE}, {topics.MEASUREMENT}")
    assert not any(k.startswith("rejected") for k in clean_status[2])

    rig = DiagnoserRig(tmp_path, domain_id(*DOMAINS), "disturbed")
    started = time.monotonic()
    try:
        E, Y = topics.ESTIMATE, topics.MEASUREMENT
        est, y = inputs[10]
        bad_names = list(EST_NAMES)
        bad_names[-1] = "fault_weight"
        nan_est = est.copy()
        nan_est[EST_NAMES.index("e0")] = np.nan
        inf_est = est.copy()
        inf_est[0] = np.inf
        # before start-up is complete: nothing has been processed yet
        rig.probe.publish(E, estimate_msg(0, nan_est))
        rig.probe.publish(Y, b"\x00\x01\x00\x00")                          # not a JointState
        rig.probe.publish(E, estimate_msg(0, est, names=bad_names))        # an unknown name
        rig.feed(inputs[:10], 0)
        # mid-run: the diagnoser waits for step 10
        burst = [
            (E, estimate_msg(10, inf_est), "nonfinite"),
            *[(E, estimate_msg(10, nan_est), "nonfinite")] * 4,
            (Y, y_msg(10, -np.inf), "nonfinite"),
            (Y, y_msg(10, np.nan), "nonfinite"),
            (E, serialize_joint_state(10 * DT_NS, EST_NAMES, est[:-1]), "size"),             # one value short
            (E, estimate_msg(10, est[:-1], names=EST_NAMES[:-1]), "names"),                  # a name missing
            (E, serialize_joint_state(10 * DT_NS, [], []), "names"),
            (Y, serialize_joint_state(10 * DT_NS, ["y", "z"], [y, y]), "names"),
            (E, estimate_msg(10, est, stamp_ns=10 * DT_NS + 500), "stamp"),                  # between steps
            (Y, y_msg(10, y, stamp_ns=-DT_NS), "stamp"),                                     # negative
            (E, estimate_msg(3, inputs[3][0] + 1.0), "old"),
            (Y, y_msg(9, 7.0), "old"),
            (E, estimate_msg(10 + 64, est), "future"),
            (E, estimate_msg(10 ** 6, est), "future"),
            (E, estimate_msg(10, est), None),                                                # the real one
            (E, estimate_msg(10, est + 1.0), "duplicate"),                                   # a second copy
        ]
        for topic, data, _ in burst:
            rig.probe.publish(topic, data)
        expected: dict[str, int] = defaultdict(int)
        expected[f"rejected {E}:nonfinite"] += 1
        expected[f"rejected {Y}:decode"] += 1
        expected[f"rejected {E}:names"] += 1
        for topic, _, kind in burst:
            if kind:
                expected[f"rejected {topic}:{kind}"] += 1
        total = sum(expected.values())
        level, message, values = rig.latest_status(
            lambda s: sum(int(v) for k, v in s[2].items() if k.startswith("rejected")) == total, timeout=10)
        assert rig.evaluations()[-1][0] == 9                       # nothing was stepped by the bad input
        rig.probe.publish(Y, y_msg(10, y))                          # step 10 completes with the first estimate
        rig.feed(inputs[11:], 11)
        level, message, values = rig.latest_status(lambda s: s[2].get("next_step") == "30")
        elapsed = time.monotonic() - started
    finally:
        rig.close()
    assert rig.probe.messages(topics.EVALUATION) == reference      # bit-identical outputs
    assert all(np.isfinite(v).all() for _, v in rig.evaluations())
    assert level == "WARN" and message.startswith(f"no fault; {total} rejected input message(s); "), (level, message)
    assert {k: int(v) for k, v in values.items() if k.startswith("rejected")} == dict(expected)
    # logged once per kind (throttled to one line per kind per 5 s)
    log = rig.log
    for key, count in expected.items():
        topic, kind = key.removeprefix("rejected ").rsplit(":", 1)
        lines = log.count(f"rejected message on {topic} ({kind})")
        assert 1 <= lines <= (1 if elapsed < 5 else 2) and lines <= count, (key, lines, log)



def test_bad_messages_on_every_loop_topic_leave_the_lockstep_run_bit_identical(tmp_path):
    clean, _, _, clean_status, _ = run_lockstep_graph(tmp_path, "clean", disturb=False)
    g, injected, expected, statuses, alive = run_lockstep_graph(tmp_path, "disturbed", disturb=True)
    assert all(alive.values()), alive                                      # nobody was knocked over
    reference = loop_payloads(clean.bag)
    disturbed = loop_payloads(g.bag, exclude=injected)
    assert len(reference[topics.COMMAND]) == 1000
    assert disturbed.keys() == reference.keys()
    for topic in reference:
        assert disturbed[topic] == reference[topic], topic                 # bit-identical, every topic
    for topic in topics.LOOP_TOPICS:                                       # nothing non-finite published
        for _, data in disturbed[topic]:
            _, _, _, position, _, effort = deserialize_joint_state(data)
            assert np.isfinite(position).all() and np.isfinite(effort).all()
    for role, (level, message, values) in statuses.items():
        assert clean_status[role][0] == "WARN" and "; foreign writer on " in clean_status[role][1], clean_status[role]
        assert level == "WARN" and f"; {sum(expected[role].values())} rejected input message(s)" in message
        assert {k: int(v) for k, v in values.items() if k.startswith("rejected")} == expected[role], role
    # the WARN status is in the bag too
    warned = set()
    for _, _, data in BagReader(g.bag).messages([topics.DIAGNOSTICS]):
        for s in deserialize("diagnostic_msgs/msg/DiagnosticArray", data).status:
            if level_of(s) == "WARN" and any(kv.key.startswith("rejected") for kv in s.values):
                warned.add(s.name)
    assert warned == {"observer", "diagnoser", "controller", "plant_sim"}


