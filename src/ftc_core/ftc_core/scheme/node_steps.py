"""Each loop node's step as one compiled call on its block's arrays: the block's kernels (scheme/), the
divergence guard, and the vector the node publishes written straight into its message.

The block classes (Plant, Observer, Diagnoser, BacksteppingController) make a call per kernel and build
arrays and tuples around each, and numba converts every argument of every call: Plant.measure and
Plant.step took about 60 us a call each, nearly all of it converting the model's kernels (first-class
functions), where the step and the measurement themselves take about 1 us. Here each node's step is a
compiled generator, made once with every array it works on: a step writes its inputs into the
generator's input arrays and takes the next value, so that nothing is converted or allocated per step.
The maths is the blocks' own, in the same order, so what a node publishes is bit for bit what the block
classes give (tests/core/test_node_steps.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ftc_core.graph import topics
from ftc_core.graph.cdr import JointStateLayout
from ftc_core.scheme.backstepping import BacksteppingController, control_command, filters_advance
from ftc_core.scheme.evaluation import Diagnoser, diagnose
from ftc_core.scheme.guard import within_bound, within_bounds
from ftc_core.scheme.observer import Observer, network_outputs, observer_estimate, observer_step
from ftc_core.scheme.plant import Plant, Scenario, plant_measure, plant_step


# --- plant ------------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def plant_node_steps(inputs, h, kernels, constants, amplitude, frequency, phase, fault_time, x, bounds, rates, stage,
                     disturbance, y):
    """The plant node's steps, one a next(): run 0 over [t, t + h] with u held, inputs = (t, t_next, u);
    yields False when x then left its bounds, else True with y at t_next in y[0]."""
    while True:
        plant_step(inputs[0], h, x[0], inputs[2], kernels, constants, amplitude[0], frequency, phase[0], fault_time[0],
                   rates, stage, disturbance)
        within = within_bounds(x[0], bounds)
        if within:
            y[0] = plant_measure(inputs[1], x[0], kernels, constants, amplitude[0], frequency, phase[0])
        yield within


class PlantStep:
    """The plant node's step: `advance(t_k, t_{k+1}, u_k)` steps the plant and leaves y_{k+1} in `y`."""

    def __init__(self, plant: Plant):
        s, n = plant.scenario, plant.n
        self.plant = plant
        self.fault_time = float(s.fault_time[0])
        self.y = np.full(1, np.nan)
        self._inputs = np.zeros(3)
        self._steps = plant_node_steps(
            self._inputs, float(plant.dt), plant.model.kernels, plant.model.constants,
            *(np.ascontiguousarray(a, float) for a in (s.amplitude, s.frequency, s.phase, s.fault_time)),
            plant.x, plant.model.state_bound, np.empty((4, n)), np.empty(n), np.empty(n), self.y)

    def fault_active(self, t: float) -> bool:
        """Plant.fault_active of run 0."""
        return t >= self.fault_time

    def advance(self, t: float, t_next: float, u: float) -> bool:
        """False when the state left its bounds (check_bound then says where)."""
        inputs = self._inputs
        inputs[0], inputs[1], inputs[2] = t, t_next, u
        return next(self._steps)


# --- observer ---------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def observer_node_steps(counts, inputs, dt, s, constants, bound, rates, stage, basis, nn, gains, norms, estimate):
    """The observer node's steps, one a next(): `steps` RK4 steps of run 0 from t_k with y, u and the mode
    held (Observer.step), counts = (k, steps, faulty), inputs = (y, u); yields False when the state then
    left |.| <= bound, else True with the estimate vector at the step reached (Estimate.to_vector)."""
    state = s[0]
    n = nn.size - 1
    while True:
        k, steps, faulty = counts[0], counts[1], counts[2] != 0
        for j in range(steps):
            network_outputs(state, constants, basis, nn)
            observer_step((k + j) * dt, dt, state, inputs[0], inputs[1], faulty, constants, rates, stage, basis, nn,
                          gains)
        within = within_bound(state, bound)
        if within:
            observer_estimate(state, constants, basis, nn, norms)
            estimate[0] = state[0]
            estimate[1:2 * n + 3] = state[1:2 * n + 3]          # xhat_0..xhat_n, dhat_0..dhat_n
            estimate[2 * n + 3:3 * n + 4] = nn                  # omega_i^T phi_i, varpi^T psi
            estimate[3 * n + 4] = state[0] - state[1]           # e_0 (11)
            estimate[3 * n + 5:] = norms
        yield within


class ObserverStep:
    """The observer node's step: `advance(k, steps, y, u, faulty)` steps the observer from t_k and leaves
    the estimate it publishes in `estimate` (4 n + 6 entries: the values of the estimate's message,
    JointStateLayout.values)."""

    def __init__(self, observer: Observer, state_bound: float, estimate: np.ndarray):
        n, r, size = observer.n, observer.r, observer.state.shape[1]
        self.observer = observer
        self.estimate = estimate
        self._counts, self._inputs = np.zeros(3, np.int64), np.zeros(2)
        self._steps = observer_node_steps(
            self._counts, self._inputs, float(observer.dt), observer.state, observer.constants, float(state_bound),
            np.empty((4, size)), np.empty(size), np.empty((n + 1, r)), np.empty(n + 1), np.empty((3, n + 1)),
            np.empty(n + 1), self.estimate)

    def advance(self, k: int, steps: int, y: float, u: float, faulty: bool) -> bool:
        """False when the state left its bound (check_bound then says where); steps = 0: the estimate only."""
        counts, inputs = self._counts, self._inputs
        counts[0], counts[1], counts[2] = k, steps, faulty
        inputs[0], inputs[1] = y, u
        return next(self._steps)


# --- diagnoser --------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def diagnoser_node_steps(counts, inputs, dt, estimate, window, detector, raw_window, raw_detector, evaluation):
    """The diagnoser node's steps, one a next(): run 0's diagnosis at step k = counts[0], t_k = inputs[0]
    from the estimate vector and y_k = inputs[1] (Diagnoser.update with e_0 and y - xhat_1); the evaluation
    vector (topics.EVALUATION_NAMES) in `evaluation`; yields the raw residual y - xhat_1."""
    while True:
        k, t = counts[0], inputs[0]
        e0 = estimate[0] - estimate[1]
        raw_residual = inputs[1] - estimate[2]
        P, P_raw, flag, raw_flag = diagnose(0, k, t, dt, e0, raw_residual, window, detector, raw_window, raw_detector)
        evaluation[0] = P
        evaluation[1] = detector.threshold[0]
        evaluation[2] = 1.0 if flag else 0.0
        evaluation[3] = P_raw
        evaluation[4] = raw_detector.threshold[0]
        evaluation[5] = 1.0 if raw_flag else 0.0
        evaluation[6] = e0
        evaluation[7] = window.segments[0] * dt
        evaluation[8] = 1.0 if t >= detector.arm_time else 0.0
        yield raw_residual


class DiagnoserStep:
    """The diagnoser node's step: `advance(t_k, y_k)` diagnoses the estimate in `estimate` and leaves the
    evaluation it publishes in `evaluation` (the values of the evaluation's message, JointStateLayout.values).
    `prepare` after any change of the diagnoser's window or arm time (its step reads them as they were when
    prepared)."""

    def __init__(self, diagnoser: Diagnoser, estimate_size: int, evaluation: np.ndarray):
        self.diagnoser = diagnoser
        self.estimate = np.full(estimate_size, np.nan)      # the input, copied in by the caller
        self.evaluation = evaluation
        self._counts, self._inputs = np.zeros(1, np.int64), np.zeros(2)
        self.prepare()

    def prepare(self) -> None:
        d = self.diagnoser
        self._steps = diagnoser_node_steps(self._counts, self._inputs, float(d.evaluation.dt), self.estimate,
                                           d.evaluation.state, d.detector.state, d.raw_evaluation.state,
                                           d.raw_detector.state, self.evaluation)

    def advance(self, t: float, y: float) -> float:
        """The diagnosis at t of `estimate` and y; returns y - xhat_1 (e_0 is evaluation[6])."""
        d = self.diagnoser
        d.evaluation.k += 1
        d.raw_evaluation.k += 1
        self._counts[0] = d.evaluation.k
        inputs = self._inputs
        inputs[0], inputs[1] = t, y
        return next(self._steps)


# --- controller -------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def controller_node_steps(flags, estimate, laws, filtered, inputs, bound, h, rates, stage):
    """The controller node's steps, one a next(), flags = (faulty, initialize, hold): u_k of run 0 from the
    estimate vector (BacksteppingController.command; `inputs` gets the filter inputs), then, unless |u_k| >
    bound (or not finite), the filters (16) over [t_k, t_{k+1}] with those inputs held (advance); yields u_k.
    With hold, only the filters' step, the last command's inputs held (a step without an estimate)."""
    n = filtered.shape[1]
    while True:
        faulty = flags[0] != 0
        u = 0.0
        if flags[2] == 0:
            u = control_command(estimate[0], estimate[1:n + 2], estimate[n + 2:2 * n + 3],
                                estimate[2 * n + 3:3 * n + 3], estimate[3 * n + 3], faulty, flags[1] != 0, laws,
                                filtered[0], inputs)
        if flags[2] != 0 or abs(u) <= bound:
            filters_advance(h, filtered[0], inputs, laws.inv_lambdas[1 if faulty else 0], rates, stage)
        yield u


class ControllerStep:
    """The controller node's step: `command(faulty)` from the estimate in `estimate` gives u_k and, when
    |u_k| <= bound, advances the filters; `hold` advances them over a step without an estimate."""

    def __init__(self, controller: BacksteppingController, command_bound: float):
        n = controller.n
        self.controller = controller
        self.estimate = np.full(4 * n + 6, np.nan)         # the input, copied in by the caller
        self._flags = np.zeros(3, np.int64)
        self._steps = controller_node_steps(self._flags, self.estimate, controller.laws, controller.filter_state,
                                            np.zeros(n), float(command_bound), float(controller.dt),
                                            np.empty((4, n)), np.empty(n))

    def command(self, faulty: bool) -> float:
        c, flags = self.controller, self._flags
        flags[0], flags[1], flags[2] = faulty, not c.initialized, 0
        u = next(self._steps)
        c.initialized = True
        return u

    def hold(self) -> None:
        """The filters over one step, with the inputs and the law of the last command."""
        self._flags[2] = 1
        next(self._steps)


def warm_up(params) -> None:
    """Each node's step compiled (or loaded from the cache) once (scheme.warm_up)."""
    plant_p, n = params["plant_sim"], params["observer"]["order"]
    PlantStep(Plant(plant_p, plant_p["dt"], Scenario.nominal(plant_p)))
    ObserverStep(Observer(params["observer"]), params["observer"]["state_bound"],
                 JointStateLayout(topics.estimate_names(n)).values)
    DiagnoserStep(Diagnoser(params["diagnoser"]), 4 * n + 6, JointStateLayout(topics.EVALUATION_NAMES).values)
    ControllerStep(BacksteppingController(params["controller"]), params["controller"]["command_bound"])
