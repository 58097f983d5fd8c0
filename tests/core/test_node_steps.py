"""The nodes' one-call steps (ftc_core.scheme.node_steps) against the compiled offline loop, bit for bit, and
their guards and the paths of a realtime node (several observer steps at once, filters held, a changed
diagnoser)."""

from __future__ import annotations

import numpy as np

from ftc_core.graph import topics
from ftc_core.graph.cdr import JointStateLayout
from ftc_core.scheme.node_steps import ControllerStep, DiagnoserStep, ObserverStep, PlantStep
from ftc_core.scheme.backstepping import BacksteppingController
from ftc_core.scheme.evaluation import Diagnoser
from ftc_core.scheme.observer import Estimate, Observer
from ftc_core.scheme.plant import Plant, Scenario
from ftc_core.scheme.simulation import simulate


def estimate_message(n):
    """Where the observer node's step writes: the values of its estimate message."""
    return JointStateLayout(topics.estimate_names(n)).values


def evaluation_message():
    return JointStateLayout(topics.EVALUATION_NAMES).values


def steppers(params):
    plant_p = params["plant_sim"]
    plant = Plant(plant_p, plant_p["dt"], Scenario.nominal(plant_p))
    observer = ObserverStep(Observer(params["observer"]), params["observer"]["state_bound"], estimate_message(plant.n))
    diagnoser = DiagnoserStep(Diagnoser(params["diagnoser"]), 4 * plant.n + 6, evaluation_message())
    controller = ControllerStep(BacksteppingController(params["controller"]), params["controller"]["command_bound"])
    return PlantStep(plant), observer, diagnoser, controller


def test_the_four_node_steps_reproduce_the_compiled_loop_through_detection_and_ftc(practical):
    """Stepped as the four nodes step them (the fault at 6 s: detected at 6.604 s, then the FTC laws)."""
    params = practical.with_overrides(node="plant_sim", fault_time=6.0)
    dt, steps, n = params["observer"]["dt"], 8000, params["observer"]["order"]
    plant, observer, diagnoser, controller = steppers(params)
    ftc = params["observer"]["ftc_enabled"]
    names = ("x", "y", "xhat", "dhat", "nn", "fault_nn", "weight_norms", "e0", "P", "P_raw", "flag", "raw_flag", "u")
    recorded = {name: [] for name in names}
    y = float(plant.plant.measure(0.0)[0])
    assert observer.advance(0, 0, 0.0, 0.0, False)               # the first estimate, no step
    for k in range(steps):
        t = k * dt
        estimate = observer.estimate
        est = Estimate.from_vector(n, estimate.copy())   # a copy: the buffer is reused
        diagnoser.estimate[:] = estimate
        raw_residual = diagnoser.advance(t, y)
        evaluation = diagnoser.evaluation
        flag = bool(evaluation[2])
        controller.estimate[:] = estimate
        u = controller.command(flag and ftc)
        assert raw_residual == y - estimate[2] and evaluation[6] == estimate[3 * n + 4] == est.e0[0]
        for name, value in (("x", plant.plant.x[0].copy()), ("y", y), ("xhat", est.xhat[0]), ("dhat", est.dhat[0]),
                            ("nn", est.nn[0]), ("fault_nn", est.fault_nn[0]), ("weight_norms", est.weight_norms[0]),
                            ("e0", est.e0[0]), ("P", evaluation[0]), ("P_raw", evaluation[3]), ("flag", flag),
                            ("raw_flag", bool(evaluation[5])), ("u", u)):
            recorded[name].append(value)
        assert plant.advance(t, (k + 1) * dt, u)
        y_next = float(plant.y[0])
        assert observer.advance(k, 1, y, u, flag and ftc)
        y = y_next
    compiled = simulate(params, duration=steps * dt)
    assert compiled.detection_time[0] < steps * dt and any(recorded["flag"])
    for name, values in recorded.items():
        want = compiled.series[name]
        np.testing.assert_array_equal(np.array(values).reshape(want.shape), want, err_msg=name)


def test_each_step_reports_its_bound_and_what_it_leaves_out(practical):
    params = practical
    plant, observer, diagnoser, controller = steppers(params)
    plant.plant.x[0, 0] = 2 * plant.plant.model.state_bound[0]
    y_before = plant.y.copy()
    assert not plant.advance(0.0, 0.001, 0.0)
    np.testing.assert_array_equal(plant.y, y_before)             # no measurement of a diverged plant
    observer.observer.state[0, -1] = np.nan
    assert not observer.advance(0, 1, 0.0, 0.0, False)
    assert observer.advance(0, 0, 0.0, 0.0, False) is False      # the guard is on the state, stepped or not
    tight, reference = ControllerStep(BacksteppingController(params["controller"]), 0.0), \
        BacksteppingController(params["controller"])
    tight.estimate[:] = 1.0
    u = reference.command(Estimate.from_vector(reference.n, tight.estimate), np.array([False]))
    assert tight.command(False) == u[0] != 0.0                   # the command, out of bound ...
    np.testing.assert_array_equal(tight.controller.filter_state, reference.filter_state)   # ... filters not advanced


def test_several_observer_steps_at_once_and_held_filters_are_the_single_steps(practical):
    """Realtime: an observer bridging lost measurements, a controller holding its filters over steps."""
    params = practical
    n = params["observer"]["order"]
    at_once, one_by_one = (ObserverStep(Observer(params["observer"]), 1e6, estimate_message(n)) for _ in range(2))
    assert at_once.advance(10, 5, 0.3, -0.2, True)
    for k in range(10, 15):
        assert one_by_one.advance(k, 1, 0.3, -0.2, True)
    np.testing.assert_array_equal(at_once.estimate, one_by_one.estimate)
    held, reference = (ControllerStep(BacksteppingController(params["controller"]), 1e6) for _ in range(2))
    for c in (held, reference):
        c.estimate[:] = at_once.estimate
    held.command(True)
    reference.controller.command(Estimate.from_vector(n, at_once.estimate), np.array([True]))
    reference.controller.advance()
    for _ in range(3):
        held.hold()
        reference.controller.advance()
    np.testing.assert_array_equal(held.controller.filter_state, reference.controller.filter_state)


def test_a_diagnoser_changed_at_run_time_is_read_once_prepared(practical):
    params = practical
    lean, reference = Diagnoser(params["diagnoser"]), Diagnoser(params["diagnoser"])
    step = DiagnoserStep(lean, 4 * params["observer"]["order"] + 6, evaluation_message())
    step.estimate[:] = np.linspace(0.1, 0.9, step.estimate.size)
    for k in range(40):
        if k == 20:
            for d in (lean, reference):
                d.set_window(0.01)
                d.set_arm_time(0.005)
                d.set_threshold(1e-3)
            step.prepare()
        t = k * 0.001
        step.advance(t, 0.5)
        e0, raw = step.estimate[0] - step.estimate[1], 0.5 - step.estimate[2]
        P, P_raw, flag, raw_flag = reference.update(t, np.array([e0]), np.array([raw]))
        np.testing.assert_array_equal(step.evaluation[[0, 3, 2, 5, 7, 8]],
                                      [P[0], P_raw[0], flag[0], raw_flag[0], reference.evaluation.window[0],
                                       t >= reference.detector.arm_time])
    assert step.evaluation[2] == 1.0                              # detected after the change
