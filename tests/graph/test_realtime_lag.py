"""Realtime nodes when the loop falls behind, each node alone (the probe plays the rest of the loop at
200 Hz over real DDS, as in test_realtime_nodes.py): no loop is closed, so these run in the default run.

A realtime loop node that did not get some steps' inputs (lost: it fell more than its queue behind)
bridges the steps between two it got with the earlier inputs held. Here the probe leaves steps out,
and each node's outputs are compared with its math (ftc_core) driven the same way. The plant takes a command stamped more than `command_timeout` back for stale, however fresh its
arrival.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from conftest import CONFIG
from test_realtime_nodes import DT, DT_NS, TIMEOUT, Rig, running

from ftc_core.graph import topics
from ftc_core.graph.cdr import serialize_joint_state
from ftc_core.scheme.parameter_set import load_parameter_file
from ftc_core.scheme.backstepping import BacksteppingController
from ftc_core.scheme.evaluation import Diagnoser
from ftc_core.scheme.observer import Estimate, Observer

pytest.importorskip("rclpy")

FIRST_INPUT = {"observer": topics.MEASUREMENT, "diagnoser": topics.ESTIMATE, "controller": topics.ESTIMATE}
P_INDEX = topics.EVALUATION_NAMES.index("P")
INITIAL_ESTIMATE = Observer(load_parameter_file(CONFIG / "practical.yaml")["observer"]).estimate().to_vector()


def measurement(k: int) -> float:
    return 0.5 + 0.1 * math.sin(0.07 * k)


def estimate(k: int) -> list[float]:
    """The initial estimate with x0 (hence e0 = x0 - xhat0) varying by step."""
    vector = list(INITIAL_ESTIMATE)
    vector[0] += 0.02 * math.sin(0.05 * k)
    return vector


VARYING = {
    "observer": {topics.MEASUREMENT: lambda ns: serialize_joint_state(ns, ["y"], [measurement(ns // DT_NS)])},
    "diagnoser": {topics.ESTIMATE: lambda ns: serialize_joint_state(ns, Estimate.names(3), estimate(ns // DT_NS))},
}
VARYING["controller"] = VARYING["diagnoser"]


def outputs_with_gaps(tmp_path, role: str):
    """(the node's parameters, its outputs) over about 150 steps during which the probe left out the
    node's first input at six steps (three in a row, two in a row, one)."""
    rig = Rig(tmp_path, role, payloads=VARYING[role])
    try:
        rig.wait_outputs(20)
        k = rig.feeder.k
        gaps = {k + 20, k + 21, k + 22, k + 45, k + 46, k + 70}
        rig.feeder.dropped.update((FIRST_INPUT[role], step) for step in gaps)
        rig.probe.wait(lambda: (out := rig.outputs()) and out[-1][0] > k + 150, 30, "150 more steps", [rig.proc])
        rig.wait_status(lambda s: running(s) and int(s[2]["skipped_steps"]) >= len(gaps), "counting the gaps")
        out = rig.outputs()
    finally:
        rig.close()
    stamps = [step for step, _ in out]
    assert not gaps & set(stamps), "an output for a step whose input was left out"
    assert all(b > a for a, b in zip(stamps, stamps[1:])), stamps
    assert any(b - a >= 4 for a, b in zip(stamps, stamps[1:])), "no gap of three steps seen"
    return load_parameter_file(rig.params), out


def test_realtime_observer_integrates_over_the_measurements_it_did_not_get(tmp_path):
    params, out = outputs_with_gaps(tmp_path, "observer")
    observer = Observer(params["observer"])
    assert np.allclose(out[0][1], observer.estimate().to_vector(), rtol=0, atol=1e-12)   # where it joined
    for (j, _), (k, published) in zip(out, out[1:]):
        for step in range(j, k):                           # y_j held; command 0 and no fault throughout
            observer.step(step * DT, np.array([measurement(j)]), np.array([0.0]), np.array([False]))
        assert np.allclose(published, observer.estimate().to_vector(), rtol=1e-12, atol=1e-12), k


def test_realtime_diagnoser_holds_the_last_errors_over_the_estimates_it_did_not_get(tmp_path):
    params, out = outputs_with_gaps(tmp_path, "diagnoser")
    diagnoser = Diagnoser(params["diagnoser"])

    def errors(k):
        est = Estimate.from_vector(3, estimate(k))
        return est.e0, 0.5 - est.xhat[:, 1]                # the probe's measurement is 0.5

    previous = None
    for k, published in out:
        if previous is not None:
            for step in range(previous + 1, k):
                diagnoser.update(step * DT, *errors(previous))
        P = diagnoser.update(k * DT, *errors(k))[0]
        assert published[P_INDEX] == pytest.approx(P[0], rel=1e-12, abs=1e-15), k
        previous = k


def test_realtime_controller_advances_its_filters_over_the_estimates_it_did_not_get(tmp_path):
    params, out = outputs_with_gaps(tmp_path, "controller")
    controller = BacksteppingController(params["controller"])
    previous = None
    for k, published in out:
        if previous is not None:
            for _ in range(k - previous - 1):
                controller.advance()
        u = controller.command(Estimate.from_vector(3, estimate(k)), np.array([False]))
        controller.advance()
        assert published[0] == pytest.approx(u[0], rel=1e-12, abs=1e-12), k
        previous = k


def test_realtime_plant_takes_a_command_stamped_long_ago_for_stale_however_fresh_its_arrival(tmp_path):
    lag = int(2 * TIMEOUT / DT)                             # command_timeout is TIMEOUT
    rig = Rig(tmp_path, "plant_sim", command_lag=lag)
    try:
        status = rig.wait_status(lambda s: s[0] == "STALE" and "command stale" in s[1], "reporting STALE",
                                 timeout=20)
        assert int(status[2]["command_lag_steps"]) >= lag, status
        arrivals = [float(a) for a in re.findall(r"arrived ([0-9.]+) s ago", rig.log())]
        assert arrivals and max(arrivals) <= TIMEOUT, rig.log()     # on time: stale by its stamp
        seen = len(rig.statuses())
        rig.feeder.command_lag = 0
        status = rig.wait_status(running, "running again", seen)
        assert "command stream back" in rig.log(), rig.log()
        status = rig.wait_status(lambda s: running(s) and int(s[2]["command_lag_steps"]) < 10,
                                 "applying commands of the current steps", len(rig.statuses()))
        assert int(status[2]["max_command_lag_steps"]) >= lag, status
    finally:
        rig.close()
